"""Collective-behaviour recordings (docs/model.md §3 and §8): each arena's best controller in
its own arena, positions, headings, f_t, Phi(t) and collisions(t) at every controller period;
with `measures = true` in [behaviour] (or --measures) also the behaviour measures of
docs/model.md "Behaviour measures" (`sim.measures`): alignment, cohesion, separation, n_groups and
movement (repetition x period) and robot_field (repetition x robot, time-averaged G / G_max).
Every dataset carries CF-style long_name and units (VARIABLES, `h5io.SHARED_LABELS`;
docs/runlog.md): positions in m, headings in rad, the rest dimensionless.

`behaviour.h5` has one group per arena (`arena10`, ...) with dimensions repetition x period x
robot x xy; datasets are chunked along time and gzip-compressed, and the rollout streams into
them chunk by chunk (`Simulator.run_chunks`), so memory stays bounded whatever the duration.

Beside it, `behaviour_controllers.json` (`controllers_path`) holds what the recording played, in
a few kB: the experiment, the recording's settings, each arena's best controller (genome, fixed
array, run, fitness) and its spawn seeds, and the hashes of the run files they came from. Given
in place of RUNS_DIR (`taichi-swarm behaviour behaviour_controllers.json`), it records the same
behaviour.h5 again, bit for bit, where the run files are not (a clone of a published result).
"""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path

import h5py
import numpy as np

from ..backend import backend_info
from ..sim.limits import check_fits
from ..sim.measures import LABELS as MEASURE_LABELS
from ..sim.measures import SWARM as MEASURE_TRACES
from ..sim.seeds import arena_millimetres, retest_seeds
from . import fsio, interrupts
from .experiment import ExperimentConfig, RetestConfig
from .h5io import atomic_file, fixed_dims, label_datasets, now, provenance, scale, write_array
from .retests import SCHEMA_VERSION
from .rundir import (
    Controller,
    best_controllers,
    changed_sources,
    record_written,
    run_sources,
    stored_sim_config,
    write_json_atomic,
    writer_lock,
)
from .stats import describe

TRACES = {"mean_field": "f4", "order": "f4", "collisions": "i4"}
# CF-style (long_name, units) of each dataset of an arena's group beyond h5io.SHARED_LABELS, and
# of the loaders' time coordinate (the period scale times the control period)
VARIABLES = {
    "positions": ("robot position (x, y) at the start of each period", "m"),
    "headings": ("robot heading θ, counter-clockwise from +x, in [-π, π)", "rad"),
    "mean_field": ("mean field value under the robots f_t (G / G_max)", "1"),
    "order": ("order Φ (docs/model.md §3)", "1"),
    "collisions": ("robot pairs closer than 2r + 0.01 m", "1"),
    **{name: MEASURE_LABELS[name] for name in (*MEASURE_TRACES, "robot_field")},
    "fitness": ("fitness F of each repetition (mean f_t over the recording)", "1"),
    "seeds": ("held-out spawn seed of each repetition (docs/model.md §6)", "1"),
    "time": ("time since the spawn", "s"),
}

CONTROLLERS_KIND = "taichi_swarm behaviour controllers"


def controllers_path(out: str | Path) -> Path:
    """The controllers file written beside a recording: <stem>_controllers.json."""
    out = Path(out)
    return out.with_name(f"{out.stem}_controllers.json")


def is_controllers_file(src: str | Path) -> bool:
    """Whether a behaviour source names a controllers file rather than an experiment directory."""
    return Path(src).suffix.lower() == ".json" and not Path(src).is_dir()


def read_controllers(path: str | Path) -> tuple[ExperimentConfig, dict[float, Controller],
                                                dict, dict[str, str]]:  # fmt: skip
    """(experiment, arena -> best controller, the recording's settings (`RetestConfig` fields),
    the run files' hashes) of a controllers file; ValueError naming the file otherwise."""
    path = Path(path)
    try:
        data = json.loads(fsio.check_regular(path).read_text())
        if data.get("kind") != CONTROLLERS_KIND:
            raise ValueError(f"its kind is {data.get('kind')!r}, not {CONTROLLERS_KIND!r}")
        exp = ExperimentConfig.from_dict(data["experiment"], where=f"{path}: experiment")
        best = {}
        for c in data["controllers"].values():
            key = c.get("start_key")
            best[float(c["arena_size_m"])] = Controller(
                float(c["arena_size_m"]), int(c["run"]), float(c["fitness_during_evolution"]),
                np.asarray(c["genome"], np.float64), np.asarray(c["reservoir"], np.float64),
                None if key is None else tuple(int(k) for k in key))  # fmt: skip
        return exp, best, dict(data["behaviour"]), dict(data["sources"])
    except OSError as exc:
        raise ValueError(f"RUNS_DIR: {path} is unreadable ({exc.strerror or exc})") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"RUNS_DIR: {path} is not a behaviour controllers file "
                         f"({exc})") from None  # fmt: skip


def write_controllers(path: Path, exp, best: dict[float, Controller], rc: RetestConfig,
                      seeds: dict[float, np.ndarray], sources: dict[str, str]) -> None:  # fmt: skip
    """The controllers file of a recording (`read_controllers` reads it), written atomically."""
    controllers = {
        f"{a:g}": {"arena_size_m": a, "run": c.run, "fitness_during_evolution": c.fitness,
                   "genome": c.genome.tolist(), "reservoir": c.reservoir.tolist(),
                   "start_key": None if c.start_key is None else list(c.start_key),
                   "behaviour_seeds": [int(x) for x in seeds[a]]}
        for a, c in sorted(best.items()) if a in seeds
    }  # fmt: skip
    write_json_atomic(path, {
        "kind": CONTROLLERS_KIND,
        "schema_version": SCHEMA_VERSION,
        "about": "Each arena's best controller as `taichi-swarm behaviour` recorded it: give "
                 "this file in place of RUNS_DIR to record the same behaviour.h5 again.",
        "created_time": now(),
        "experiment": exp.to_dict(),
        "behaviour": rc.to_dict(),
        "sources": sources,
        "controllers": controllers,
    })  # fmt: skip


def record_behaviour(runs_dir: str | Path, rc: RetestConfig, out: str | Path | None = None,
                     overwrite: bool = False, echo=print, units=None) -> Path:  # fmt: skip
    """Record every selected arena's best controller; a finished file is kept unless overwrite.
    `runs_dir` is an experiment directory, or a controllers file (`read_controllers`) whose
    controllers are recorded instead of the runs' (default out: behaviour.h5 beside it).
    `units`: a cluster's `study.cluster.Units` that records each arena (a work unit) and
    returns its arrays; by default they stream from the simulator into the file here."""
    runs_dir = Path(runs_dir)
    home = runs_dir.parent if is_controllers_file(runs_dir) else runs_dir
    path = Path(out) if out else home / "behaviour.h5"
    if (home / "experiment.json").is_file() or home == runs_dir:
        lock = writer_lock(home, "behaviour", path)
    else:  # a controllers file outside any experiment directory: no experiment to lock
        lock = contextlib.nullcontext()
    with lock:
        return _record_behaviour(runs_dir, rc, path, overwrite, echo, units)


def _record_behaviour(runs_dir: Path, rc: RetestConfig, path: Path, overwrite: bool,
                      echo, units=None) -> Path:  # fmt: skip
    from_file = is_controllers_file(runs_dir)
    if path.exists() and not overwrite:
        echo(f"kept the finished behaviour recording {path} (--overwrite records it again)")
        if not from_file:
            for line in changed_sources(runs_dir, read_sources(path), path.name):
                warnings.warn(line, stacklevel=3)
        echo(format_behaviour(read_summary(path)))
        return path
    if from_file:  # the controllers a recording played, and the run files they came from
        exp, best, _, sources = read_controllers(runs_dir)
    else:
        exp, best = best_controllers(runs_dir)
        sources = run_sources(runs_dir, exp)  # what the controllers came from
    arenas = [a for a in sorted(best) if rc.arenas is None or a in rc.arenas]
    if not arenas:
        raise ValueError(f"--arena: none of {list(rc.arenas)} has a best controller")
    seed = exp.seed if rc.seed is None else rc.seed
    R = rc.repetitions
    cfgs = {}
    for arena in arenas:
        cfgs[arena] = rc.sim_config(exp, arena)
        check_fits([(cfgs[arena], R)])  # memory of every arena, before the first one runs
    seeds = {a: retest_seeds(seed, "behaviour", arena_millimetres(a), 0, R) for a in arenas}
    recorded = {}
    if units is not None:  # every arena's arrays first, then the file as below
        jobs = [(cfgs[a], best[a], seeds[a], rc.measures) for a in arenas]
        recorded = dict(zip(arenas, units(record_arena, jobs), strict=True))
    home = runs_dir.parent if from_file else runs_dir
    if (home / "experiment.json").is_file():
        record_written(home, path, controllers_path(path))
    per_period = 12 + (4 * len(MEASURE_TRACES) if rc.measures else 0)
    raw = sum(R * c.n_periods * (12 * c.n_robots + per_period) for c in cfgs.values())
    with atomic_file(path, size_hint=raw) as f:  # in memory unless huge: see h5io.atomic_file
        f.attrs.update(schema_version=SCHEMA_VERSION, kind="behaviour", status="complete")
        f.attrs.update(
            created_time=now(),
            experiment_json=exp.to_json(),
            retest_json=json.dumps(rc.to_dict()),
            sources_json=json.dumps(sources, sort_keys=True),
            **provenance(getattr(units, "backend", None) or backend_info()),
        )
        for arena in arenas:
            cfg = cfgs[arena]
            ctl = best[arena]
            g = f.create_group(f"arena{arena:g}")
            g.attrs.update(
                run=ctl.run, evolution_fitness=ctl.fitness, sim_config_json=cfg.to_json()
            )
            _record(g, cfg, ctl, seeds[arena], rc.measures, recorded.get(arena))
        label_datasets(f, VARIABLES)
    # then what it played (a recording from before this file gains it with --overwrite)
    write_controllers(controllers_path(path), exp, {a: best[a] for a in arenas}, rc, seeds,
                      sources)  # fmt: skip
    echo(format_behaviour(read_summary(path)))
    echo(f"written: {path}, {controllers_path(path).name}")
    return path


def _record(g: h5py.Group, cfg, ctl, seeds: np.ndarray, measures: bool = False,
            recorded: dict | None = None) -> None:  # fmt: skip
    """One arena's group: simulated here, streamed chunk by chunk, or `recorded` elsewhere."""
    R, T, N = len(seeds), cfg.n_periods, cfg.n_robots
    for name, size in (("repetition", R), ("period", T), ("robot", N), ("xy", 2), ("gene", 18)):
        scale(g, name, size)
    write_array(g, "seeds", seeds, ("repetition",))
    write_array(g, "genome", ctl.genome, ("gene",))
    write_array(g, "reservoir", ctl.reservoir, fixed_dims(ctl.reservoir.shape))
    chunk_t = min(T, 500)
    ds = {
        "positions": g.create_dataset("positions", (R, T, N, 2), "f4", chunks=(1, chunk_t, N, 2),
                                      compression="gzip"),
        "headings": g.create_dataset("headings", (R, T, N), "f4", chunks=(1, chunk_t, N),
                                     compression="gzip"),
    }  # fmt: skip
    traces = {**TRACES, **({name: "f4" for name in MEASURE_TRACES} if measures else {})}
    for name, dtype in traces.items():
        ds[name] = g.create_dataset(name, (R, T), dtype, chunks=(1, chunk_t), compression="gzip")
    dims = {"positions": ("repetition", "period", "robot", "xy"),
            "headings": ("repetition", "period", "robot")}  # fmt: skip
    for name, d in ds.items():
        for axis, dim in enumerate(dims.get(name, ("repetition", "period"))):
            d.dims[axis].attach_scale(g[dim])
    if recorded is None:
        fitness, field = _stream(cfg, ctl, seeds, ds, measures)
    else:
        for name, d in ds.items():
            d[...] = recorded[name]
        fitness, field = recorded["fitness"], recorded.get("robot_field")
    write_array(g, "fitness", fitness, ("repetition",))
    if measures:
        write_array(g, "robot_field", field.astype(np.float32), ("repetition", "robot"))


def _stream(cfg, ctl, seeds: np.ndarray, ds: dict, measures: bool = False):
    """Simulate one controller on `seeds`, writing each chunk's records into `ds` (datasets or
    arrays: positions, headings, TRACES and with measures MEASURE_TRACES); returns the fitness
    (R,) and, with measures, each robot's time-averaged field (R, N) (else None)."""
    from ..sim.evaluate import simulator_for  # Taichi: the report reads this module without it

    R, T, N = len(seeds), cfg.n_periods, cfg.n_robots
    sim = simulator_for(cfg, R)
    sim.reset(seeds)
    sim.set_controllers(np.repeat(ctl.genome[None], R, axis=0), ctl.reservoir)
    fitness = np.zeros(R)
    field = np.zeros((R, N))
    for ch in sim.run_chunks(record=True, measures=measures):
        interrupts.check()
        sl = slice(ch.t0, ch.t0 + ch.n)
        ds["positions"][:, sl] = ch.positions
        ds["headings"][:, sl] = ch.headings
        for name in TRACES:
            ds[name][:, sl] = getattr(ch, name)
        if measures:
            for name in MEASURE_TRACES:
                ds[name][:, sl] = ch.measure_traces[name]
            field += ch.measures["robot_field"] * ch.n
        fitness += ch.fitness_sum
    return fitness / T, (field / T if measures else None)


def record_arena(cfg, ctl, seeds: np.ndarray, measures: bool = False) -> dict:
    """One arena's recording as arrays (a cluster's work unit; `_record` writes them):
    positions (R, T, N, 2), headings (R, T, N), TRACES (R, T), with measures MEASURE_TRACES
    (R, T) and robot_field (R, N), and fitness (R,)."""
    R, T, N = len(seeds), cfg.n_periods, cfg.n_robots
    out = {"positions": np.empty((R, T, N, 2), "f4"), "headings": np.empty((R, T, N), "f4")}
    out.update({name: np.empty((R, T), dtype) for name, dtype in TRACES.items()})
    if measures:
        out.update({name: np.empty((R, T), "f4") for name in MEASURE_TRACES})
    out["fitness"], field = _stream(cfg, ctl, seeds, out, measures)
    if measures:
        out["robot_field"] = field
    return out


def read_sources(path: str | Path) -> dict[str, str] | None:
    """The run-file hashes a behaviour.h5 recorded (`rundir.run_sources`; None if none)."""
    try:
        with h5py.File(fsio.check_regular(path), "r") as f:
            sources = f.attrs.get("sources_json")
    except OSError as exc:
        raise ValueError(f"{path}: unreadable ({exc})") from None
    return None if sources is None else json.loads(sources)


def read_summary(path: str | Path) -> dict:
    """Per arena: fitness, mean order, mean collisions and the time of the highest order."""

    try:
        with h5py.File(fsio.check_regular(path), "r") as f:
            if f.attrs.get("kind") != "behaviour":
                raise ValueError(f"{path}: not a behaviour recording")
            out = {}
            for g in f.values():
                order, cfg = g["order"][()], stored_sim_config(g.attrs)
                out[cfg.arena_size] = {
                    "fitness": describe(g["fitness"][()]),
                    "order": describe(order.mean(axis=1)),
                    "collisions": describe(g["collisions"][()].mean(axis=1)),
                    "peak_order_s": float(np.argmax(order.mean(axis=0)) * cfg.control_period),
                    "shape": tuple(g["positions"].shape),
                }
                if all(name in g for name in MEASURE_TRACES):  # recorded with measures
                    out[cfg.arena_size]["measures"] = {
                        name: describe(g[name][()].mean(axis=1)) for name in MEASURE_TRACES
                    }
    except OSError as exc:
        raise ValueError(f"{path}: unreadable ({exc})") from None
    return out


def format_behaviour(summary: dict) -> str:
    lines = ["behaviour: best controller in its own arena (mean ± sd over repetitions)",
             "| arena | fitness | mean order Φ | mean collisions | peak Φ at | positions |",
             "|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for arena, s in sorted(summary.items()):
        lines.append(
            f"| {arena:g} m | {s['fitness']['mean']:.3f} ± {s['fitness']['sd']:.3f} | "
            f"{s['order']['mean']:.3f} ± {s['order']['sd']:.3f} | "
            f"{s['collisions']['mean']:.2f} ± {s['collisions']['sd']:.2f} | "
            f"{s['peak_order_s']:.1f} s | {s['shape']} |"
        )
    with_measures = {a: s["measures"] for a, s in summary.items() if "measures" in s}
    if with_measures:
        lines += ["", "behaviour measures (time averages; mean ± sd over repetitions)",
                  "| arena | " + " | ".join(MEASURE_TRACES) + " |",
                  "|---:|" + "---:|" * len(MEASURE_TRACES)]  # fmt: skip
        for arena, m in sorted(with_measures.items()):
            cells = [f"{m[n]['mean']:.3f} ± {m[n]['sd']:.3f}" for n in MEASURE_TRACES]
            lines.append(f"| {arena:g} m | " + " | ".join(cells) + " |")
    return "\n".join(lines)
