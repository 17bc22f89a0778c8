"""Learning through the Gymnasium vector environment (docs/envs.md "An example that learns").

A policy of one's own, shared by every robot: a 9 -> 8 -> 2 tanh network in NumPy (98
parameters, biases included), mapping each robot's 9 inputs to its command (v, omega) =
(max_speed * o0, max_turn_rate * o1). It learns by an evolution strategy in NumPy (antithetic
Gaussian sampling, centred ranks, Adam on the mean; Salimans et al. 2017), every candidate's
episodes stepped through `gymnasium.make_vec("taichi_swarm/FieldClimb-v0", ...)`: all
candidates x repetitions are swarms of one vector env, one step per control period for all.

Beside it, the study's reservoir controller (18 genes, its fixed 9 x 9 reservoir of run 0) is
optimised by the same ES with the same budget, the same spawns each generation, and evaluated
by the batched evaluator (`taichi_swarm.evaluate`, whole episodes in one kernel launch per
chunk). Both curves: the mean fitness of each generation's candidates and the fitness of its
mean, on the generation's spawns. The fitness is the study's: the mean over the episode of the
field under the robots (the mean of an episode's rewards).

    python examples/learn_through_env.py --out docs/results/envs

writes curves.json and curves.png into --out. `make test` runs it with 2 generations.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium
import numpy as np

import taichi_swarm as ts
from taichi_swarm.envs import ENV_ID
from taichi_swarm.sim.seeds import reservoir

HIDDEN = 8


def n_params(hidden: int = HIDDEN) -> int:
    return 9 * hidden + hidden + hidden * 2 + 2


def policy(theta: np.ndarray, obs: np.ndarray, cfg: ts.SimConfig) -> np.ndarray:
    """Commands (C, S_c, N, 2) of C parameter vectors theta (C, n_params) for observations
    (C, S_c, N, 9): each candidate's network applied to every robot of its swarms."""
    C, h = theta.shape[0], HIDDEN
    w1 = theta[:, : 9 * h].reshape(C, 1, 9, h)
    b1 = theta[:, 9 * h : 10 * h].reshape(C, 1, 1, h)
    w2 = theta[:, 10 * h : 12 * h].reshape(C, 1, h, 2)
    b2 = theta[:, 12 * h :].reshape(C, 1, 1, 2)
    o = np.tanh(np.tanh(obs @ w1 + b1) @ w2 + b2)
    return o * np.array([cfg.max_speed, cfg.max_turn_rate], np.float32)


def env_fitness(envs, cfg, theta: np.ndarray, reps: int, seed: int) -> np.ndarray:
    """(C,) each candidate's mean over `reps` episodes (swarms c * reps + r) of its mean reward."""
    C = theta.shape[0]
    obs, _ = envs.reset(seed=seed)
    total = np.zeros(C * reps)
    for _ in range(cfg.n_periods):
        act = policy(theta, obs.reshape(C, reps, *obs.shape[1:]), cfg)
        obs, reward, _, _, _ = envs.step(act.reshape(C * reps, -1, 2).astype(np.float32))
        total += reward
    return (total / cfg.n_periods).reshape(C, reps).mean(axis=1)


def reservoir_fitness(cfg, w_hidden, genomes: np.ndarray, reps: int, seed: int) -> np.ndarray:
    """(C,) the same for the study's controller with genes `genomes` (C, 18), batched."""
    C = genomes.shape[0]
    seeds = (seed + np.arange(C * reps)).reshape(C, reps)  # the env's spawns: seed + swarm
    return ts.evaluate(cfg, genomes, w_hidden, seeds, reduce=None).mean(axis=1)


class ES:
    """Antithetic OpenAI-ES with centred ranks and Adam (maximises)."""

    def __init__(self, n: int, rng: np.random.Generator, pairs: int, sigma: float = 0.1,
                 lr: float = 0.05, init: float = 0.5) -> None:  # fmt: skip
        self.rng, self.pairs, self.sigma, self.lr = rng, pairs, sigma, lr
        self.mean = rng.uniform(-init, init, n)
        self.m = np.zeros(n)
        self.v = np.zeros(n)
        self.t = 0

    def ask(self) -> np.ndarray:
        self.eps = self.rng.standard_normal((self.pairs, self.mean.size))
        return np.concatenate([self.mean + self.sigma * self.eps,
                               self.mean - self.sigma * self.eps])  # fmt: skip

    def tell(self, fitness: np.ndarray) -> None:
        ranks = np.empty(fitness.size)
        ranks[np.argsort(fitness, kind="stable")] = np.arange(fitness.size)
        u = ranks / (fitness.size - 1) - 0.5
        grad = (u[: self.pairs] - u[self.pairs :]) @ self.eps / (2 * self.pairs * self.sigma)
        self.t += 1
        self.m = 0.9 * self.m + 0.1 * grad
        self.v = 0.999 * self.v + 0.001 * grad**2
        step = self.m / (1 - 0.9**self.t) / (np.sqrt(self.v / (1 - 0.999**self.t)) + 1e-8)
        self.mean = self.mean + self.lr * step


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generations", type=int, default=40)
    p.add_argument("--pairs", type=int, default=12, help="antithetic pairs per generation")
    p.add_argument("--repetitions", type=int, default=2, help="spawns per candidate")
    p.add_argument("--duration", type=float, default=120.0, help="s per episode")
    p.add_argument("--robots", type=int, default=14)
    p.add_argument("--arena", type=float, default=10.0)
    p.add_argument("--sigma", type=float, default=0.3, help="the ES's sampling spread")
    p.add_argument("--lr", type=float, default=0.1, help="Adam's step on the ES mean")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="folder for curves.json and curves.png")
    a = p.parse_args(argv)
    ts.init("cpu")
    cfg = ts.SimConfig(n_robots=a.robots, arena_size=a.arena, duration=a.duration)
    C = 2 * a.pairs
    envs = gymnasium.make_vec(ENV_ID, num_envs=(C + 1) * a.repetitions, config=cfg)
    w_hidden = reservoir(cfg, a.seed, 0)
    runs = {"env policy (98 parameters)": (n_params(), None),
            "reservoir controller (18 genes)": (cfg.genome_size, w_hidden)}  # fmt: skip
    curves = {}
    for k, (name, (n, w)) in enumerate(runs.items()):
        es = ES(n, np.random.default_rng([a.seed, k]), a.pairs, sigma=a.sigma, lr=a.lr)
        mean_fit, centre_fit, seconds = [], [], 0.0
        for g in range(a.generations):
            spawn = 1000 * (g + 1)  # both learners see the same spawns in generation g
            x = np.concatenate([es.ask(), es.mean[None]])  # the candidates and the mean
            t = time.perf_counter()
            if w is None:
                f = env_fitness(envs, cfg, x, a.repetitions, spawn)
            else:
                f = reservoir_fitness(cfg, w, x, a.repetitions, spawn)
            seconds += time.perf_counter() - t
            es.tell(f[:-1])
            mean_fit.append(float(f[:-1].mean()))
            centre_fit.append(float(f[-1]))
            print(f"{name}: generation {g}: mean {mean_fit[-1]:.3f}, centre {centre_fit[-1]:.3f}",
                  flush=True)  # fmt: skip
        curves[name] = {"mean": mean_fit, "centre": centre_fit, "seconds": seconds}
    result = {"settings": vars(a), "backend": ts.backend_info(), "curves": curves}
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "curves.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
        plot(curves, out / "curves.png", a)
    return result


def plot(curves: dict, path: Path, a) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for (name, c), colour in zip(curves.items(), ("C0", "C1"), strict=False):
        gens = np.arange(len(c["mean"]))
        ax.plot(gens, c["centre"], color=colour, label=f"{name}: the ES mean")
        ax.plot(gens, c["mean"], color=colour, ls=":", label=f"{name}: candidates' mean")
    ax.set_xlabel("generation")
    ax.set_ylabel("fitness (mean field under the robots, 0-1)")
    ax.set_title(f"N = {a.robots}, {a.arena:g} m, {a.duration:g} s episodes, "
                 f"{2 * a.pairs} candidates x {a.repetitions} spawns", fontsize=9)  # fmt: skip
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
