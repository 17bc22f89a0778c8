"""The Gymnasium vector environment (docs/envs.md): `gymnasium.make_vec(
"taichi_swarm/FieldClimb-v0", num_envs=S, **settings)`, S swarms of N robots in one Simulator,
stepped in one kernel launch.

Per environment: observation Box (N, 9) float32, each robot's inputs (docs/envs.md
"Observations"), in [-1, 1] (unbounded with sensor noise); action Box (N, 2) float32, each
robot's command (v m/s, omega rad/s) within (±max_speed, ±max_turn_rate), which the drive model
turns into motion as it does a controller's (wheel clip and the preset's mechanisms: commands
outside the box are clipped there, not here); reward the task's f_k of the period, the swarm's
per-period fitness term sampled at the state the robots sensed (the field averaged over the
robots for the study's task: the mean of an episode's rewards is `Simulator.run`'s fitness);
terminated never; truncated after the duration's periods; autoreset next-step (the step after
a truncation resets that swarm, ignores its action and returns reward 0). Seeds and masked
resets: `envs.batch`.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from ..config import N_INPUTS, fail
from .batch import input_bound, open_batch


def spaces_for(cfg) -> tuple[spaces.Box, spaces.Box]:
    """One swarm's observation and action spaces."""
    n = cfg.n_robots
    b = input_bound(cfg)
    obs = spaces.Box(-b, b, (n, N_INPUTS), np.float32)
    high = np.broadcast_to(np.array([cfg.max_speed, cfg.max_turn_rate], np.float32), (n, 2))
    return obs, spaces.Box(-high, high, (n, 2), np.float32)


class FieldClimbVectorEnv(VectorEnv):
    """num_envs swarms of the model `config` (a SimConfig, a dict, or None: the defaults) with
    SimConfig `fields` on top, e.g. `n_robots=14, arena_size=10.0, duration=60.0`; `arch` the
    Taichi backend (started if nobody did), `kernel` the Simulator's; `render_mode`
    "rgb_array" or None."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"],
                "render_fps": 10}  # fmt: skip

    def __init__(self, num_envs: int = 1, config=None, render_mode: str | None = None,
                 arch: str = "cpu", kernel: str = "auto", **fields) -> None:  # fmt: skip
        self.cfg, self.batch = open_batch(num_envs, config, render_mode, arch, kernel, fields)
        self.num_envs = self.batch.n_swarms
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = spaces_for(self.cfg)
        S = self.num_envs
        b = input_bound(self.cfg)
        self.observation_space = spaces.Box(-b, b, (S, *self.single_observation_space.shape),
                                            np.float32)  # fmt: skip
        low = np.broadcast_to(self.single_action_space.low, (S, *self.single_action_space.shape))
        self.action_space = spaces.Box(low, -low, dtype=np.float32)
        self._autoreset = np.zeros(S, bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """(obs (S, N, 9), infos): every swarm, or those of options["reset_mask"] (S,) bool;
        with `seed`, swarm i gets spawn seed seed + i."""
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"reset_mask"})
        if unknown:
            fail("options", "a dict with at most the key 'reset_mask'", unknown)
        mask = options.get("reset_mask")
        self.batch.reset(seed, mask, lambda: self.np_random.integers(2**62))
        if mask is None:
            self._autoreset[:] = False
        else:
            self._autoreset[np.asarray(mask)] = False
        return self.batch.observe(), self._infos()

    def step(self, actions):
        """(obs, rewards (S,) float64, terminations, truncations (S,) bool, infos)."""
        a = np.asarray(actions, np.float32)
        if a.shape != self.action_space.shape:
            fail("actions", f"an array of shape {self.action_space.shape}", a.shape)
        if self._autoreset.any():  # next-step autoreset: these swarms start their next episode
            a = a.copy()
            a[self._autoreset] = 0.0
        out = self.batch.step(a)
        rewards = np.asarray(out.fitness, np.float64)
        done = self._autoreset.copy()
        if done.any():
            rewards[done] = 0.0
            self.batch.reset(None, None if done.all() else done, None)
        truncations = (self.batch.t >= self.batch.periods) & ~done
        self._autoreset = truncations.copy()
        terminations = np.zeros(self.num_envs, bool)
        return self.batch.observe(), rewards, terminations, truncations, self._infos()

    def _infos(self) -> dict:
        return {}

    def render(self):
        """One RGB frame (H, W, 3) uint8 tiling the first 16 swarms over their field."""
        if self.render_mode != "rgb_array":
            return None
        return self.batch.frame()
