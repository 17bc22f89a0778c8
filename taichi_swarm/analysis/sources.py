"""What the figures accept (docs/api.md, "Figures"): a file of the experiment (or its
directory), a Dataset of the loaders, or the arrays a researcher has in memory, each turned into
the loaders' layout (docs/runlog.md, "Labels": labelled as the loaders label) by one function
here:

- `behaviour_source(source, cfg, record_every)`: arena (m) -> recording, from a directory or a
  behaviour.h5, a `load_behaviour` Dataset or a mapping arena -> Dataset, or the in-memory result
  of `Simulator.run(record=True)` (`behaviour_from_run`), for the behaviour figures and `animate`;
- `retest_source(source, kind)`: the crossval / scalability Dataset, from a directory or a file,
  a Dataset, or a mapping of arrays (what `study.retests.crossval` returns, or `evaluate`'s
  fitness with its axes);
- `evolution_source(source)`: best-so-far fitness (arena, run, generation), from a directory, a
  Dataset or a mapping arena (m) -> best-so-far fitness (runs, generations);
- `followup_source(source, kind)`: the robustness / ratios / adaptive dict, from a directory or a
  file, or the dict itself (what `study.robustness.read` or `robustness` returns, ...).

Wrong input is one line naming the argument, a `FieldError` (a ValueError): "source: expected
..., got ...".
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import NoReturn

import numpy as np
import xarray as xr

from ..config import FieldError, SimConfig, fail, is_int, is_number, shown
from ..study import runlog
from ..study.rundir import RETEST_AXIS
from .loaders import (
    behaviour_dataset,
    cf_labels,
    labelled,
    load_adaptive,
    load_behaviour_all,
    load_crossval,
    load_evolution,
    load_ratios,
    load_robustness,
    load_scalability,
    retest_dataset,
    sim_config_of,
)

# what a recording Dataset needs (`load_behaviour`'s variables, and its SimConfig as JSON)
RECORDING = ("positions", "headings", "mean_field", "order", "collisions", "time")
BEHAVIOUR = ("an experiment directory, a behaviour.h5, a load_behaviour Dataset or a mapping "
             "arena (m) -> Dataset, or a RunOutput of Simulator.run(record=True)")  # fmt: skip


def _what(value) -> str:
    """A value as an error line shows it: its shortened repr, or its type where that repr takes
    several lines (an array, a Dataset)."""
    text = shown(value)
    return text if "\n" not in text else f"a {type(value).__name__}"


def wrong(option: str, accepted: str, value) -> NoReturn:
    """Raise the one-line error of a bad argument: "option: expected accepted, got value"."""
    raise FieldError(option, f"expected {accepted}, got {_what(value)}")


def is_run_output(value) -> bool:
    """A RunOutput of `Simulator.run` (by its fields: sim.simulator imports Taichi)."""
    if isinstance(value, xr.Dataset | Mapping | str | Path):
        return False
    return all(hasattr(value, name) for name in ("fitness", "positions", "headings", "order"))


def behaviour_from_run(run, cfg, record_every: int = 1, option: str = "run") -> xr.Dataset:
    """The in-memory result of `Simulator.run(record=True, record_every=k)` (a RunOutput) as a
    `load_behaviour` Dataset, each swarm a repetition: positions (S, T', N, 2) m and headings
    (S, T', N) rad at the recorded periods, the traces mean_field, order and collisions (S, T')
    (and, with measures, the measures' traces) taken at those periods, fitness (S,) (over
    every period) and, with measures, robot_field (S, N); time (T',) s = row x k x
    control_period. `cfg` is the SimConfig the run was made with, `record_every` the run's k;
    the Dataset's attributes sim_config_json and record_every record them. The one conversion
    of a RunOutput, for the figures (`behaviour_source`) and `animate`."""
    if not isinstance(cfg, SimConfig):
        fail("cfg", "the SimConfig the run was made with", cfg)
    if getattr(run, "positions", None) is None or getattr(run, "order", None) is None:
        raise FieldError(option, "expected a RunOutput of Simulator.run(record=True) (positions, "
                         "headings and traces), got one without a recording")  # fmt: skip
    if not (is_int(record_every) and record_every >= 1):
        fail("record_every", "the run's record_every, an integer >= 1", record_every)
    S, Tr, N = np.shape(run.headings)
    T = np.shape(run.order)[1]
    if -(-T // record_every) != Tr:
        fail("record_every", f"the run's record_every ({Tr} rows recorded of {T} periods)",
             record_every)  # fmt: skip
    if N != cfg.n_robots:
        fail("cfg", f"the SimConfig the run was made with (its {N} robots)", cfg)
    rows = np.arange(Tr) * record_every
    data = {"positions": np.asarray(run.positions), "headings": np.asarray(run.headings)}
    for name in ("mean_field", "order", "collisions"):
        data[name] = np.asarray(getattr(run, name))[:, rows]
    for name, trace in (getattr(run, "measure_traces", None) or {}).items():
        data[name] = np.asarray(trace)[:, rows]
    data["fitness"] = np.asarray(run.fitness)
    if "robot_field" in (getattr(run, "measures", None) or {}):
        data["robot_field"] = np.asarray(run.measures["robot_field"])
    attrs = {"sim_config_json": cfg.to_json(), "record_every": int(record_every)}
    return behaviour_dataset(data, record_every * cfg.control_period, attrs)


def _recording(ds, option: str = "source") -> xr.Dataset:
    if not isinstance(ds, xr.Dataset):
        wrong(option, "a load_behaviour Dataset", ds)
    missing = [n for n in RECORDING if n not in ds.variables]
    missing += ["attribute sim_config_json"] if "sim_config_json" not in ds.attrs else []
    if missing:
        raise FieldError(option, "expected a recording Dataset (load_behaviour's), got one "
                         f"without {', '.join(missing)}")  # fmt: skip
    return ds


def behaviour_source(source, cfg=None, record_every: int = 1) -> dict[float, xr.Dataset]:
    """Arena (m) -> recording (`load_behaviour`'s Dataset) of the behaviour figures' `source`:
    an experiment directory or a behaviour.h5 (every arena), a `load_behaviour` Dataset, a
    mapping arena (m) -> such Datasets (`load_behaviour_all`'s), or the in-memory result of
    `Simulator.run(record=True)` (a RunOutput, each swarm a repetition) with `cfg` its
    SimConfig and `record_every` the run's (`behaviour_from_run`); cfg and record_every only
    with a RunOutput."""
    if is_run_output(source):
        ds = behaviour_from_run(source, cfg, record_every, "source")
        return {cfg.arena_size: ds}
    if cfg is not None:
        fail("cfg", "None unless source is a RunOutput (a recording names its SimConfig)", cfg)
    if not (is_int(record_every) and record_every == 1):
        fail("record_every", "1 unless source is a RunOutput (a recording holds every period)",
             record_every)  # fmt: skip
    if isinstance(source, xr.Dataset):
        return {sim_config_of(_recording(source)).arena_size: source}
    if isinstance(source, str | Path):
        return load_behaviour_all(source)
    if isinstance(source, Mapping) and source and all(is_number(a) for a in source):
        return {float(a): _recording(ds, f"source[{a!r}]") for a, ds in sorted(source.items())}
    wrong("source", BEHAVIOUR, source)


def retest_source(source, kind: str) -> xr.Dataset:
    """The crossval / scalability Dataset (`load_crossval`'s, `load_scalability`'s) of a
    re-test figure's `source`: an experiment directory or the file, such a Dataset, or a
    mapping of arrays: fitness (controller_arena, test_arena | n_robots, repetition) with
    controller_arena (m) and test_arena (m) | n_robots, as `study.retests.crossval` /
    `scalability` return them (or `evaluate`'s fitness of each controller in each condition);
    statistics where it has them (else the figure computes them)."""
    axis = RETEST_AXIS[kind]
    dims = ("controller_arena", axis, "repetition")
    accepted = (f"an experiment directory, {kind}.h5, load_{kind}'s Dataset or a mapping of "
                f"arrays fitness {dims}, controller_arena and {axis}")  # fmt: skip
    if isinstance(source, xr.Dataset):
        have = source["fitness"].dims if "fitness" in source else None
        if have != dims:
            got = "no fitness" if have is None else f"fitness {have}"
            raise FieldError("source", f"expected a {kind} Dataset (fitness {dims}), got one "
                             f"with {got}")  # fmt: skip
        return source
    if isinstance(source, str | Path):
        return (load_crossval if kind == "crossval" else load_scalability)(source)
    if not isinstance(source, Mapping):
        wrong("source", accepted, source)
    missing = [k for k in ("fitness", "controller_arena", axis) if k not in source]
    if missing:
        raise FieldError("source", f"expected {accepted}, got a mapping without "
                         f"{', '.join(missing)}")  # fmt: skip
    fit = np.asarray(source["fitness"], dtype=float)
    want = (len(source["controller_arena"]), len(source[axis]))
    if fit.ndim != 3 or fit.shape[:2] != want:
        raise FieldError("source", f"expected fitness of shape ({want[0]}, {want[1]}, "
                         f"repetitions) (controller_arena, {axis}, repetition), got "
                         f"{fit.shape}")  # fmt: skip
    return retest_dataset(kind, {**source, "fitness": fit})


def evolution_source(source, option: str = "source") -> xr.Dataset:
    """best_fitness (arena, run, generation) (`load_evolution`'s Dataset) of `source`: an
    experiment directory, such a Dataset, or a mapping arena (m) -> best-so-far fitness (runs,
    generations) or (generations,) for one run, from any optimisation loop; shorter runs and
    fewer runs are padded with NaN."""
    dims = ("arena", "run", "generation")
    if isinstance(source, xr.Dataset):
        have = source["best_fitness"].dims if "best_fitness" in source else None
        if have != dims:
            got = "no best_fitness" if have is None else f"best_fitness {have}"
            raise FieldError(option, f"expected an evolution Dataset (best_fitness {dims}), "
                             f"got one with {got}")  # fmt: skip
        return source
    if isinstance(source, str | Path):
        return load_evolution(source)
    if not (isinstance(source, Mapping) and source and all(is_number(a) for a in source)):
        wrong(option, "an experiment directory, load_evolution's Dataset or a mapping arena "
              "(m) -> best-so-far fitness (runs, generations)", source)  # fmt: skip
    curves = {}
    for arena, value in sorted(source.items()):
        try:
            c = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            c = None
        if c is None or c.ndim not in (1, 2) or not c.size:
            wrong(f"{option}[{arena!r}]", "best-so-far fitness (runs, generations)", value)
        curves[float(arena)] = c.reshape(-1, c.shape[-1]) if c.ndim == 1 else c
    runs = max(c.shape[0] for c in curves.values())
    G = max(c.shape[1] for c in curves.values())
    best = np.full((len(curves), runs, G), np.nan)
    for i, c in enumerate(curves.values()):
        best[i, : c.shape[0], : c.shape[1]] = c
    ds = xr.Dataset({"best_fitness": (dims, best)},
                    coords={"arena": list(curves), "run": np.arange(runs),
                            "generation": np.arange(G)})  # fmt: skip
    labels = cf_labels(runlog.VARIABLE_ATTRS, "best_fitness", "arena", "generation")
    return labelled(ds, {**labels, "run": {"long_name": "run index", "units": "1"}})


# a follow-up re-test's dict: the axes of its fitness (before repetition) and its other arrays
FOLLOWUP = {
    "robustness": (("controller", "noise", "failure", "switch"), ("arena",)),
    "ratios": (("controller_arena", "ratio", "distance"), ("group_sizes",)),
    "adaptive": (("variant", "distance"), ()),
}
FOLLOWUP_LOADERS = {"robustness": load_robustness, "ratios": load_ratios,
                    "adaptive": load_adaptive}  # fmt: skip


def followup_source(source, kind: str) -> Mapping:
    """The robustness / ratios / adaptive re-test of a figure's `source`: an experiment
    directory or the file (`load_robustness`, ...), or the dict itself: what `study.<kind>.read`
    returns, or the arrays the computation returns (`study.robustness.robustness`,
    `figures_robustness.combine`, ...): fitness (FOLLOWUP's axes, repetition) with each axis."""
    axes, others = FOLLOWUP[kind]
    accepted = (f"an experiment directory, {kind}.h5 or the dict of study.{kind}.read (fitness "
                f"({', '.join(axes)}, repetition), {', '.join((*axes, *others))})")  # fmt: skip
    if isinstance(source, str | Path):
        return FOLLOWUP_LOADERS[kind](source)
    if not isinstance(source, Mapping) or isinstance(source, xr.Dataset):
        wrong("source", accepted, source)
    missing = [k for k in ("fitness", *axes, *others) if k not in source]
    if missing:
        raise FieldError("source", f"expected {accepted}, got a dict without "
                         f"{', '.join(missing)}")  # fmt: skip
    shape, want = np.shape(source["fitness"]), tuple(len(source[a]) for a in axes)
    if len(shape) != len(axes) + 1 or shape[:-1] != want:
        raise FieldError("source", f"expected fitness of shape ({', '.join(map(str, want))}, "
                         f"repetitions) ({', '.join(axes)}, repetition), got {shape}")  # fmt: skip
    return source


__all__ = ["behaviour_from_run", "behaviour_source", "evolution_source", "followup_source",
           "is_run_output", "retest_source"]  # fmt: skip
