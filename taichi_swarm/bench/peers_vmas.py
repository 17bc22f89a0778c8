"""The study's workload written for VMAS, in torch (`taichi-swarm bench --suite peers`; the
`peers` extra): the one place outside `sim/` where the study's sensing is written again, so that
a peer simulator can be timed on the same work (docs/results/performance "Peers").

N discs of radius 0.055 m with VMAS's differential drive (Euler), steps of 0.1 s with 2 physics
substeps of 0.05 s (VMAS's `substeps`), collisions on, no walls. Each step every robot senses as
the study's robots do (the nearest robot within 2 m in each of its four quadrants: distance and
relative heading; the field under it), and the study's reservoir controller maps its 9 inputs
to (v, omega). The field is the model's grid (the circle landscape), looked up per robot. What
differs from the model: VMAS's force-based contacts and its own integration (not the study's
projection passes and midpoint step), so the two are the same amount of work, not the same
trajectories.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.diff_drive import DiffDrive
from vmas.simulator.scenario import BaseScenario

RADIUS = 0.055
RANGE = 2.0


class StudyScenario(BaseScenario):
    """make_world kwargs: n_agents, arena (m), grid (the field grid, (K, K), 0..field_max),
    field_max, spawn_box (m)."""

    def make_world(self, batch_dim: int, device, **kwargs):
        n = kwargs.pop("n_agents", 14)
        self.arena = float(kwargs.pop("arena", 10.0))
        grid = np.asarray(kwargs.pop("grid"), np.float32)
        self.field_max = float(kwargs.pop("field_max", 255.0))
        self.box = float(kwargs.pop("spawn_box", 2.0))
        self.grid = torch.tensor(grid, device=device)
        self.cell = self.arena / grid.shape[0]
        # a step is a control period of 0.1 s with 2 physics substeps of 0.05 s: the robots
        # sense and act once per period, as the study's do
        world = World(batch_dim, device, dt=0.1, substeps=2, drag=0.0)
        for i in range(n):
            drive = DiffDrive(world, "euler")
            world.add_agent(Agent(name=f"robot_{i}", shape=Sphere(RADIUS), collide=True,
                                  u_range=[0.1, 0.6283], dynamics=drive))  # fmt: skip
        self._obs = self._reward = None
        return world

    def reset_world_at(self, env_index: int | None = None):
        w = self.world
        B = w.batch_dim if env_index is None else 1
        g = torch.Generator().manual_seed(0 if env_index is None else int(env_index))
        a = torch.rand(B, 1, generator=g) * 2 * math.pi
        centre = self.arena / 2 + 0.4 * self.arena * torch.cat([a.sin(), a.cos()], dim=1)
        for agent in w.agents:
            pos = centre + (torch.rand(B, 2, generator=g) - 0.5) * self.box
            rot = (torch.rand(B, 1, generator=g) * 2 - 1) * math.pi
            agent.set_pos(pos.to(w.device), batch_index=env_index)
            agent.set_rot(rot.to(w.device), batch_index=env_index)

    def _sense(self) -> None:
        """Every robot's 9 inputs (B, N, 9) and the swarm's field mean (B,), once per step."""
        agents = self.world.agents
        p = torch.stack([a.state.pos for a in agents], dim=1)  # (B, N, 2)
        th = torch.stack([a.state.rot[:, 0] for a in agents], dim=1)  # (B, N)
        d = p[:, None, :, :] - p[:, :, None, :]  # (B, i, j, 2): j seen from i
        dist = torch.linalg.norm(d, dim=-1)
        bearing = torch.remainder(torch.atan2(d[..., 1], d[..., 0]) - th[:, :, None] + math.pi / 4,
                                  2 * math.pi)  # fmt: skip
        quadrant = (bearing // (math.pi / 2)).clamp(max=3)  # 0 front, 1 left, 2 back, 3 right
        seen = (dist > 0) & (dist <= RANGE)
        rel = torch.remainder(th[:, None, :] - th[:, :, None] + math.pi, 2 * math.pi) - math.pi
        dq, hq = [], []
        for q in range(4):
            masked = torch.where(seen & (quadrant == q), dist, torch.full_like(dist, RANGE))
            best, j = masked.min(dim=-1)
            found = best < RANGE
            dq.append(2 * best / RANGE - 1)
            hq.append(torch.where(found, rel.gather(-1, j[..., None])[..., 0] / math.pi, 0.0))
        k = self.grid.shape[0]
        ij = (p / self.cell).long()
        inside = ((p >= 0) & (p < self.arena)).all(dim=-1)
        ij = ij.clamp(0, k - 1)
        g = torch.where(inside, self.grid[ij[..., 1], ij[..., 0]], 0.0)
        self._obs = torch.cat([torch.stack(dq + hq, dim=-1),
                               (g / (self.field_max / 2) - 1)[..., None]], dim=-1)  # fmt: skip
        self._reward = g.mean(dim=1) / self.field_max

    def observation(self, agent):
        i = self.world.agents.index(agent)
        if i == 0:
            self._sense()
        return self._obs[:, i]

    def reward(self, agent):
        if self._reward is None:
            self._sense()
        return self._reward


def controller(genome: np.ndarray, w_hidden: np.ndarray):
    """The study's reservoir controller in torch: obs (B, N, 9) -> commands (B, N, 2)."""
    w_out = torch.tensor(genome.reshape(2, 9), dtype=torch.float32)
    w_h = torch.tensor(w_hidden, dtype=torch.float32)

    def act(obs: torch.Tensor) -> torch.Tensor:
        a = torch.sigmoid(torch.nn.functional.softplus(obs @ w_h.T) @ w_out.T)
        return torch.stack([0.1 * a[..., 0], 0.6283 * (2 * a[..., 1] - 1)], dim=-1)

    return act
