"""Episodes of S swarms on one Simulator (docs/envs.md): seeds, resets (all or masked), steps
driven by external commands, truncation at the duration. The Gymnasium and PettingZoo
environments are thin layers over this; it imports neither.

Seeds. `reset(seed=s)` gives swarm i the spawn seed s + i (exactly the spawns of
`Simulator.reset`); each later episode of swarm i (an autoreset, a
masked reset, a reset without a seed) takes the next seed of its own counter, s + i + e S for
its e-th episode since, so that no two episodes of a batch share a spawn and every run of the
same calls gives the same episodes.

One clock. The simulator has one clock for all its swarms (periods since the last reset of
all), which the sensor-noise stream, failure times and changing fields read. A masked reset of
some swarms in such a model would start them at another clock than a fresh episode's, so it is
refused there (one line naming `reset_mask`); all-at-once resets (and autoresets of swarms that
stay in step) are exact in every model.
"""

from __future__ import annotations

import numpy as np

from ..config import FieldError, SimConfig, fail, is_int
from ..sim import seeds as seeds_


def clock_dependent(cfg: SimConfig) -> list[str]:
    """The parts of the model that read the time since the last reset of all swarms."""
    out = []
    if cfg.noise is not None:
        out.append("[sim.noise]")
    if cfg.failures is not None:
        out.append("[sim.failures]")
    if cfg.switch_landscape is not None:
        out.append("switch_landscape")
    if cfg.field_motion != "none":
        out.append("field_motion")
    return out


def input_bound(cfg: SimConfig) -> float:
    """The bound of every input's magnitude: 1 for exact sensing (distances 2 d / range - 1,
    bearings h / pi, the field g / (field_max / 2) - 1: docs/envs.md "Observations"), none
    with sensor noise (Gaussian, not clipped)."""
    return np.inf if cfg.noise is not None else 1.0


def make_config(config=None, **fields) -> SimConfig:
    """A SimConfig from `config` (a SimConfig, a dict of its fields, or None: the defaults) with
    `fields` (SimConfig fields) on top; errors name the field."""
    if config is None:
        base = {}
    elif isinstance(config, SimConfig):
        base = config.to_dict()
    elif isinstance(config, dict):
        base = dict(config)
    else:
        fail("config", "a SimConfig, a dict of its fields or None", config)
    if not fields and isinstance(config, SimConfig):
        return config
    return SimConfig.from_dict({**base, **fields}, where="config")


def open_batch(n_swarms: int, config, render_mode, arch: str, kernel: str,
               fields: dict) -> tuple[SimConfig, SwarmBatch]:  # fmt: skip
    """What every environment starts with: its model (`make_config`) and its SwarmBatch;
    render_mode must be None or "rgb_array"."""
    if render_mode not in (None, "rgb_array"):
        fail("render_mode", "None or 'rgb_array'", render_mode)
    cfg = make_config(config, **fields)
    return cfg, SwarmBatch(cfg, n_swarms, arch=arch, kernel=kernel)


class SwarmBatch:
    """S swarms of cfg.n_robots robots stepped by external commands (v m/s, omega rad/s)."""

    def __init__(self, cfg: SimConfig, n_swarms: int, arch: str = "cpu", kernel: str = "auto"):
        from .. import backend

        if not is_int(n_swarms) or n_swarms < 1:
            fail("num_envs", "an integer >= 1", n_swarms)
        backend.ensure_init(arch)
        from ..sim.simulator import Simulator

        self.cfg = cfg
        self.n_swarms = int(n_swarms)
        self.sim = Simulator(cfg, self.n_swarms, kernel=kernel)
        self.periods = cfg.n_periods  # an episode: the duration in control periods
        self.clocked = clock_dependent(cfg)
        self.base = np.zeros(self.n_swarms, np.int64)  # seed of each swarm's episode 0
        self.episode = np.zeros(self.n_swarms, np.int64)  # episodes since that seed
        self.seeds = np.zeros(self.n_swarms, np.uint64)  # the current episode's spawn seed
        self.t = np.zeros(self.n_swarms, np.int64)  # periods since each swarm's reset
        self.started = False

    def reset(self, seed: int | None, mask: np.ndarray | None, draw) -> None:
        """Reset the swarms of `mask` (None: all): with `seed`, swarm i to s + i; else each to
        its next seed (`draw()` gives a base seed when none was ever set)."""
        S = self.n_swarms
        if mask is None:
            mask = np.ones(S, bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (S,) or mask.dtype != np.bool_:
                fail("options.reset_mask", f"a bool array of shape ({S},)", mask)
        if not mask.any():
            return
        if not mask.all() and not self.started:
            raise FieldError("options.reset_mask", "the first reset resets every swarm (none "
                             "has a state yet): leave reset_mask out")  # fmt: skip
        if not mask.all() and self.clocked:
            raise FieldError("options.reset_mask", "a model with " + ", ".join(self.clocked)
                             + " has one clock for all swarms (docs/envs.md): reset every "
                             "swarm together, or use a batch per swarm")  # fmt: skip
        if seed is not None:
            if not is_int(seed) or seed < 0:
                fail("seed", "a non-negative integer or None", seed)
            self.base[mask] = int(seed) + np.arange(S)[mask]
            self.episode[mask] = 0
        elif not self.started:
            self.base[:] = int(draw()) + np.arange(S)
            self.episode[:] = 0
        else:
            self.episode[mask] += 1
        self.seeds[mask] = (self.base[mask] + self.episode[mask] * S).astype(np.uint64)
        if mask.all():
            self.sim.reset(self.seeds)
        else:  # the others keep their state; nothing in this model reads the clock
            pos, head = self.sim.get_state()
            p, h = seeds_.spawn(self.cfg, self.seeds[mask])
            pos[mask], head[mask] = p, h
            self.sim.set_state(pos, head)
        self.t[mask] = 0
        self.started = True

    def observe(self) -> np.ndarray:
        """(S, N, 9) float32: each robot's inputs now (docs/envs.md "Observations")."""
        return self.sim.observe()

    def frame(self) -> np.ndarray:
        """One RGB frame (H, W, 3) uint8 of the first 16 swarms over their field (`render`)."""
        from .render import frame

        pos, head = self.sim.get_state()
        return frame(self.sim.grid, pos, head, self.cfg.arena_size, self.cfg.robot_radius)

    def step(self, actions, measures: bool = False):
        """One period of commands (S, N, 2); the RunOutput (fitness: f_k per swarm)."""
        out = self.sim.step(actions, measures=measures)
        self.t += 1
        return out
