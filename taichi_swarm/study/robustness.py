"""The robustness re-test (issue 15; docs/model.md "Reality gap"): best controllers under a grid
of sensor-noise levels x robot-failure fractions x field switches, on held-out spawns.

Conditions. Noise level l: no sensor noise at l = 0; otherwise the `SensorNoise` of
`noise_profile` with every sigma and the dropout probability multiplied by l (l = 1 is the real
Thymios' noise, docs/model.md "Reality gap"; quantisation stays on). Failure fraction f: the
round(f N) robots drawn fail at `failure_time` in `failure_mode` (`RobotFailures`); f = 0: none.
Switch: "none", or a landscape that replaces the evolved one at `switch_time`. Fitness always
reads the true positions of every robot in the field as it is at that moment.

Controllers: the best controller of each arena of an experiment directory, and optionally the
study's own (taichi_swarm/data/original_best_controllers.json), each in its own arena with the
experiment's model of that arena. Held-out spawn seeds (6, 0, arena in mm, 0, repetition): the
same for every condition and controller of an arena (a paired design), disjoint from every
other purpose. `robustness.h5`: fitness (controller, noise, failure, switch, repetition), every
dataset with its CF-style long_name and units (VARIABLES; docs/runlog.md).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import backend_info
from ..config import (
    FAILURE_MODES,
    LANDSCAPES,
    NOISE_PROFILES,
    RobotFailures,
    SensorNoise,
    SimConfig,
    check_choice,
    check_int,
    check_non_negative,
    fail,
    is_number,
)  # fmt: skip
from ..sim.limits import check_fits
from ..sim.seeds import arena_millimetres, retest_seeds
from . import interrupts
from .experiment import check_scope, table_values
from .fsio import check_regular
from .h5io import atomic_file, label_datasets, labels_of, now, provenance, write_array
from .rundir import best_controllers, changed_sources, record_written, run_sources, writer_lock
from .stats import describe, mann_whitney, significance_mark

SCHEMA_VERSION = 1
DIMS = ("controller", "noise", "failure", "switch", "repetition")
NO_SWITCH = "none"
# CF-style (long_name, units) of robustness.h5's datasets beyond h5io.SHARED_LABELS ("": text)
VARIABLES = {
    "controller": ("controller under test", ""),
    "noise": ("sensor-noise level (multiple of the real Thymios' noise)", "1"),
    "failure": ("fraction of the robots that fail", "1"),
    "switch": ("landscape the field switches to (none: no switch)", ""),
    "arena": ("arena side of the controller's model", "m"),
}


def _levels(name: str, values: Any, upper: float | None = None) -> tuple[float, ...]:
    v = values if isinstance(values, list | tuple) else (values,)
    ok = v and all(is_number(x) and x >= 0 and (upper is None or x <= upper) for x in v)
    if not ok or len(set(v)) != len(v):
        fail(f"robustness.{name}", "distinct numbers >= 0" + (f" and <= {upper:g}" if upper
             else ""), values)  # fmt: skip
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class RobustnessConfig:
    """The `[robustness]` TOML table (see the module docstring for what each axis means)."""

    repetitions: int = 30
    noise_levels: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0)
    noise_profile: str = "simulation"
    failure_fractions: tuple[float, ...] = (0.0, 0.1, 0.25, 0.5)
    failure_mode: str = "stop"
    failure_time: float = 0.0
    switches: tuple[str, ...] = (NO_SWITCH, "circle_corner")
    switch_time: float = 300.0
    arenas: tuple[float, ...] | None = None
    duration: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        check_int("robustness.repetitions", self.repetitions)
        object.__setattr__(self, "noise_levels", _levels("noise_levels", self.noise_levels))
        object.__setattr__(self, "failure_fractions",
                           _levels("failure_fractions", self.failure_fractions, 1.0))  # fmt: skip
        check_choice("robustness.noise_profile", self.noise_profile, tuple(NOISE_PROFILES))
        check_choice("robustness.failure_mode", self.failure_mode, FAILURE_MODES)
        check_non_negative("robustness.failure_time", self.failure_time)
        sw = self.switches if isinstance(self.switches, list | tuple) else (self.switches,)
        choices = (NO_SWITCH, *[x for x in LANDSCAPES if x != "map"])
        if not sw or len(set(sw)) != len(sw) or not all(x in choices for x in sw):
            fail("robustness.switches", f"distinct names from {', '.join(choices)}", self.switches)
        object.__setattr__(self, "switches", tuple(sw))
        check_non_negative("robustness.switch_time", self.switch_time)
        arenas = check_scope("robustness", self.arenas, self.duration, self.seed)
        object.__setattr__(self, "arenas", arenas)

    @classmethod
    def load(cls, path: str | Path | None = None, **flags: Any) -> RobustnessConfig:
        """Defaults, then the table [robustness] of `path`, then flags that are not None."""
        return cls(**table_values(cls, "robustness", path, flags))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class Tested:
    """One controller under test: a label, its model (arena included), genome, reservoir."""

    label: str
    config: SimConfig
    genome: np.ndarray
    reservoir: np.ndarray
    source: str  # where it came from: a run file, or the study's JSON


def condition_config(cfg: SimConfig, rc: RobustnessConfig, noise: float, failure: float,
                     switch: str) -> SimConfig:  # fmt: skip
    """The model of one condition (module docstring), from a controller's model."""
    changes: dict[str, Any] = {}
    if noise > 0:
        base = SensorNoise(profile=rc.noise_profile)
        d, h, g = base.sigmas
        changes["noise"] = SensorNoise(profile=rc.noise_profile, distance_sigma=d * noise,
                                       heading_sigma=h * noise, field_sigma=g * noise,
                                       dropout=min(1.0, base.dropout * noise))  # fmt: skip
    if failure > 0:
        changes["failures"] = RobotFailures(mode=rc.failure_mode, fraction=failure,
                                            time=rc.failure_time)  # fmt: skip
    if switch != NO_SWITCH:
        changes.update(switch_landscape=switch, switch_time=rc.switch_time)
    if rc.duration is not None:
        changes["duration"] = float(rc.duration)
    return cfg.replace(**changes) if changes else cfg


def check_times(rc: RobustnessConfig, configs: list[SimConfig]) -> None:
    """The switch and the failures within every evaluation of the re-test (its duration, else
    each controller's model's): a switch_time or failure_time that no period reaches would
    silently test nothing, so it is refused, naming the field."""
    switch = next((sw for sw in rc.switches if sw != NO_SWITCH), NO_SWITCH)
    for cfg in configs:
        probe = condition_config(cfg, rc, 0.0, max(rc.failure_fractions), switch)
        late = probe.unreached_times()
        for name, field in (("switch_time", "switch_time"), ("failures.time", "failure_time")):
            if name in late:
                fail(f"robustness.{field}", "a time before the end of the re-test's evaluations "
                     f"(duration = {probe.duration:g} s), else it never happens",
                     late[name])  # fmt: skip


def study_controllers(path: str | Path, exp) -> list[Tested]:
    """The study's best controllers (original_best_controllers.json), each with the model of
    experiment `exp` in its arena (the calibrated physics of the reproduction)."""
    try:
        data = json.loads(Path(path).read_text())
        items = data["controllers"].values()
        out = []
        for c in items:
            arena = float(c["arena_size_m"])
            out.append(Tested(f"study {arena:g} m", exp.sim_config(arena),
                              np.asarray(c["genome"], float), np.asarray(c["W_hidden"], float),
                              f"{Path(path).name} (run {c['run']})"))  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"--reference: {path} is not a best-controllers JSON file "
                         f"({exc})") from None  # fmt: skip
    return out


def robustness(tested: list[Tested], rc: RobustnessConfig, seed: int) -> dict:
    """fitness (controller, noise, failure, switch, repetition): per arena and condition, every
    controller of that arena in one batch on the arena's shared held-out spawns."""
    from ..sim.evaluate import evaluate  # Taichi: the report reads this module without it

    check_times(rc, [t.config for t in tested])
    R = rc.repetitions
    shape = (len(tested), len(rc.noise_levels), len(rc.failure_fractions), len(rc.switches), R)
    fit = np.empty(shape)
    arenas = sorted({t.config.arena_size for t in tested})
    seeds = {a: retest_seeds(seed, "robustness", arena_millimetres(a), 0, R) for a in arenas}
    grid = list(itertools.product(enumerate(rc.noise_levels), enumerate(rc.failure_fractions),
                                  enumerate(rc.switches)))  # fmt: skip
    for a in arenas:
        idx = [i for i, t in enumerate(tested) if t.config.arena_size == a]
        for (_, lv), (_, fr), (_, sw) in grid:  # memory of every condition, before the first
            check_fits([(condition_config(tested[idx[0]].config, rc, lv, fr, sw), len(idx) * R)])
    for a in arenas:
        idx = [i for i, t in enumerate(tested) if t.config.arena_size == a]
        base = tested[idx[0]].config
        if any(tested[i].config != base for i in idx):
            raise ValueError(f"robustness: the controllers of the {a:g} m arena have different "
                             "models; test them in separate calls")  # fmt: skip
        genomes = np.stack([tested[i].genome for i in idx])
        reservoirs = np.stack([tested[i].reservoir for i in idx])
        for (n, lv), (f, fr), (s, sw) in grid:
            interrupts.check()
            cfg = condition_config(base, rc, lv, fr, sw)
            fit[idx, n, f, s] = evaluate(cfg, genomes, reservoirs,
                                         np.tile(seeds[a], (len(idx), 1)), reduce=None)  # fmt: skip
    return {"fitness": fit, "seeds": np.stack([seeds[t.config.arena_size] for t in tested]),
            "noise": np.array(rc.noise_levels), "failure": np.array(rc.failure_fractions),
            "switch": np.array(rc.switches), "controller": np.array([t.label for t in tested]),
            "arena": np.array([t.config.arena_size for t in tested])}  # fmt: skip


def statistics(result: dict) -> list[dict]:
    """Per controller and condition: mean, the change against the clean condition (index 0 of
    every axis: no noise, no failure, no switch) and the Mann-Whitney U test against it."""
    fit = result["fitness"]
    rows = []
    for c, label in enumerate(result["controller"]):
        clean = fit[c, 0, 0, 0]
        for n, f, s in itertools.product(*(range(k) for k in fit.shape[1:4])):
            cell = fit[c, n, f, s]
            row = {"controller": str(label), "noise": float(result["noise"][n]),
                   "failure": float(result["failure"][f]), "switch": str(result["switch"][s]),
                   "mean": describe(cell)["mean"], "sd": describe(cell)["sd"],
                   "relative_change": float(cell.mean() / clean.mean() - 1.0)}  # fmt: skip
            if (n, f, s) != (0, 0, 0):
                row.update(mann_whitney(clean, cell))
            rows.append(row)
    return rows


def format_table(result: dict, stats: list[dict]) -> str:
    """One row per controller: the clean mean and the relative change under each single
    perturbation (the other two axes at their first value)."""
    noise, failure, switch = result["noise"], result["failure"], result["switch"]
    heads = ([f"noise x{v:g}" for v in noise[1:]] + [f"fail {v:g}" for v in failure[1:]]
             + [f"switch {v}" for v in switch[1:]])  # fmt: skip
    lines = [
        f"robustness: mean fitness over {result['fitness'].shape[-1]} held-out spawns, clean "
        "(no noise, no failure, no switch), and its relative change under each perturbation "
        "alone (Mann-Whitney U against clean: * p < 0.05, ** p < 0.01, *** p < 0.001)",
        "| controller | clean | " + " | ".join(heads) + " |",
        "|---" * (len(heads) + 2) + "|",
    ]
    for label, axes in single_perturbations(result, stats).items():
        cells = []
        for r in (r for axis in AXES for r in axes[axis][1:]):
            mark = significance_mark(r.get("p_value"))
            cells.append(f"{100 * r['relative_change']:+.0f} %{'' if mark == 'ns' else mark}")
        lines.append(f"| {label} | {axes['noise'][0]['mean']:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


AXES = ("noise", "failure", "switch")


def single_perturbations(result: dict, stats: list[dict]) -> dict[str, dict[str, list[dict]]]:
    """Per controller label and axis (noise, failure, switch): the statistics row of each of
    the axis's values, the other two axes at their first, clean, value (the first row of each
    axis is the clean condition, without a test). The one reader of the p-values of a
    robustness re-test: the table prints these rows and the figure marks them."""
    by = {(r["controller"], float(r["noise"]), float(r["failure"]), str(r["switch"])): r
          for r in stats}  # fmt: skip
    clean = (float(result["noise"][0]), float(result["failure"][0]), str(result["switch"][0]))
    out = {}
    for label in result["controller"]:
        out[str(label)] = {}
        for k, axis in enumerate(AXES):
            keys = [(*clean[:k], float(v) if k < 2 else str(v), *clean[k + 1 :])
                    for v in result[axis]]  # fmt: skip
            out[str(label)][axis] = [by[(str(label), *key)] for key in keys]
    return out


def write(path: Path, result: dict, rc: RobustnessConfig, tested: list[Tested],
          stats: list[dict], sources: dict[str, str], experiment_json: str) -> None:  # fmt: skip
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind="robustness", status="complete",
                       created_time=now(), experiment_json=experiment_json,
                       retest_json=json.dumps(rc.to_dict()), statistics_json=json.dumps(stats),
                       sources_json=json.dumps(sources, sort_keys=True),
                       controllers_json=json.dumps([{"label": t.label, "source": t.source,
                                                     "sim_config": t.config.to_dict()}
                                                    for t in tested]),
                       **provenance(backend_info()))  # fmt: skip
        f.create_dataset("controller", data=result["controller"].astype("S")).make_scale()
        for d in ("noise", "failure"):
            f.create_dataset(d, data=result[d]).make_scale(d)
        f.create_dataset("switch", data=result["switch"].astype("S")).make_scale()
        write_array(f, "fitness", result["fitness"], DIMS)
        write_array(f, "seeds", result["seeds"], ("controller", "repetition"))
        write_array(f, "arena", result["arena"], ("controller",))
        write_array(f, "genome", np.stack([t.genome for t in tested]), ("controller", "gene"))
        label_datasets(f, VARIABLES)


def read(path: str | Path) -> dict:
    """A complete robustness.h5 as plain arrays and its JSON attributes, with labels ({name:
    {"long_name", "units"}} of those arrays and of repetition, `h5io.labels_of`); ValueError
    otherwise."""
    import h5py

    try:
        with h5py.File(check_regular(path), "r") as f:
            if f.attrs.get("kind") != "robustness" or f.attrs.get("status") != "complete":
                raise ValueError(f"robustness: {path} is not a complete robustness re-test file")
            out = {k: f[k][()] for k in ("fitness", "noise", "failure", "arena")}
            out["controller"] = np.array([x.decode() for x in f["controller"][()]])
            out["switch"] = np.array([x.decode() for x in f["switch"][()]])
            for key in ("statistics", "retest", "sources", "controllers"):
                out[key] = json.loads(f.attrs[f"{key}_json"])
            out["labels"] = labels_of(f, ("fitness", *DIMS, "arena"), VARIABLES)
    except OSError as exc:
        raise ValueError(f"robustness: {path} is unreadable ({exc})") from None
    return out


def run_robustness(runs_dir: str | Path, rc: RobustnessConfig, reference: str | Path | None = None,
                   out: str | Path | None = None, overwrite: bool = False,
                   echo=print) -> Path:  # fmt: skip
    """Compute, write and print the robustness re-test of runs_dir's best controllers (and the
    study's, with `reference`); a finished one is kept unless overwrite."""
    runs_dir = Path(runs_dir)
    path = Path(out) if out else runs_dir / "robustness.h5"
    with writer_lock(runs_dir, "robustness", path):
        if path.exists() and not overwrite:
            kept = read(path)
            echo(f"kept the finished robustness re-test {path} (--overwrite recomputes it)")
            for line in changed_sources(runs_dir, kept["sources"], path.name):
                warnings.warn(line, stacklevel=2)
            echo(format_table(kept, kept["statistics"]))
            return path
        exp, best = best_controllers(runs_dir)
        arenas = [a for a in sorted(best) if rc.arenas is None or a in rc.arenas]
        if not arenas:
            raise ValueError(f"--arena: none of {list(rc.arenas)} has a best controller")
        tested = [Tested(f"ours {a:g} m", exp.sim_config(a), best[a].genome, best[a].reservoir,
                         f"arena {a:g} m, run {best[a].run}") for a in arenas]  # fmt: skip
        if reference is not None:
            tested += [t for t in study_controllers(reference, exp)
                       if t.config.arena_size in arenas]  # fmt: skip
        tested.sort(key=lambda t: (t.config.arena_size, t.label))
        sources = run_sources(runs_dir, exp)
        result = robustness(tested, rc, exp.seed if rc.seed is None else rc.seed)
        stats = statistics(result)
        record_written(runs_dir, path)
        write(path, result, rc, tested, stats, sources, exp.to_json())
        echo(format_table(result, stats))
        echo(f"written: {path}")
    return path
