"""Figure of the robustness re-test (`study/robustness.py`): each best controller's fitness
against each perturbation alone (sensor-noise level, failed fraction, field switch), the other
two at their first, clean, value; one line per controller, mean ± sd over held-out spawns."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .style import new_figure, styled

LINESTYLES = {"ours": "-", "study": "--"}


def _colour(arena: float, arenas: list[float]) -> str:
    palette = ("#1b6ca8", "#d1495b", "#3a9d5d", "#edae49", "#66462c", "#7b5ea7")
    return palette[arenas.index(arena) % len(palette)]


@styled
def plot_robustness(result: dict) -> Figure:
    """`result`: `study.robustness.read` output."""
    fit = np.asarray(result["fitness"])  # (controller, noise, failure, switch, repetition)
    arenas = sorted({float(a) for a in result["arena"]})
    panels = [
        ("noise", "sensor noise level (x the real Thymios')", lambda c: fit[c, :, 0, 0]),
        ("failure", f"failed fraction ({result.get('retest', {}).get('failure_mode', 'stop')})",
         lambda c: fit[c, 0, :, 0]),
        ("switch", "field after the switch", lambda c: fit[c, 0, 0, :]),
    ]  # fmt: skip
    panels = [p for p in panels if len(result[p[0]]) > 1]
    fig = new_figure(2.6 * len(panels) + 1.6, 2.9)
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    for ax, (axis, xlabel, cells) in zip(axes, panels, strict=True):
        values = result[axis]
        x = np.arange(len(values)) if axis == "switch" else np.asarray(values, float)
        for c, label in enumerate(result["controller"]):
            data = cells(c)
            kind = str(label).split()[0]
            ax.errorbar(x, data.mean(axis=-1), yerr=data.std(axis=-1, ddof=1), capsize=2,
                        marker="o", ms=3, lw=1.2, ls=LINESTYLES.get(kind, "-"),
                        color=_colour(float(result["arena"][c]), arenas),
                        label=str(label))  # fmt: skip
        if axis == "switch":
            ax.set_xticks(x, [str(v) for v in values])
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.25, lw=0.5)
    axes[0].set_ylabel("fitness (mean ± sd)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7)
    fig.suptitle("Robustness: each perturbation alone, on held-out spawns", fontsize=9)
    return fig
