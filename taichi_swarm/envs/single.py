"""The single-swarm Gymnasium environment (docs/envs.md): `gymnasium.make(
"taichi_swarm/FieldClimb-v0", **settings)`, one swarm of N robots with the spaces, reward and
truncation of the vector environment (`envs.vector`); `reset(seed=s)` spawns it from seed s.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from ..config import fail
from .batch import open_batch
from .vector import spaces_for


class FieldClimbEnv(gymnasium.Env):
    """One swarm of the model `config` with SimConfig `fields` on top (as the vector env)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config=None, render_mode: str | None = None, arch: str = "cpu",
                 kernel: str = "auto", **fields) -> None:  # fmt: skip
        self.cfg, self.batch = open_batch(1, config, render_mode, arch, kernel, fields)
        self.render_mode = render_mode
        self.observation_space, self.action_space = spaces_for(self.cfg)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            fail("options", "None or an empty dict", options)
        self.batch.reset(seed, None, lambda: self.np_random.integers(2**62))
        return self.batch.observe()[0], {}

    def step(self, action):
        a = np.asarray(action, np.float32)
        if a.shape != self.action_space.shape:
            fail("action", f"an array of shape {self.action_space.shape}", a.shape)
        out = self.batch.step(a[None])
        truncated = bool(self.batch.t[0] >= self.batch.periods)
        return self.batch.observe()[0], float(out.fitness[0]), False, truncated, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.batch.frame()
