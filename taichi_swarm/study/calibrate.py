"""Calibration (issue "Fidelity"; docs/model.md, "Mechanisms"): fit the model's drive mechanisms
to logged fitness of known genomes, such as the study's own Isaac Gym runs
(`taichi_swarm/data/study_evolution.h5`), or real-robot fitness of known genomes.

The data: per arena, genomes (runs, generations, P, 18) with their reservoirs (runs, 9, 9) and
the fitness the other simulator (or the robots) logged for them (runs, generations, P). Each
genome is scored here as in the study: its run's reservoir, R = 2 fresh spawns, the minimum.
The spawn seeds are fixed (purpose `CALIBRATION_PURPOSE` of the calibration seed, key (arena in
mm, run, generation, candidate, repetition)), so every parameter setting is scored on the same
spawns (common random numbers) and the loss is a deterministic function of the parameters.

Statistics per arena x generation (`statistics`): the population mean and sd of the fitness
(all runs' candidates pooled) and the mean over runs of the best candidate. The loss
(`loss`) is the sum over arena x generation x statistic of ((ours - logged) / tolerance)^2
with the tolerances of `TOLERANCES` (0.025 for mean and sd, 0.04 for best per run); `worst` is
the largest |ours - logged| / tolerance, the pass mark is worst <= 1. The fit minimises the loss
over the fit runs with CMA-ES (pycma) inside the parameters' bounds; held-out runs are scored
once at the end. Each evaluation is logged (`calibration.h5`), and a rerun replays the logged
evaluations (CMA-ES is seeded, so it asks the same points again) instead of simulating them.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..config import SimConfig, check_file, check_int, check_keys, fail, is_number, load_toml
from ..sim.seeds import arena_millimetres
from .fsio import PathError, check_regular, write_atomic

CALIBRATION_PURPOSE = 5  # spawn seeds of calibration scoring (docs/model.md §6 purposes 0-4 taken)
STATISTICS = ("mean", "sd", "best")
TOLERANCES = {"mean": 0.025, "sd": 0.025, "best": 0.04}
# What can be fitted: SimConfig fields with their physical bounds.
PARAMETERS = {
    "wheel_efficiency": (0.2, 1.0),
    "heading_noise": (0.0, 1.5),
    "contact_friction": (0.0, 0.95),
    "max_turn_rate": (0.05, 0.6283),
    "body_wheel_base": (0.06, 0.2),
}


@dataclass
class LoggedRuns:
    """One arena's logged data: genomes (runs, G, P, 18), reservoirs (runs, 9, 9), fitness
    (runs, G, P) as logged, with the run indices (runs,) and generation numbers (G,)."""

    arena: float
    runs: np.ndarray
    generations: np.ndarray
    genomes: np.ndarray
    reservoirs: np.ndarray
    fitness: np.ndarray

    def subset(self, runs) -> LoggedRuns:
        """Only the runs with these indices (a fit or held-out set)."""
        rows = [int(np.flatnonzero(self.runs == r)[0]) for r in runs]
        return LoggedRuns(self.arena, self.runs[rows], self.generations, self.genomes[rows],
                          self.reservoirs[rows], self.fitness[rows])  # fmt: skip


def load_logged(path: str | Path) -> dict[float, LoggedRuns]:
    """Read a study file (groups arena<L> with genomes, genome_fitness, reservoir and the root
    attributes runs and generations_with_genomes, as `study_evolution.h5`); one-line errors."""
    path = check_file("STUDY_H5", path)
    try:
        with h5py.File(path, "r") as f:
            runs = np.asarray(f.attrs["runs"], dtype=np.int64)
            gens = np.asarray(f.attrs["generations_with_genomes"], dtype=np.int64)
            out = {}
            for name, g in f.items():
                if not (isinstance(g, h5py.Group) and name.startswith("arena")):
                    continue
                arena = float(g.attrs.get("arena_size", name[len("arena") :]))
                genomes, fitness = g["genomes"][()], g["genome_fitness"][()]
                reservoirs = g["reservoir"][()]
                want = (len(runs), len(gens))
                if genomes.shape[:2] != want or fitness.shape != genomes.shape[:3]:
                    raise ValueError(
                        f"STUDY_H5: {path} [{name}]: genomes {genomes.shape} and genome_fitness "
                        f"{fitness.shape} do not match {len(runs)} runs x {len(gens)} generations"
                    )
                for label, values in (("genome_fitness", fitness), ("genomes", genomes),
                                      ("reservoir", reservoirs)):  # fmt: skip
                    _check_finite(path, name, label, values, runs, gens)
                out[arena] = LoggedRuns(arena, runs, gens, genomes, reservoirs, fitness)
    except OSError as exc:
        raise ValueError(f"STUDY_H5: {path} is not a readable HDF5 file ({exc})") from None
    except KeyError as exc:
        raise ValueError(f"STUDY_H5: {path} lacks {exc} (see `calibrate --help`)") from None
    if not out:
        raise ValueError(f"STUDY_H5: {path} holds no arena<L> group")
    return dict(sorted(out.items()))


def _check_finite(path: Path, group: str, label: str, values: np.ndarray, runs, gens) -> None:
    """ValueError naming the first entry of a logged dataset that is not a finite number (a NaN
    fitness made every loss NaN, and the fit "finished" with loss nan)."""
    try:
        bad = ~np.isfinite(np.asarray(values, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"STUDY_H5: {path} [{group}]: {label} is not numeric") from None
    if not bad.any():
        return
    first = np.argwhere(bad)[0]
    where = f"first at run {runs[first[0]]}"
    if label == "genome_fitness":
        where += f", generation {gens[first[1]]}, candidate {first[2]}"
    raise ValueError(f"STUDY_H5: {path} [{group}]: {label} holds {int(bad.sum())} values that "
                     f"are not finite numbers ({where}); calibration needs every one")  # fmt: skip


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    import hashlib

    with open(check_file("STUDY_H5", path), "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def log_key(cc: CalibrationConfig, study: str | Path) -> dict[str, Any]:
    """What the loss at a point depends on, which the evaluation log records and a rerun must
    match to replay it: the study file (its SHA-256), the parameters fitted (in order) and the
    settings that choose and score its data (the fixed model, the fit runs, the generations,
    the repetitions and the seed). The start values and the budget change which points are
    asked, not the loss at a point."""
    return {"study_sha256": file_sha256(study), "parameters": list(cc.fit), "sim": cc.sim,
            "fit_runs": list(cc.fit_runs), "repetitions": cc.repetitions, "seed": cc.seed,
            "generations": None if cc.generations is None else list(cc.generations)}  # fmt: skip


def statistics(fitness: np.ndarray) -> dict[str, np.ndarray]:
    """fitness (runs, G, P) -> mean, sd (G,) over all runs' candidates, best (G,) the mean over
    runs of each run's best candidate."""
    pooled = fitness.transpose(1, 0, 2).reshape(fitness.shape[1], -1)
    return {"mean": pooled.mean(axis=1), "sd": pooled.std(axis=1, ddof=1),
            "best": fitness.max(axis=2).mean(axis=0)}  # fmt: skip


def loss(ours: dict, logged: dict) -> tuple[float, float]:
    """(sum of squared deviations in tolerances, worst |deviation| / tolerance) over every
    arena x generation x statistic; ours and logged map arena -> `statistics`."""
    devs = np.concatenate([np.abs(ours[a][k] - logged[a][k]) / TOLERANCES[k]
                           for a in logged for k in STATISTICS])  # fmt: skip
    return float(np.sum(devs**2)), float(np.max(devs))


@dataclass(frozen=True)
class CalibrationConfig:
    """A calibration: which SimConfig fields to fit (x0 each, inside PARAMETERS' bounds), the
    fixed model (other SimConfig fields), the fit / held-out runs, repetitions, seed and
    CMA-ES budget. The `[calibrate]` table of a TOML file."""

    fit: dict[str, float] = field(
        default_factory=lambda: {"wheel_efficiency": 0.6, "heading_noise": 0.2}
    )
    sim: dict[str, Any] = field(default_factory=lambda: {"body_wheel_base": 0.095})
    fit_runs: tuple[int, ...] = tuple(range(14))
    holdout_runs: tuple[int, ...] = tuple(range(14, 20))
    generations: tuple[int, ...] | None = None  # None: every logged generation
    repetitions: int = 2
    seed: int = 2022
    evaluations: int = 40  # CMA-ES budget (loss evaluations)
    popsize: int = 6
    sigma0: float = 0.25  # initial step, in units of each parameter's bounds

    def __post_init__(self) -> None:
        if not isinstance(self.fit, dict) or not self.fit:
            fail("calibrate.fit", f"a table of parameters among {', '.join(PARAMETERS)}", self.fit)
        for name, x0 in self.fit.items():
            if name not in PARAMETERS:
                fail("calibrate.fit", f"parameters among {', '.join(PARAMETERS)}", name)
            lo, hi = PARAMETERS[name]
            if not (is_number(x0) and lo <= x0 <= hi):
                fail(f"calibrate.fit.{name}", f"a start value in [{lo}, {hi}]", x0)
        for name in ("fit_runs", "holdout_runs"):
            runs = getattr(self, name)
            if not isinstance(runs, list | tuple) or not all(isinstance(r, int) for r in runs):
                fail(f"calibrate.{name}", "a list of run indices", runs)
            object.__setattr__(self, name, tuple(runs))
        if not self.fit_runs:
            fail("calibrate.fit_runs", "at least one run", self.fit_runs)
        if set(self.fit_runs) & set(self.holdout_runs):
            fail("calibrate.holdout_runs", "runs not in fit_runs", self.holdout_runs)
        if self.generations is not None:
            object.__setattr__(self, "generations", tuple(self.generations))
        check_int("calibrate.repetitions", self.repetitions)
        check_int("calibrate.seed", self.seed, minimum=0)
        check_int("calibrate.evaluations", self.evaluations)
        check_int("calibrate.popsize", self.popsize, minimum=2)
        if not (is_number(self.sigma0) and 0 < self.sigma0 <= 1):
            fail("calibrate.sigma0", "a number in (0, 1]", self.sigma0)
        self.model({})  # the fixed model must be a valid SimConfig

    def model(self, params: dict[str, float], arena: float = 10.0) -> SimConfig:
        """The SimConfig of one parameter setting in one arena."""
        values = {**self.sim, **params, "arena_size": float(arena)}
        return SimConfig.from_dict(values, where="calibrate.sim")

    @classmethod
    def from_toml(cls, path: str | Path | None, **flags: Any) -> CalibrationConfig:
        """Defaults, then the TOML table [calibrate] of `path`, then flags that are not None."""
        values: dict[str, Any] = {}
        if path is not None:
            table = load_toml(path).get("calibrate", {})
            check_keys(table, set(cls.__dataclass_fields__), f"{path} [calibrate]")
            values.update(table)
        values.update({k: v for k, v in flags.items() if v is not None})
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}  # fmt: skip


@functools.lru_cache(maxsize=16)
def _score_seeds(seed: int, arena: float, runs: tuple, generations: tuple, population: int,
                 reps: int) -> np.ndarray:  # fmt: skip
    # the same seeds for every loss evaluation of a fit: drawn once, not per evaluation
    out = _draw_score_seeds(seed, arena, runs, generations, population, reps)
    out.flags.writeable = False
    return out


def score_seeds(seed: int, arena: float, runs, generations, population: int, reps: int):
    """(runs, G, P, R) uint64: the fixed spawn seeds of calibration scoring (cached)."""
    return _score_seeds(int(seed), float(arena), tuple(int(r) for r in runs),
                        tuple(int(g) for g in generations), int(population), int(reps))  # fmt: skip


def _draw_score_seeds(seed: int, arena: float, runs, generations, population: int, reps: int):
    a = arena_millimetres(arena)
    out = np.empty((len(runs), len(generations), population, reps), dtype=np.uint64)
    for i, r in enumerate(runs):
        for j, g in enumerate(generations):
            for c in range(population):
                for k in range(reps):
                    ss = np.random.SeedSequence(seed, spawn_key=(CALIBRATION_PURPOSE, a, int(r),
                                                                 int(g), c, k))  # fmt: skip
                    out[i, j, c, k] = ss.generate_state(1, np.uint64)[0]
    return out


def score(cc: CalibrationConfig, params: dict[str, float], data: LoggedRuns) -> np.ndarray:
    """Fitness (runs, G, P) of every logged genome in this model: min over R fixed spawns."""
    from ..sim.evaluate import evaluate  # Taichi: only once input is checked

    n_runs, G, P, n = data.genomes.shape
    seeds = score_seeds(cc.seed, data.arena, data.runs, data.generations, P, cc.repetitions)
    w = np.repeat(data.reservoirs, G * P, axis=0)
    fit = evaluate(cc.model(params, data.arena), data.genomes.reshape(-1, n), w,
                   seeds.reshape(-1, cc.repetitions))  # fmt: skip
    return fit.reshape(n_runs, G, P)


def _select_generations(cc: CalibrationConfig, data: LoggedRuns) -> LoggedRuns:
    if cc.generations is None:
        return data
    missing = sorted(set(cc.generations) - set(data.generations.tolist()))
    if missing:
        fail("calibrate.generations", f"logged generations {data.generations.tolist()}", missing)
    cols = [int(np.flatnonzero(data.generations == g)[0]) for g in cc.generations]
    return LoggedRuns(data.arena, data.runs, data.generations[cols], data.genomes[:, cols],
                      data.reservoirs, data.fitness[:, cols])  # fmt: skip


class Evaluations:
    """The log of loss evaluations (calibration.h5): parameters, loss and worst per evaluation,
    appended atomically, under the `key` of the calibration (`log_key`); `lookup` returns a
    logged result for the same parameters (replay). A log of another calibration (another key,
    or none), or a file that is no such log, is refused with one line naming it."""

    def __init__(self, path: Path, names: list[str], key: dict[str, Any]):
        self.path, self.names, self.key = Path(path), names, key
        self.x = np.zeros((0, len(names)))
        self.values = np.zeros((0, 2))
        if self.path.exists():
            self.x, self.values = self._read()

    def _read(self) -> tuple[np.ndarray, np.ndarray]:
        path, again = self.path, "use another --out, or remove it to start again"
        try:
            with h5py.File(check_regular(path), "r") as f:
                lacks = [n for n in ("x", "loss_worst") if not isinstance(f.get(n), h5py.Dataset)]
                lacks += [f"attribute {n}" for n in ("parameters",) if n not in f.attrs]
                if lacks:
                    raise KeyError(", ".join(lacks))
                stored = f.attrs.get("key_json")
                x, values = f["x"][()], f["loss_worst"][()]
                names = json.loads(f.attrs["parameters"])
        except (OSError, KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, PathError):
                raise
            why = f"it lacks {exc.args[0]}" if isinstance(exc, KeyError) else (
                str(exc).splitlines()[0])  # fmt: skip
            raise ValueError(f"--out: {path} is not an evaluation log of calibrate ({why}); "
                             f"{again}") from None  # fmt: skip
        if stored is None:
            raise ValueError(f"--out: {path} records no key of the calibration it logs (an "
                             "earlier version wrote it), so a replay could give another "
                             f"calibration's losses; {again}")  # fmt: skip
        stored = json.loads(stored)
        if stored != json.loads(json.dumps(self.key)) or list(names) != self.names:
            diff = sorted(k for k in set(stored) | set(self.key)
                          if stored.get(k) != json.loads(json.dumps(self.key.get(k))))  # fmt: skip
            what = ", ".join("the study file" if k == "study_sha256" else k for k in diff)
            raise ValueError(f"--out: {path} logs the evaluations of another calibration "
                             f"({what or 'parameters'} differ); {again}")  # fmt: skip
        if x.ndim != 2 or x.shape[1] != len(self.names) or values.shape != (len(x), 2):
            raise ValueError(f"--out: {path} is not an evaluation log of calibrate (x "
                             f"{x.shape}, loss_worst {values.shape}); {again}")  # fmt: skip
        # a loss of finite logged data is finite: anything else is damage, and a NaN replayed
        # as a loss steers the fit silently
        for label, rows in (("x", x), ("loss_worst", values)):
            bad = ~np.isfinite(np.asarray(rows, dtype=float)).all(axis=1)
            if bad.any():
                raise ValueError(f"--out: {path} holds values that are not finite numbers "
                                 f"({label} of evaluation {int(np.flatnonzero(bad)[0])}); a "
                                 "calibration logs only finite ones, so the log is damaged: "
                                 f"{again}")  # fmt: skip
        return x, values

    def lookup(self, x: np.ndarray) -> tuple[float, float] | None:
        hit = np.flatnonzero(np.all(self.x == x, axis=1))
        return tuple(self.values[hit[0]]) if len(hit) else None

    def append(self, x: np.ndarray, value: tuple[float, float]) -> None:
        from .h5io import atomic_file

        self.x = np.vstack([self.x, x])
        self.values = np.vstack([self.values, value])
        with atomic_file(self.path) as f:
            f.attrs["parameters"] = json.dumps(self.names)
            f.attrs["key_json"] = json.dumps(self.key, sort_keys=True)
            f["x"], f["loss_worst"] = self.x, self.values


def residual_rows(ours: dict, logged: dict, generations) -> list[dict]:
    """One row per arena x generation x statistic: ours, logged, deviation in tolerances."""
    rows = []
    for arena in logged:
        for j, g in enumerate(generations):
            for k in STATISTICS:
                o, s = float(ours[arena][k][j]), float(logged[arena][k][j])
                rows.append({"arena": arena, "generation": int(g), "statistic": k, "ours": o,
                             "logged": s, "deviation": (o - s) / TOLERANCES[k]})  # fmt: skip
    return rows


def calibrate(study: str | Path, out: str | Path, cc: CalibrationConfig, progress=None,
              echo=print) -> dict:  # fmt: skip
    """Fit cc.fit to the logged data of `study`; write calibration.json, residuals.md, the
    figure and the evaluation log into `out`; returns the result (calibration.json)."""
    data = {a: _select_generations(cc, d) for a, d in load_logged(study).items()}
    for name in ("fit_runs", "holdout_runs"):
        runs = getattr(cc, name)
        have = next(iter(data.values())).runs.tolist()
        if not set(runs) <= set(have):
            fail(f"calibrate.{name}", f"runs logged in {study} ({have[0]}-{have[-1]})", runs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(cc.fit)
    lo = np.array([PARAMETERS[n][0] for n in names])
    hi = np.array([PARAMETERS[n][1] for n in names])
    fit_set = {a: d.subset(cc.fit_runs) for a, d in data.items()}
    logged_fit = {a: statistics(d.fitness) for a, d in fit_set.items()}
    log = Evaluations(out / "calibration.h5", names, log_key(cc, study))
    asked = set()  # the points of this fit: the log may hold more (another budget's)

    def evaluate_loss(u: np.ndarray) -> tuple[float, float]:
        x = lo + np.clip(u, 0, 1) * (hi - lo)  # CMA-ES works in the unit box
        asked.add(tuple(x.tolist()))
        hit = log.lookup(x)
        if hit is None:
            params = dict(zip(names, x.tolist(), strict=True))
            ours = {a: statistics(score(cc, params, d)) for a, d in fit_set.items()}
            hit = loss(ours, logged_fit)
            log.append(x, hit)
        if progress is not None:
            progress(x, hit)
        return hit

    import cma

    u0 = (np.array([cc.fit[n] for n in names]) - lo) / (hi - lo)
    opts = {"bounds": [0, 1], "popsize": cc.popsize, "seed": cc.seed + 1, "maxfevals":
            cc.evaluations, "verbose": -9, "tolx": 1e-3}  # fmt: skip
    if len(names) == 1:  # pycma needs two dimensions: fit a line search instead
        from scipy.optimize import minimize_scalar

        res = minimize_scalar(lambda v: evaluate_loss(np.array([v]))[0], bounds=(0, 1),
                              method="bounded", options={"maxiter": cc.evaluations,
                                                         "xatol": 1e-3})  # fmt: skip
        u_best = np.array([res.x])
    else:
        es = cma.CMAEvolutionStrategy(u0, cc.sigma0, opts)
        while not es.stop():
            asks = es.ask()
            es.tell(asks, [evaluate_loss(np.asarray(u))[0] for u in asks])
        u_best = np.asarray(es.result.xbest)
    x_best = lo + np.clip(u_best, 0, 1) * (hi - lo)
    best = dict(zip(names, x_best.tolist(), strict=True))
    # uncertainty: the loss's curvature along each parameter (a parabola through +-h)
    sigma = {}
    base = evaluate_loss(u_best)[0]
    for i, n in enumerate(names):
        h = 0.05
        up, down = u_best.copy(), u_best.copy()
        up[i], down[i] = min(u_best[i] + h, 1), max(u_best[i] - h, 0)
        step = (up[i] - down[i]) / 2
        curv = (evaluate_loss(up)[0] - 2 * base + evaluate_loss(down)[0]) / max(step, 1e-9) ** 2
        # loss = sum of squared deviations in tolerances: +1 is one tolerance-unit worse
        sigma[n] = float(math.sqrt(2.0 / curv) * (hi[i] - lo[i])) if curv > 0 else float("nan")
    result = {"study": str(study), "config": cc.to_dict(), "parameters": best,
              "uncertainty": sigma, "tolerances": TOLERANCES, "evaluations": len(asked),
              "sets": {}}  # fmt: skip
    for label, runs in (("fit", cc.fit_runs), ("holdout", cc.holdout_runs)):
        if not runs:
            continue
        subset = {a: d.subset(runs) for a, d in data.items()}
        ours = {a: statistics(score(cc, best, d)) for a, d in subset.items()}
        logged = {a: statistics(d.fitness) for a, d in subset.items()}
        total, worst = loss(ours, logged)
        gens = next(iter(data.values())).generations
        result["sets"][label] = {"runs": list(runs), "loss": total, "worst": worst,
                                 "residuals": residual_rows(ours, logged, gens)}  # fmt: skip
    write_atomic(out / "calibration.json", json.dumps(result, indent=1))
    write_atomic(out / "residuals.md", residual_markdown(result))
    echo(residual_markdown(result))
    return result


def residual_markdown(result: dict) -> str:
    """The fitted parameters and, per set, a residual table arena x generation (ours / logged
    for mean, sd and best per run, and the worst deviation in tolerances)."""
    p, u = result["parameters"], result["uncertainty"]
    lines = ["# Calibration", "", f"Data: `{result['study']}`", "",
             "| parameter | fitted | ± (curvature) |", "|---|---:|---:|"]  # fmt: skip
    lines += [f"| {n} | {v:.4g} | {u[n]:.2g} |" for n, v in p.items()]
    for label, s in result["sets"].items():
        lines += ["", f"## {label} runs {s['runs'][0]}–{s['runs'][-1]}: loss {s['loss']:.2f}, "
                  f"worst {s['worst']:.2f} tolerances", "",
                  "| arena | generation | mean ours / logged | sd ours / logged | "
                  "best per run ours / logged |", "|---:|---:|---:|---:|---:|"]  # fmt: skip
        rows = {(r["arena"], r["generation"], r["statistic"]): r for r in s["residuals"]}
        for a, g in dict.fromkeys((r["arena"], r["generation"]) for r in s["residuals"]):
            cells = [f"{rows[a, g, k]['ours']:.3f} / {rows[a, g, k]['logged']:.3f}"
                     for k in STATISTICS]  # fmt: skip
            lines.append(f"| {a:g} m | {g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
