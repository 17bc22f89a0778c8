"""Figures of the re-tests on held-out spawns (docs/model.md §8): flexibility
(cross-validation of each arena's best controller in every arena) and scalability (each best
controller in its own arena with N = 5, 14, 50 robots).

Both mark the two-sided Mann-Whitney U test between a controller's own condition and each
other one (* p < 0.05, ** p < 0.01, *** p < 0.001, ns): the rows of statistics the re-test file
stores, the same rows its table prints (`study.retests.comparisons`); only data without them
(made by hand) has them computed, by the function that makes the file's (`retests.statistics`).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..study import retests
from ..study.rundir import RETEST_AXIS
from ..study.stats import significance_mark
from .sources import retest_source
from .style import MEAN_COLOUR, arena_colour, arena_label, legend, new_figure, styled

# no-break spaces (\u00a0) keep each mark with its p when the note wraps (`style.fit_text`)
MARKS_NOTE = ("Mann–Whitney U vs own condition: *\u00a0p<0.05, **\u00a0p<0.01, "
              "***\u00a0p<0.001, ns\u00a0not\u00a0sig.")  # fmt: skip


def statistics(ds: xr.Dataset, kind: str, own_n: int | None = None) -> list[dict]:
    """The Mann-Whitney rows of a re-test: the file's (`attrs["statistics"]`), else computed
    as the file's are (`retests.statistics`; own N = own_n, default 14)."""
    if ds.attrs.get("statistics") is not None:
        return list(ds.attrs["statistics"])
    axis = RETEST_AXIS[kind]
    table = {"fitness": ds.fitness.values, "controller_arena": ds.controller_arena.values,
             axis: ds[axis].values}  # fmt: skip
    return retests.statistics(kind, table, 14 if own_n is None else own_n)


def _brackets(ax, x_own: float, others: list[tuple[float, float]], top: float, step: float):
    """Brackets from x_own to each other x at rising heights, labelled with the mark of p."""
    for k, (x, p) in enumerate(sorted(others, key=lambda xp: abs(xp[0] - x_own))):
        y = top + step * (0.6 + 1.25 * k)
        ax.plot(
            [x_own, x_own, x, x],
            [y - 0.3 * step, y, y, y - 0.3 * step],
            color="0.25",
            lw=0.8,
            solid_capstyle="butt",
        )
        mark = significance_mark(p)
        ax.text(
            (x_own + x) / 2,
            y + (0.05 if mark != "ns" else 0.12) * step,
            mark,
            ha="center",
            va="bottom",
            fontsize=8 if mark != "ns" else 7,
        )
    return top + step * (0.6 + 1.25 * len(others) + 0.6)


def _panels(n: int, width: float = 2.3, height: float = 2.9):
    fig = new_figure(max(width * n + 0.5, 4.2), height)  # one panel: room for the legend
    axes = fig.subplots(1, n, squeeze=False, sharey=True)[0]
    return fig, axes


def _finish(fig: Figure, axes, ylabel: str, handles: list, ylim: tuple[float, float]) -> None:
    axes[0].set_ylabel(ylabel)
    axes[0].set_ylim(*ylim)
    for ax in axes:
        ax.grid(axis="y", alpha=0.25, lw=0.5)
    legend(
        fig,
        handles=handles,
        loc="outside lower center",
        ncol=len(handles) + 1,
        title=MARKS_NOTE,
        title_fontsize=7.5,
    )


def _range(values: np.ndarray) -> tuple[float, float, float]:
    """Lowest and highest value, and the height step of the significance brackets."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    step = max(hi - lo, 0.02) * 0.09
    return lo, hi, step


def _means_and_marks(ax, x, data, rows, conditions, hi, step, ms) -> float:
    """Mean of each condition as a red dot, and a significance bracket for each row of
    statistics (own condition against another); returns the height the brackets reach (or
    -inf without brackets)."""
    ax.plot(x, [d.mean() for d in data], ls="none", marker="o", ms=ms, color=MEAN_COLOUR,
            mec="white", mew=0.5, zorder=5)  # fmt: skip
    at = {float(c): x[j] for j, c in enumerate(conditions)}
    rows = [r for r in rows if float(r["own"]) in at and float(r["other"]) in at]
    if not rows:
        return -np.inf
    own = at[float(rows[0]["own"])]
    return _brackets(ax, own, [(at[float(r["other"])], r["p_value"]) for r in rows], hi, step)


@styled
def plot_flexibility(source) -> Figure:
    """Flexibility: fitness F (0-1) of each arena's best controller (one panel per controller)
    tested on held-out spawns in every arena (x). Box plots (median, quartiles, whiskers to
    1.5 IQR, outliers as circles) coloured by test arena, means as red dots, and the
    Mann-Whitney mark of the controller's own arena against each other one.

    `source`: an experiment directory, crossval.h5, `load_crossval`'s Dataset, or the arrays of
    a re-test in memory, a mapping with fitness (controller_arena, test_arena, repetition),
    controller_arena and test_arena (m), as `study.retests.crossval` returns them
    (`sources.retest_source`).
    """
    ds = retest_source(source, "crossval")
    stats = statistics(ds, "crossval")
    ctrl = [float(a) for a in ds.controller_arena.values]
    tests = [float(a) for a in ds.test_arena.values]
    palette = [*ctrl, *tests]
    fit = ds.fitness.values
    lo, hi, step = _range(fit)
    fig, axes = _panels(len(ctrl))
    x = np.arange(len(tests), dtype=float)
    top = hi
    for c, (ax, arena) in enumerate(zip(axes, ctrl, strict=True)):
        data = [fit[c, t][np.isfinite(fit[c, t])] for t in range(len(tests))]
        bp = ax.boxplot(
            data,
            positions=x,
            widths=0.55,
            patch_artist=True,
            medianprops={"color": "black", "lw": 1.2},
            flierprops={"marker": "o", "ms": 3, "mfc": "none", "mec": "0.3"},
        )
        for box, t in zip(bp["boxes"], tests, strict=True):
            box.set(facecolor=arena_colour(t, palette), alpha=0.55, edgecolor="0.15", lw=0.9)
        rows = retests.comparisons(stats, arena)
        top = max(top, _means_and_marks(ax, x, data, rows, tests, hi, step, ms=4.5))
        ax.set_xticks(x, [arena_label(t) for t in tests])
        ax.set_xlabel("test arena")
        ax.set_title(
            f"controller evolved in {arena_label(arena)}",
            color=arena_colour(arena, palette),
            weight="bold",
        )
    handles = [
        Patch(fc=arena_colour(t, palette), alpha=0.55, ec="0.15", label=arena_label(t))
        for t in tests
    ]
    handles.append(Line2D([], [], ls="none", marker="o", color=MEAN_COLOUR, label="mean"))
    _finish(fig, axes, "fitness F (0–1)", handles, (lo - step, top))
    reps = ds.sizes["repetition"]
    fig.suptitle(f"Flexibility: best controllers in every arena ({reps} held-out spawns each)")
    return fig


@styled
def plot_scalability(source, own_n: int | None = None, seed: int = 0) -> Figure:
    """Scalability: fitness F (0-1) of each arena's best controller in its own arena (one panel
    per controller) with N robots (x). Violins (kernel density of the repetitions, in the
    arena's colour), every repetition as a grey point (jittered in x), means as red dots, and
    the Mann-Whitney mark of the experiment's N against each other N.

    `source`: an experiment directory, scalability.h5, `load_scalability`'s Dataset, or a
    mapping with fitness (controller_arena, n_robots, repetition), controller_arena (m) and
    n_robots, as `study.retests.scalability` returns them (`sources.retest_source`); own_n: the
    own N of data without statistics, default 14.
    """
    ds = retest_source(source, "scalability")
    stats = statistics(ds, "scalability", own_n)
    ctrl = [float(a) for a in ds.controller_arena.values]
    sizes = [int(n) for n in ds.n_robots.values]
    fit = ds.fitness.values
    lo, hi, step = _range(fit)
    fig, axes = _panels(len(ctrl))
    x = np.arange(len(sizes), dtype=float)
    rng = np.random.default_rng(seed)
    top = hi
    for c, (ax, arena) in enumerate(zip(axes, ctrl, strict=True)):
        col = arena_colour(arena, ctrl)
        data = [fit[c, n][np.isfinite(fit[c, n])] for n in range(len(sizes))]
        spread = [i for i, d in enumerate(data) if len(d) > 1 and np.ptp(d) > 0]
        if spread:
            parts = ax.violinplot(
                [data[i] for i in spread], positions=x[spread], widths=0.7, showextrema=False
            )
            for body in parts["bodies"]:
                body.set(facecolor=col, edgecolor=col, alpha=0.35, lw=0.8)
        for i, d in enumerate(data):
            jitter = rng.uniform(-0.09, 0.09, len(d))
            ax.scatter(x[i] + jitter, d, s=9, color="0.35", lw=0, alpha=0.8, zorder=3)
        rows = retests.comparisons(stats, arena)
        top = max(top, _means_and_marks(ax, x, data, rows, sizes, hi, step, ms=5))
        ax.set_xticks(x, [str(n) for n in sizes])
        ax.set_xlabel("swarm size N (robots)")
        ax.set_title(
            f"controller of {arena_label(arena)}, in {arena_label(arena)}", color=col, weight="bold"
        )
    handles = [
        Patch(fc=arena_colour(a, ctrl), alpha=0.35, label=f"{arena_label(a)} density") for a in ctrl
    ]
    handles += [
        Line2D([], [], ls="none", marker="o", ms=4, color="0.35", label="repetition"),
        Line2D([], [], ls="none", marker="o", color=MEAN_COLOUR, label="mean"),
    ]
    _finish(fig, axes, "fitness F (0–1)", handles, (lo - step, top))
    reps = ds.sizes["repetition"]
    fig.suptitle(f"Scalability: best controllers with N robots ({reps} held-out spawns each)")
    return fig


__all__ = ["plot_flexibility", "plot_scalability", "statistics"]
