"""The PettingZoo parallel environment of one swarm (docs/envs.md): `taichi_swarm.envs.parallel_env(
**settings)`, agents robot_0 ... robot_{N-1}.

Each agent observes its 9 inputs (Box (9,) float32) and commands (v m/s, omega rad/s) (Box
(2,) float32, as the vector environment's per robot). Its reward is its own term of the
period: its field value G(p_i) / field_max at s_k for the study's task (the swarm's reward is
their mean); for any other task every agent gets the swarm's f_k (the weighted terms are summed
in the kernel, not kept per robot). A robot stopped by `[sim.failures]` is terminated the
period it fails and leaves `agents`; it stays in the arena, still collides, and is counted in
the swarm's field average or not as `count_failed` says. Every agent is truncated after the
duration's periods.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..config import N_INPUTS
from .batch import input_bound, open_batch


class FieldClimbParallelEnv(ParallelEnv):
    """One swarm of the model `config` with SimConfig `fields` on top (as the vector env)."""

    metadata = {"name": "taichi_swarm_field_climb_v0", "render_modes": ["rgb_array"],
                "render_fps": 10, "is_parallelizable": True}  # fmt: skip

    def __init__(self, config=None, render_mode: str | None = None, arch: str = "cpu",
                 kernel: str = "auto", **fields) -> None:  # fmt: skip
        self.cfg, self.batch = open_batch(1, config, render_mode, arch, kernel, fields)
        self.render_mode = render_mode
        self.possible_agents = [f"robot_{i}" for i in range(self.cfg.n_robots)]
        self.agents: list[str] = []
        self._own_reward = self.cfg.task == ()  # the study's task: the field, per robot
        self._rng = np.random.default_rng()
        high = np.array([self.cfg.max_speed, self.cfg.max_turn_rate], np.float32)
        b = input_bound(self.cfg)
        self._obs_space = spaces.Box(-b, b, (N_INPUTS,), np.float32)
        self._act_space = spaces.Box(-high, high, (2,), np.float32)

    @functools.cache  # noqa: B019 - PettingZoo's idiom: one space per agent
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Spawn the swarm from `seed` (the spawns of `Simulator.reset`), or its next seed."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.batch.reset(seed, None, lambda: self._rng.integers(2**62))
        self.agents = list(self.possible_agents)
        obs = self.batch.observe()[0]
        return ({a: obs[i] for i, a in enumerate(self.possible_agents)},
                {a: {} for a in self.agents})  # fmt: skip

    def step(self, actions: dict):
        """actions {agent: (v, omega)} for the live agents (a missing one: (0, 0); a failed
        robot's command is ignored by the model)."""
        a = np.zeros((1, self.cfg.n_robots, 2), np.float32)
        for agent, act in actions.items():
            a[0, self.possible_agents.index(agent)] = act
        live = list(self.agents)
        out = self.batch.step(a, measures=self._own_reward)
        obs = self.batch.observe()[0]
        if self._own_reward:
            per_robot = np.asarray(out.measures["robot_field"][0], np.float64)
        else:
            per_robot = np.full(self.cfg.n_robots, float(out.fitness[0]))
        failed = self.batch.sim.failed()[0]
        over = bool(self.batch.t[0] >= self.batch.periods)
        index = {a: self.possible_agents.index(a) for a in live}
        observations = {a: obs[i] for a, i in index.items()}
        rewards = {a: float(per_robot[i]) for a, i in index.items()}
        terminations = {a: bool(failed[i]) for a, i in index.items()}
        truncations = {a: over and not terminations[a] for a in live}
        infos = {a: {} for a in live}
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The swarm's state: positions (N, 2) m and headings (N,) rad as (N, 3) float32."""
        pos, head = self.batch.sim.get_state()
        return np.concatenate([pos[0], head[0][:, None]], axis=1)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.batch.frame()

    def close(self) -> None:
        pass
