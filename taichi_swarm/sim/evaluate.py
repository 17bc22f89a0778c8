"""`evaluate`: fitness of P candidates over R spawns each (docs/model.md §5 and docs/api.md).

Candidate p's repetition r is swarm p * R + r of one batched `Simulator`; simulators are kept
per (config, batch size) so repeated calls, such as one per DE generation, reuse their arrays
and compiled kernels.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..config import SimConfig
from . import measures as msr
from . import seeds as seedlib
from .simulator import Simulator, check_array, reservoir_batch

_CACHE: OrderedDict[tuple[SimConfig, int], Simulator] = OrderedDict()
_CACHE_SIZE = 4


def simulator_for(cfg: SimConfig, n_swarms: int) -> Simulator:
    """A cached Simulator for (cfg, n_swarms); the least recently used is dropped past 4."""
    key = (cfg, int(n_swarms))
    sim = _CACHE.pop(key, None) or Simulator(cfg, n_swarms)
    _CACHE[key] = sim
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return sim


def evaluate(
    cfg: SimConfig, genomes, w_hidden, seeds, reduce: str | None = "min", steps: int | None = None,
    measures=None,
):  # fmt: skip
    """Fitness of genomes (P, cfg.genome_size) with reservoir(s) w_hidden over seeds (P, R).

    w_hidden: cfg.reservoir_shape (shared) or (P,) + it (one per candidate). Returns (P,) the
    minimum over the R repetitions (reduce="min", docs/model.md §5) or (P, R) with reduce=None.
    measures: a sequence of names of `sim.measures.MEASURES`; then returns (fitness, {name:
    (P, R)}), each repetition's value (robot_field (P, R, N), group_field (P, R, G)).
    """
    names = None if measures is None else msr.check_names(measures, cfg.groups)
    if not isinstance(cfg, SimConfig):
        raise ValueError(f"cfg: expected a SimConfig, got {type(cfg).__name__}")
    if reduce not in ("min", None):
        raise ValueError(f"reduce: expected 'min' or None, got {reduce!r}")
    g = check_array("genomes", genomes, (None, cfg.genome_size))
    P = g.shape[0]
    if P == 0:
        raise ValueError(f"genomes: expected at least one candidate, got shape (0, {g.shape[1]})")
    sd = seedlib.check_seeds(seeds, ndim=2)
    if sd.shape[0] != P:
        raise ValueError(f"seeds: expected shape ({P}, R) to match genomes, got {sd.shape}")
    R = sd.shape[1]
    w = reservoir_batch(cfg, w_hidden, P)
    sim = simulator_for(cfg, P * R)
    sim.reset(sd.reshape(-1))
    sim.set_controllers(np.repeat(g, R, axis=0), np.repeat(w, R, axis=0))
    out = sim.run(steps=steps, measures=names is not None)
    per_rep = out.fitness.reshape(P, R)
    fitness = per_rep.min(axis=1) if reduce == "min" else per_rep
    if names is None:
        return fitness
    values = {n: out.measures[n].reshape(P, R, *out.measures[n].shape[1:]) for n in names}
    return fitness, values
