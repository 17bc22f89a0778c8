"""The calibration figure (`taichi-swarm calibrate`): per arena and statistic (population mean,
sd, mean best per run), ours against the logged values over the logged generations, for the
fit runs (filled) and the held-out runs (open), with the tolerance band around the logged."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..study.calibrate import STATISTICS, TOLERANCES
from .style import arena_colour, arena_label, integer_ticks, new_figure, styled

TITLES = {"mean": "population mean", "sd": "population sd", "best": "best per run (mean)"}


@styled
def plot_calibration(result: dict) -> Figure:
    """result: what `study.calibrate.calibrate` returns (calibration.json)."""
    sets = result["sets"]
    rows = [r for s in sets.values() for r in s["residuals"]]
    arenas = sorted({r["arena"] for r in rows})
    fig = new_figure(3.0 * len(STATISTICS), 2.4 * len(arenas))
    axes = fig.subplots(len(arenas), len(STATISTICS), squeeze=False, sharex=True)
    for label, s in sets.items():
        filled = label == "fit"
        for i, arena in enumerate(arenas):
            col = arena_colour(arena, arenas)
            for j, k in enumerate(STATISTICS):
                pick = [r for r in s["residuals"] if r["arena"] == arena and r["statistic"] == k]
                g = np.array([r["generation"] for r in pick])
                ours = np.array([r["ours"] for r in pick])
                logged = np.array([r["logged"] for r in pick])
                ax = axes[i, j]
                ax.plot(g, logged, color="0.3", lw=1, ls="-" if filled else "--",
                        label=f"logged, {label} runs")  # fmt: skip
                ax.fill_between(g, logged - TOLERANCES[k], logged + TOLERANCES[k], color="0.85",
                                alpha=0.5 if filled else 0.25, lw=0)  # fmt: skip
                ax.plot(g, ours, "o", color=col, mfc=col if filled else "white", ms=4,
                        label=f"ours, {label} runs")  # fmt: skip
                if i == 0:
                    ax.set_title(TITLES[k])
                if j == 0:
                    ax.set_ylabel(f"{arena_label(arena)}\nfitness")
                if i == len(arenas) - 1:
                    ax.set_xlabel("generation")
                integer_ticks(ax.xaxis)
    axes[0, 0].legend(fontsize=6, frameon=False)
    params = ", ".join(f"{n} = {v:.3g}" for n, v in result["parameters"].items())
    fig.suptitle(f"calibrated: {params} (band: the tolerance)", fontsize=8)
    return fig


__all__ = ["plot_calibration"]
