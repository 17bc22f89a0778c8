"""Equal distributions where a golden hash had to move (tests/golden/README.md).

A change that alters a summing order or a function's last bits (here: the general kernel's
"paper" controller computes (tanh(o) + 1) / 2 as sigmoid(2 o), the lanes kernel's formula, since
both kernels now share one controller function) changes every chaotic 600 s run, so the check
is statistical: the same 30 spawns of the same controllers, before and after, give fitness
distributions that a Mann-Whitney test cannot tell apart (p > 0.05) with means within 0.01.

    python tests/golden/distribution.py run OUT.json [KERNEL [N]]  # each checkout: PYTHONPATH=it
    python tests/golden/distribution.py compare OLD.json NEW.json

Uses only the API both sides have (Simulator.reset / set_controllers / run).
"""

from __future__ import annotations

import json
import sys

import numpy as np

SPAWNS, GENOMES = 30, 3
CASE = {"controller": "paper", "n_robots": 40, "wheel_efficiency": 0.6, "body_wheel_base": 0.095,
        "contact_friction": 0.8, "duration": 600.0}  # fmt: skip


def run(out: str, kernel: str = "auto", n_robots: str | None = None) -> None:
    import taichi_swarm as ts

    ts.init("cpu", fast_math=False)
    case = {**CASE, "n_robots": int(n_robots or CASE["n_robots"])}
    cfg = ts.SimConfig(**case)
    rng = np.random.default_rng(2024)
    g = np.repeat(rng.uniform(-2, 2, (GENOMES, cfg.genome_size)), SPAWNS, axis=0)
    w = np.repeat(rng.uniform(-2, 2, (GENOMES, *cfg.reservoir_shape)), SPAWNS, axis=0)
    sim = ts.Simulator(cfg, GENOMES * SPAWNS, kernel=kernel)
    sim.reset(np.tile(np.arange(SPAWNS) + 1000, GENOMES))
    sim.set_controllers(g, w)
    fit = sim.run().fitness.reshape(GENOMES, SPAWNS)
    with open(out, "w") as f:
        json.dump({"case": case, "kernel": sim.kernel, "fitness": fit.tolist()}, f)


def compare(old: str, new: str) -> bool:
    from scipy.stats import mannwhitneyu

    a, b = (np.array(json.load(open(p))["fitness"]) for p in (old, new))
    ok = True
    for k in range(a.shape[0]):
        p = mannwhitneyu(a[k], b[k]).pvalue
        diff = b[k].mean() - a[k].mean()
        same = int((a[k] == b[k]).sum())
        good = p > 0.05 and abs(diff) < 0.01
        ok &= good
        print(f"controller {k}: old {a[k].mean():.4f} new {b[k].mean():.4f} (diff {diff:+.4f}), "
              f"Mann-Whitney p = {p:.3f}, {same}/{a.shape[1]} runs identical: "
              f"{'same distribution' if good else 'DIFFERENT'}")  # fmt: skip
    return ok


if __name__ == "__main__":
    if sys.argv[1] == "run":
        run(*sys.argv[2:5])
    else:
        sys.exit(0 if compare(sys.argv[2], sys.argv[3]) else 1)
