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
    kinds = [(float(a), str(c).split()[0]) for a, c in zip(result["arena"], result["controller"],
                                                            strict=True)]  # fmt: skip
    by_arena = len(set(kinds)) == len(kinds)  # one "ours" and one "study" line per arena at most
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
                        color=_colour(float(result["arena"][c]), arenas) if by_arena
                        else _colour(c, list(range(len(kinds)))),
                        label=str(label))  # fmt: skip
        if axis == "switch":
            ax.set_xticks(x, [str(v) for v in values])
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.25, lw=0.5)
    axes[0].set_ylabel("fitness (mean ± sd)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7)
    fig.suptitle("Robustness: each perturbation alone, on held-out spawns", fontsize=9)
    return fig


def combine(results: dict[str, dict]) -> dict:
    """Several robustness results on the same grid as one, each controller relabelled
    "<key>: <label>" (e.g. the controllers evolved with and without noise, for one figure)."""
    first = next(iter(results.values()))
    for key, r in results.items():
        for axis in ("noise", "failure", "switch"):
            if list(r[axis]) != list(first[axis]):
                raise ValueError(f"{key}: its {axis} axis differs from the first result's")
    return {
        "fitness": np.concatenate([r["fitness"] for r in results.values()]),
        "controller": np.array([f"{k}: {c}" for k, r in results.items() for c in r["controller"]]),
        "arena": np.concatenate([r["arena"] for r in results.values()]),
        **{axis: first[axis] for axis in ("noise", "failure", "switch")},
        "retest": first.get("retest", {}),
    }


def transfer_rows(a: dict, b: dict, label_a: str, label_b: str) -> list[dict]:
    """Per condition of two single-controller robustness results on the same spawns: each
    mean and the Mann-Whitney U test between them (does b's controller transfer better?)."""
    from ..study.stats import mann_whitney

    rows = []
    fa, fb = np.asarray(a["fitness"])[0], np.asarray(b["fitness"])[0]
    for n, lv in enumerate(a["noise"]):
        for f, fr in enumerate(a["failure"]):
            for s, sw in enumerate(a["switch"]):
                t = mann_whitney(fb[n, f, s], fa[n, f, s])
                rows.append({"noise": float(lv), "failure": float(fr), "switch": str(sw),
                             label_a: float(fa[n, f, s].mean()),
                             label_b: float(fb[n, f, s].mean()), **t})  # fmt: skip
    return rows
