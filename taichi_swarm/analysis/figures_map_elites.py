"""Figures of a MAP-Elites experiment (docs/followups.md): the archive over iterations and its
final map over the behaviour descriptors.

- `plot_qd_progress`: QD score and coverage per iteration, mean ± sd over runs, per arena;
- `plot_archive`: the final archive of the run with the highest QD score as heat maps: the first
  two descriptors (default alignment x cohesion) with the best over the third (separation), and
  slices of the third at a few of its cells.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from .loaders import load_map_elites
from .style import arena_colour, arena_label, integer_ticks, new_figure, styled

ARCHIVE_CMAP = "viridis"


def _data(source) -> xr.Dataset:
    return source if isinstance(source, xr.Dataset) else load_map_elites(source)


def _band(ax, g, curves, col, label) -> None:
    curves = curves[~np.all(np.isnan(curves), axis=1)]
    n = np.sum(~np.isnan(curves), axis=0)
    mean = np.nanmean(curves, axis=0)
    sd = [np.nanstd(v, ddof=1) if k > 1 else 0.0 for v, k in zip(curves.T, n, strict=True)]
    sd = np.array(sd)
    ax.fill_between(g, mean - sd, mean + sd, color=col, alpha=0.22, lw=0)
    ax.plot(g, mean, color=col, label=f"{label} ({len(curves)} runs)")


@styled
def plot_qd_progress(source) -> Figure:
    """MAP-Elites progress: the archive's QD score (sum of the elites' fitness) and coverage
    (fraction of the grid's cells holding an elite) against iteration, per arena the mean over
    runs (line) and mean ± sd (band).

    `source`: an experiment directory or `load_map_elites`'s Dataset.
    """
    ds = _data(source)
    arenas = [float(a) for a in ds.arena.values]
    g = ds.generation.values
    fig = new_figure(7.0, 2.9)
    axes = fig.subplots(1, 2)
    for arena in arenas:
        col = arena_colour(arena, arenas)
        for ax, name in zip(axes, ("qd_score", "coverage"), strict=True):
            _band(ax, g, ds[name].sel(arena=arena).values, col, arena_label(arena))
    cells = int(np.prod(ds.attrs["cells"]))
    axes[0].set(xlabel="iteration", ylabel="QD score", title="QD score")
    axes[1].set(xlabel="iteration", ylabel="coverage (fraction of cells)",
                title=f"Coverage of the {' x '.join(map(str, ds.attrs['cells']))} = {cells} "
                "cells")  # fmt: skip
    for ax in axes:
        ax.grid(alpha=0.25, lw=0.5)
        ax.set_xlim(g[0], max(g[-1], 1))
        integer_ticks(ax.xaxis)
    axes[1].legend(title="arena", loc="lower right")
    return fig


def _edges(ds: xr.Dataset, i: int) -> np.ndarray:
    lo, hi = ds.attrs["ranges"][i]
    return np.linspace(lo, hi, ds.attrs["cells"][i] + 1)


@styled
def plot_archive(source, arena: float | None = None, slices: int = 3) -> Figure:
    """The final MAP-Elites archive of the run with the highest final QD score (first arena
    unless `arena` is given): the elite's fitness in each cell (colour; white: empty) over the
    first two descriptors, the best over the third descriptor (left), then the third
    descriptor's cells at `slices` evenly spaced values (right).

    `source`: an experiment directory or `load_map_elites`'s Dataset.
    """
    ds = _data(source)
    arena = float(ds.arena.values[0]) if arena is None else float(arena)
    names = ds.attrs["descriptors"]
    qd = ds.qd_score.sel(arena=arena).values
    last = np.array([r[~np.isnan(r)][-1] if np.any(~np.isnan(r)) else -np.inf for r in qd])
    run = int(np.argmax(last))
    grid = ds.archive.sel(arena=arena).values[run]
    if grid.ndim == 1:
        grid = grid[:, None]
    if grid.ndim == 2:
        panels = [("archive", grid)]
    else:  # the best over every descriptor after the first two, then slices of the third
        rest = tuple(range(2, grid.ndim))
        best = np.where(np.isfinite(grid), grid, -np.inf).max(axis=rest)
        panels = [(f"best over {', '.join(names[2:])}", np.where(np.isinf(best), np.nan, best))]
        if grid.ndim == 3:
            n3, e3 = grid.shape[2], _edges(ds, 2)
            picks = np.unique(np.linspace(0, n3 - 1, min(slices, n3)).round().astype(int))
            panels += [(f"{names[2]} in [{e3[j]:.2g}, {e3[j + 1]:.2g})", grid[:, :, j])
                       for j in picks]  # fmt: skip
    finite = grid[np.isfinite(grid)]
    vmin, vmax = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    fig = new_figure(2.3 * len(panels) + 0.9, 2.7)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    x = _edges(ds, 0)
    y = _edges(ds, 1) if len(names) > 1 else np.array([0.0, 1.0])
    for ax, (title, plane) in zip(axes, panels, strict=True):
        im = ax.pcolormesh(x, y, plane.T, cmap=ARCHIVE_CMAP, vmin=vmin, vmax=vmax)
        ax.set(xlabel=names[0], aspect="equal" if len(names) > 1 else "auto", title=title)
    axes[0].set_ylabel(names[1] if len(names) > 1 else "")
    fig.colorbar(im, ax=list(axes), shrink=0.85, pad=0.02, label="elite fitness")
    filled = np.isfinite(grid).mean()
    fig.suptitle(f"MAP-Elites archive, {arena_label(arena)} arena, run {run} (highest QD score "
                 f"{last[run]:.3g}; {filled:.0%} of cells filled)")  # fmt: skip
    return fig


__all__ = ["plot_qd_progress", "plot_archive"]
