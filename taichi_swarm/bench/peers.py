"""`taichi-swarm bench --suite peers`: the study's workload here and in VMAS on the CPU, side by
side in one process (docs/results/performance/README.md "Peers"; the `peers` extra).

The workload: S swarms of N discs with differential drive, dt = 0.05 s, the study's quadrant
sensing and reservoir controller (`peers_vmas` writes it for VMAS in torch). Per row:

- env steps/s through each vector environment: here `FieldClimbVectorEnv` (the controller in
  NumPy on the observations, commands back through `step`), there `vmas.make_env` (the
  controller in torch). A step is one control period of 0.1 s on both sides: 2 physics substeps
  of 0.05 s (VMAS's `substeps = 2`), then sensing;
- 600 s evaluations/s: here the batched evaluator (`Simulator.run`, the controller inside the
  kernel), there VMAS stepping the same episodes (6000 steps), extrapolated from the steps
  timed. Rows with N > 32 time a tenth of an evaluation here as well and scale it.

Each figure is the fastest of `rounds` timings after one warm-up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..config import SimConfig

ROWS = ((100, 14), (1500, 14), (100, 200))


@dataclass
class PeerRow:
    n_swarms: int
    n_robots: int
    steps_timed: int  # env steps (control periods of 0.1 s) per timing, on both sides
    ours_env_steps_per_s: float  # swarm-steps per second
    vmas_env_steps_per_s: float  # swarm-steps per second
    ours_evals_per_s: float  # 600 s evaluations per second, batched evaluator
    vmas_evals_per_s: float  # the same episodes stepped in VMAS (extrapolated)

    @property
    def env_ratio(self) -> float:
        return self.ours_env_steps_per_s / self.vmas_env_steps_per_s

    @property
    def eval_ratio(self) -> float:
        return self.ours_evals_per_s / self.vmas_evals_per_s


def model(n_robots: int) -> SimConfig:
    # the model's defaults (the study's 10 m arena, no walls like VMAS's open world)
    return SimConfig(n_robots=n_robots, arena_size=10.0, walls=False)


def controllers(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, 18), rng.uniform(-1, 1, (9, 9))


def fastest(fn, rounds: int) -> float:
    fn()  # warm-up: compiles, allocates
    best = np.inf
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def time_ours_env(cfg: SimConfig, S: int, steps: int, rounds: int) -> float:
    import gymnasium

    from ..envs import ENV_ID
    from ..sim import reference

    genome, w = controllers()
    params = reference.controller_params(cfg, np.repeat(genome[None], S, 0), w, S)
    envs = gymnasium.make_vec(ENV_ID, num_envs=S, config=cfg)
    obs, _ = envs.reset(seed=1)
    state = {"obs": obs}

    def go():
        for _ in range(steps):
            act, _ = reference.commands(cfg, state["obs"], params)  # the model's NumPy controller
            state["obs"], *_ = envs.step(act.astype(np.float32))

    return steps * S / fastest(go, rounds)


def time_vmas_env(cfg: SimConfig, S: int, steps: int, rounds: int) -> float:
    import torch
    import vmas

    from ..sim import landscapes
    from .peers_vmas import StudyScenario, controller

    genome, w = controllers()
    act = controller(genome, w)
    grid = landscapes.field_grid(cfg)
    env = vmas.make_env(StudyScenario(), num_envs=S, device="cpu", continuous_actions=True,
                        n_agents=cfg.n_robots, arena=cfg.arena_size, grid=grid,
                        field_max=cfg.field_max)  # fmt: skip
    state = {"obs": env.reset()}

    def go():
        with torch.no_grad():
            for _ in range(steps):
                cmd = act(torch.stack(state["obs"], dim=1))
                state["obs"], *_ = env.step([cmd[:, i] for i in range(cfg.n_robots)])

    return steps * S / fastest(go, rounds)


def time_ours_eval(cfg: SimConfig, S: int, rounds: int) -> float:
    from ..sim.simulator import Simulator

    genome, w = controllers()
    periods = cfg.n_periods if cfg.n_robots <= 32 else cfg.n_periods // 10
    sim = Simulator(cfg, S)
    sim.reset(np.arange(S) + 1)
    pos, head = sim.get_state()
    sim.set_controllers(np.repeat(genome[None], S, 0), w)

    def go():
        sim.set_state(pos, head)
        sim.run(steps=periods)

    return S * (periods / cfg.n_periods) / fastest(go, rounds)


def run_peers(rows=None, steps: int = 20, rounds: int = 2, big_steps: int = 2) -> list[PeerRow]:
    """One PeerRow per (S, N): `steps` env steps per timing on each side (`big_steps` for
    N > 32, where VMAS's pair tensors grow as S N^2)."""
    out = []
    for S, N in rows or ROWS:
        cfg = model(N)
        k = steps if N <= 32 else big_steps
        vmas_rate = time_vmas_env(cfg, S, k, rounds)
        ours_rate = time_ours_env(cfg, S, k, rounds)
        ours_eval = time_ours_eval(cfg, S, rounds)
        vmas_eval = vmas_rate / cfg.n_periods  # swarm-steps/s over the steps of an evaluation
        out.append(PeerRow(S, N, k, ours_rate, vmas_rate, ours_eval, vmas_eval))
    return out


def format_peers(rows: list[PeerRow]) -> str:
    lines = ["| S | N | env swarm-steps/s (0.1 s each): ours | VMAS | ours / VMAS | "
             "600 s evals/s: ours (batched) | VMAS | ours / VMAS |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r.n_swarms} | {r.n_robots} | {r.ours_env_steps_per_s:,.0f} | "
                     f"{r.vmas_env_steps_per_s:,.0f} | {r.env_ratio:.1f}× | "
                     f"{r.ours_evals_per_s:.2f} | {r.vmas_evals_per_s:.3f} | "
                     f"{r.eval_ratio:.0f}× |")  # fmt: skip
    return "\n".join(lines)
