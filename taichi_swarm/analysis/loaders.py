"""Read an experiment's HDF5 files into xarray for the figures and tables (docs/model.md §3 and
§8; the schemas are in docs/runlog.md, `study/retests.py` and `study/behaviour.py`).

- `load_evolution(runs_dir)`: best-so-far fitness per generation of every run, dims
  (arena, run, generation), NaN where a run has fewer generations than the longest one;
- `load_map_elites(runs_dir)`: a MAP-Elites experiment's QD score and coverage per iteration,
  dims (arena, run, generation), and each run's final archive, dims (arena, run, <descriptor>...);
- `load_crossval(src)`, `load_scalability(src)`: the re-test fitness tables, dims
  (controller_arena, test_arena | n_robots, repetition), with the Mann-Whitney rows of the file
  in `attrs["statistics"]`;
- `load_behaviour(src, arena)`: one arena's recording, dims (repetition, time, robot, xy), time
  in s (the controller periods times the control period);
- `load_robustness(src)`, `load_ratios(src)`, `load_adaptive(src)`: the follow-ups' re-tests
  as their modules read them (`study.robustness.read`, ...), a dict of arrays.

Every variable and coordinate of the Datasets carries CF-style `long_name` and `units` attributes
(docs/runlog.md, "Labels"), so `ds.fitness.plot()` labels its axes: the file's, or, for a file
written before them, its writer's table (`h5io.labels_of`); the dict loaders give them as
`labels`, {name: {"long_name", "units"}}.

`src` is the experiment directory or the file itself. A file that is not there raises
`MissingData` (a ValueError), so the report can skip the figures it feeds.
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import h5py
import numpy as np
import xarray as xr

from ..config import SimConfig
from ..sim.landscapes import field_grid
from ..sim.measures import LABELS as MEASURE_LABELS
from ..sim.measures import SWARM as MEASURE_TRACES
from ..study import runlog
from ..study.behaviour import VARIABLES as BEHAVIOUR_VARIABLES
from ..study.fsio import check_regular
from ..study.h5io import label_of, labels_of
from ..study.rundir import (
    RETEST_AXIS,
    RETEST_VARIABLES,
    foreign_run,
    load_experiment,
    read_retest,
    run_paths,
    stored_sim_config,
)  # fmt: skip


class MissingData(ValueError):
    """The file a figure needs does not exist (yet)."""


def experiment_dir(path: str | Path, option: str = "RUNS_DIR") -> Path:
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"{option}: no such directory {str(path)!r}")
    return path


def _file(src: str | Path, name: str, option: str) -> Path:
    src = Path(src)
    path = check_regular(src / name if src.is_dir() else src)  # a FIFO: named, not opened
    if not path.is_file():
        raise MissingData(f"{option}: no {name} at {str(path)!r}")
    return path


RUN_INDEX = {"long_name": "run index k (run<k>.h5)", "units": "1"}  # the Datasets' run coordinate


def cf_labels(table: dict, *names: str) -> dict[str, dict]:
    """{name: {"long_name", "units"}} of names from a writer's table (`h5io.label_of`)."""
    out = {}
    for name in names:
        long_name, units = label_of(name, table) or ("", "")
        out[name] = {"long_name": long_name, **({"units": units} if units else {})}
    return out


def labelled(ds: xr.Dataset, labels: dict[str, dict]) -> xr.Dataset:
    """ds with the long_name and units of `labels` on each of its variables and coordinates."""
    for name, attrs in labels.items():
        if name in ds.variables:
            ds[name].attrs.update(attrs)
    return ds


def load_evolution(runs_dir: str | Path) -> xr.Dataset:
    """best_fitness (arena, run, generation) over every readable run of the experiment (a run
    file of another experiment, `rundir.foreign_run`, is skipped as summary skips it); status
    (arena, run), "missing" for a run not read."""
    runs_dir = experiment_dir(runs_dir)
    exp = load_experiment(runs_dir)
    curves, status = {}, {}
    for arena in exp.arenas:
        for k, path in enumerate(run_paths(runs_dir, exp, arena)):
            if not path.exists():
                continue
            try:
                data = runlog.read_run(path)  # a damaged file is skipped, with its reason
            except ValueError as exc:
                warnings.warn(f"{exc}; skipped", stacklevel=2)
                continue
            why = foreign_run(data, exp, arena, k, path)
            if why:
                warnings.warn(f"{why}; skipped", stacklevel=2)
                continue
            curves[arena, k] = data["best_fitness"]
            status[arena, k] = str(data["attrs"].get("status", ""))
    if not any(len(c) for c in curves.values()):
        raise MissingData(f"RUNS_DIR: {runs_dir} holds no evolution run with a generation")
    arenas = [a for a in exp.arenas if any(key[0] == a for key in curves)]
    G = max(len(c) for c in curves.values())  # a run read with no generation: NaN throughout
    best = np.full((len(arenas), exp.runs, G), np.nan)
    stat = np.full((len(arenas), exp.runs), "missing", dtype=object)
    for (arena, k), c in curves.items():
        best[arenas.index(arena), k, : len(c)] = c
        stat[arenas.index(arena), k] = status[arena, k]
    cfg = exp.sim_config(exp.arenas[0])
    labels = cf_labels(runlog.VARIABLE_ATTRS, "best_fitness", "arena", "generation")
    labels["run"] = RUN_INDEX
    labels["status"] = {"long_name": "status of the run file (missing: not read)"}
    ds = xr.Dataset(
        {
            "best_fitness": (("arena", "run", "generation"), best),
            "status": (("arena", "run"), stat.astype(str)),
        },
        coords={
            "arena": ("arena", np.array(arenas, float)),
            "run": np.arange(exp.runs),
            "generation": np.arange(G),
        },
        attrs={
            "experiment": exp.name,
            "duration": cfg.duration,
            "n_robots": cfg.n_robots,
            "population": exp.population,
            "generations_planned": exp.generations,
            "repetitions": exp.repetitions,
            "optimiser": exp.optimiser_name,
            "aggregate": exp.aggregate,
        },
    )
    return labelled(ds, labels)


def load_map_elites(runs_dir: str | Path) -> xr.Dataset:
    """qd_score, coverage (arena, run, generation) and archive (arena, run, d_1, .., d_m): the
    objective of each cell of the last logged archive (NaN empty) over the descriptor axes,
    whose coordinates are the cells' centres; NaN where a run is missing or shorter."""
    runs_dir = experiment_dir(runs_dir)
    exp = load_experiment(runs_dir)
    if exp.optimiser_name != "map_elites":
        raise MissingData(f"map_elites: {runs_dir} is a {exp.optimiser_name} experiment, not "
                          "MAP-Elites")  # fmt: skip
    c = exp.optimiser
    rows = {}
    for arena in exp.arenas:
        for k, path in enumerate(run_paths(runs_dir, exp, arena)):
            if not path.exists():
                continue
            try:
                with runlog.open_run(path) as f:
                    runlog.verify(f, path)
                    evo = f["evolution"]
                    if evo["generation"].shape[0]:
                        rows[arena, k] = {n: evo[n][()] for n in ("qd_score", "coverage")}
                        rows[arena, k]["archive"] = evo["archive_objective"][-1]
            except (ValueError, KeyError, OSError) as exc:  # OSError: a damaged chunk
                warnings.warn(f"{path}: {exc}; skipped", stacklevel=2)
    if not rows:
        raise MissingData(f"map_elites: {runs_dir} holds no MAP-Elites run with an iteration")
    arenas = [a for a in exp.arenas if any(key[0] == a for key in rows)]
    G = max(len(r["qd_score"]) for r in rows.values())
    curves = {n: np.full((len(arenas), exp.runs, G), np.nan) for n in ("qd_score", "coverage")}
    archive = np.full((len(arenas), exp.runs, *c.cells), np.nan)
    for (arena, k), r in rows.items():
        i = arenas.index(arena)
        for n in curves:
            curves[n][i, k, : len(r[n])] = r[n]
        archive[i, k] = r["archive"].reshape(c.cells)
    dims = tuple(c.descriptors)
    centres = {d: lo + (np.arange(n) + 0.5) * (hi - lo) / n
               for d, n, (lo, hi) in zip(dims, c.cells, c.ranges, strict=True)}  # fmt: skip
    ds = xr.Dataset(
        {**{n: (("arena", "run", "generation"), v) for n, v in curves.items()},
         "archive": (("arena", "run", *dims), archive)},
        coords={"arena": np.array(arenas, float), "run": np.arange(exp.runs),
                "generation": np.arange(G), **centres},
        attrs={"experiment": exp.name, "descriptors": list(dims), "cells": list(c.cells),
               "ranges": [list(r) for r in c.ranges], "qd_score_offset": c.qd_score_offset},
    )  # fmt: skip
    labels = cf_labels(runlog.VARIABLE_ATTRS, "qd_score", "coverage", "arena", "generation")
    labels["archive"] = cf_labels(runlog.VARIABLE_ATTRS, "archive_objective")["archive_objective"]
    labels["run"] = RUN_INDEX
    for d in dims:  # a descriptor's cell centres, in the measure's units
        labels[d] = cf_labels(MEASURE_LABELS, d)[d]
        labels[d]["long_name"] = f"{labels[d]['long_name'] or d} (cell centre)"
    return labelled(ds, labels)


def _retest(src: str | Path, kind: str) -> xr.Dataset:
    path = _file(src, f"{kind}.h5", kind)
    r = read_retest(path, kind)
    return retest_dataset(kind, r, {"path": str(path), "run": r["run"].tolist()})


def retest_dataset(kind: str, r: dict, attrs: dict | None = None) -> xr.Dataset:
    """The Dataset of a crossval / scalability re-test (`load_crossval`'s layout) from its
    arrays (`rundir.read_retest`'s, or `retests.crossval`'s): fitness (controller_arena,
    test_arena | n_robots, repetition), final_positions (scalability, where given); the JSON
    attributes statistics, retest, experiment and sources where given; labelled as the file is
    (its `labels`) or from the re-tests' table."""
    axis = RETEST_AXIS[kind]
    dims = ("controller_arena", axis, "repetition")
    data = {"fitness": (dims, r["fitness"])}
    if r.get("final_positions") is not None:
        data["final_positions"] = ((*dims, "robot", "xy"), r["final_positions"])
    coords = {"controller_arena": np.asarray(r["controller_arena"], float),
              axis: np.asarray(r[axis]),
              "repetition": np.arange(np.shape(r["fitness"])[2])}  # fmt: skip
    attrs = {**{k: r[k] for k in ("statistics", "retest", "experiment", "sources") if k in r},
             **(attrs or {})}  # fmt: skip
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    labels = r.get("labels") or cf_labels(RETEST_VARIABLES, *ds.variables)
    return labelled(ds, labels)


def load_crossval(src: str | Path) -> xr.Dataset:
    """fitness (controller_arena, test_arena, repetition) of crossval.h5 (arenas in m)."""
    return _retest(src, "crossval")


def load_scalability(src: str | Path) -> xr.Dataset:
    """fitness (controller_arena, n_robots, repetition) and final_positions of scalability.h5
    (robots beyond a condition's N are NaN)."""
    return _retest(src, "scalability")


def load_robustness(src: str | Path) -> dict:
    """robustness.h5 (`study.robustness.read`): fitness (controller, noise, failure, switch,
    repetition), its statistics and the labels (long_name, units) of its arrays."""
    from ..study import robustness

    return robustness.read(_file(src, "robustness.h5", "robustness"))


def load_ratios(src: str | Path) -> dict:
    """ratios.h5 (`study.ratios.read`): fitness (controller_arena, ratio, distance,
    repetition), the group sizes, the statistics and the labels (long_name, units) of its
    arrays."""
    from ..study import ratios

    return ratios.read(_file(src, "ratios.h5", "ratios"))


def load_adaptive(src: str | Path) -> dict:
    """adaptive.h5 (`study.adaptive.read`): fitness (variant, distance, repetition), the
    statistics and the labels (long_name, units) of its arrays."""
    from ..study import adaptive

    return adaptive.read(_file(src, "adaptive.h5", "adaptive"))


def behaviour_arenas(src: str | Path) -> list[float]:
    """The arenas (m) recorded in a behaviour.h5."""
    path = _file(src, "behaviour.h5", "behaviour")
    with _open_behaviour(path) as f:
        return sorted(stored_sim_config(g.attrs).arena_size for g in f.values())


@contextlib.contextmanager
def _open_behaviour(path: Path):
    """A behaviour.h5 open for the block; what HDF5 raises while the block reads it (a damaged
    chunk: an OSError that names no file) becomes one line naming the file."""
    try:
        f = h5py.File(check_regular(path), "r")
    except OSError as exc:
        raise ValueError(f"behaviour: {path} is unreadable ({exc})") from None
    with f:
        if f.attrs.get("kind") != "behaviour":
            raise ValueError(f"behaviour: {path} is not a behaviour recording")
        try:
            yield f
        except (OSError, KeyError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"behaviour: {path} is damaged and cannot be read ({why})") from None


def load_behaviour(src: str | Path, arena: float, option: str = "--arena") -> xr.Dataset:
    """One arena's recording: positions (repetition, time, robot, xy) m, headings (repetition,
    time, robot) rad, mean_field f_t, order Phi and collisions (repetition, time), fitness and
    seeds (repetition); with measures also alignment, cohesion, separation, n_groups, movement
    (repetition, time) and robot_field (repetition, robot); time in s."""
    path = _file(src, "behaviour.h5", "behaviour")
    with _open_behaviour(path) as f:
        groups = {stored_sim_config(g.attrs).arena_size: g for g in f.values()}
        if float(arena) not in groups:
            have = ", ".join(f"{a:g}" for a in sorted(groups)) or "none"
            raise ValueError(
                f"{option}: {float(arena):g} m is not recorded in {path} (arenas: {have})"
            )
        g = groups[float(arena)]
        dt = stored_sim_config(g.attrs).control_period
        names = ["positions", "headings", "mean_field", "order", "collisions", "fitness"]
        names += [n for n in (*MEASURE_TRACES, "robot_field", "seeds") if n in g]
        data = {name: g[name][()] for name in names}
        attrs = {
            k: runlog.plain_value(g.attrs[k])
            for k in ("run", "evolution_fitness", "sim_config_json")
        }
        labels = labels_of(g, [*names, "time", "repetition", "robot", "xy"], BEHAVIOUR_VARIABLES)
    ds = behaviour_dataset(data, dt, {**attrs, "path": str(path), "record_every": 1})
    return labelled(ds, labels)


def behaviour_dataset(data: dict, row_seconds: float, attrs: dict) -> xr.Dataset:
    """The Dataset of one arena's recording (`load_behaviour`'s layout) from its arrays:
    positions (R, T, N, 2) m, headings (R, T, N) rad, the traces (R, T) (mean_field, order,
    collisions and any of MEASURE_TRACES), fitness, seeds (R,) and robot_field (R, N) where
    given; time = row index x row_seconds (s). Labelled from the behaviour table
    (`study.behaviour.VARIABLES`)."""
    R, T, N = data["headings"].shape
    rt, rtn = ("repetition", "time"), ("repetition", "time", "robot")
    dims = {"positions": (*rtn, "xy"), "headings": rtn, "fitness": ("repetition",),
            "seeds": ("repetition",), "robot_field": ("repetition", "robot")}  # fmt: skip
    ds = xr.Dataset(
        {name: (dims.get(name, rt), value) for name, value in data.items()},
        coords={
            "time": np.arange(T) * row_seconds,
            "repetition": np.arange(R),
            "robot": np.arange(N),
            "xy": np.arange(2),
        },  # fmt: skip
        attrs=attrs,
    )
    return labelled(ds, cf_labels(BEHAVIOUR_VARIABLES, *ds.variables))


def load_behaviour_all(src: str | Path) -> dict[float, xr.Dataset]:
    """Every arena of a behaviour.h5, by arena size (m)."""
    return {a: load_behaviour(src, a) for a in behaviour_arenas(src)}


def sim_config_of(ds: xr.Dataset) -> SimConfig:
    """The SimConfig a behaviour recording was made with (its arena size, control period, ...)."""
    return stored_sim_config(ds.attrs)


def row_seconds(ds: xr.Dataset) -> float:
    """Seconds between a recording's rows: the control period, times the run's record_every
    for a RunOutput's (`sources.behaviour_from_run`; a file records every period)."""
    return sim_config_of(ds).control_period * int(ds.attrs.get("record_every", 1))


def field_of(cfg: SimConfig) -> np.ndarray:
    """G on the 0.04 m grid, [y cell, x cell] (docs/model.md §1)."""
    return field_grid(cfg)
