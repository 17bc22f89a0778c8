"""Figures of the collective-behaviour recordings (docs/model.md §3 and §8): order Φ(t) and
mean field f_t with snapshots of the swarm at the peaks of order, collisions against time, and
the trajectories of every robot over the field.

Data (`source`, `sources.behaviour_source`): an experiment directory or a behaviour.h5, a
`load_behaviour` Dataset or a mapping arena (m) -> Datasets, or the in-memory result of
`Simulator.run(record=True)` (a RunOutput, each swarm a repetition) with `cfg=` its SimConfig and
`record_every=` the run's. Time series are at the recorded periods (every controller period,
0.1 s, in a file); one repetition is drawn where a figure shows a single swarm (`repetition`,
default 0).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from ..config import fail, is_int
from ..sim.landscapes import sample, sample_at, switch_grid
from .loaders import field_of, row_seconds, sim_config_of
from .sources import behaviour_source
from .style import (
    FIELD_CMAP,
    arena_colour,
    arena_label,
    legend,
    moving_average,
    new_figure,
    styled,
)

SMOOTH_S = 5.0  # moving-mean window of the order and collision curves, s (at most 1/30 of
# the recording, so that short recordings keep their detail)


def one_repetition(ds: xr.Dataset, repetition: int, option: str = "repetition") -> xr.Dataset:
    """The recording's repetition (a RunOutput's swarm) `repetition`; a one-line error naming
    `option` if it holds none such."""
    R = ds.sizes["repetition"]
    if not (is_int(repetition) and 0 <= repetition < R):
        fail(option, f"a repetition (swarm) index in 0..{R - 1}", repetition)
    return ds.isel(repetition=repetition)


def smoothing(ds: xr.Dataset) -> tuple[int, float]:
    """The moving-mean window of a recording: (rows, seconds), SMOOTH_S or a 30th of it."""
    dt = row_seconds(ds)
    seconds = min(SMOOTH_S, ds.sizes["time"] * dt / 30)
    w = max(1, int(round(seconds / dt)))
    return w, w * dt


PEAK_PROMINENCE = 0.05  # Φ (0-1): the least prominence of a marked peak of order ...
PEAK_RELATIVE = 0.2  # ... and the least as a fraction of the smoothed curve's range (max - min)


def peak_threshold(smooth: np.ndarray) -> float:
    """The prominence a peak of the smoothed order needs to be marked: PEAK_PROMINENCE, or
    PEAK_RELATIVE times the curve's range where that is more."""
    return max(PEAK_PROMINENCE, PEAK_RELATIVE * float(np.ptp(smooth)) if len(smooth) else 0.0)


def order_peaks(order: np.ndarray, window: int, n: int = 5) -> np.ndarray:
    """Indices (chronological) of the n highest peaks of the order smoothed over `window`
    periods, at least max(window, len / (3 n)) periods apart, counting only the peaks that
    stand out: a prominence (the peak's height above the higher of the lowest points between
    it and a higher part of the curve on either side, `scipy.signal.peak_prominences`) of at
    least `peak_threshold`, 0.05 in Φ or a fifth of the smoothed curve's range where that is
    more. Fewer if fewer stand out; none on a flat curve (one that varies by less than 0.05)."""
    from scipy.signal import find_peaks

    smooth = moving_average(order, window)
    idx, _ = find_peaks(smooth, distance=max(1, window, len(order) // (3 * n)),
                        prominence=peak_threshold(smooth))  # fmt: skip
    best = idx[np.argsort(smooth[idx])[::-1][:n]]
    return np.sort(best).astype(int)


def field_image(cfg, xlim, ylim, resolution: int = 240, period: int = 0, grids=None):
    """G (0-255) on a resolution x resolution raster of the view (row = y), 0 outside the
    arena (docs/model.md §1); a changing field as the robots sense it in `period` (since the reset),
    from grids = (first, switched) when given (`landscapes.sample_at`)."""
    xs = np.linspace(*xlim, resolution)
    ys = np.linspace(*ylim, resolution)
    pts = np.stack(np.meshgrid(xs, ys), axis=-1)
    if not cfg.field_changes:
        return sample(cfg, field_of(cfg) if grids is None else grids[0], pts)
    return sample_at(cfg, pts, period, grids)


def field_grids(cfg):
    """(first, switched) field grids of cfg, the second None without a switch."""
    return field_of(cfg), None if cfg.switch_landscape is None else switch_grid(cfg)


def draw_field(ax, cfg, xlim, ylim, resolution: int = 240, period: int = 0, grids=None, **kw):
    """The field G (0-255) as a grey image over the view, 0 outside the arena (docs/model.md §1); a
    changing field as sensed in `period` (`field_image`)."""
    return ax.imshow(
        field_image(cfg, xlim, ylim, resolution, period, grids),
        extent=(*xlim, *ylim),
        origin="lower",
        cmap=FIELD_CMAP,
        vmin=0,
        vmax=cfg.field_max,
        interpolation="bilinear",
        **kw,
    )


def draw_robots(ax, pos: np.ndarray, heading: np.ndarray, colour: str, size: float = 0.11):
    """Robots as arrows (length `size` inches) pointing along their headings."""
    return ax.quiver(
        pos[:, 0],
        pos[:, 1],
        np.cos(heading),
        np.sin(heading),
        color=colour,
        pivot="mid",
        angles="uv",
        scale_units="inches",
        scale=1 / size,
        width=0.012,
        headwidth=3.2,
        headlength=3.0,
        headaxislength=2.7,
        edgecolor="black",
        linewidth=0.3,
        zorder=4,
    )


def square_view(points: np.ndarray, min_half: float, pad: float = 0.15):
    """A square (xlim, ylim) holding every point (..., 2), at least 2 min_half wide."""
    pts = points.reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(min_half, (hi - lo).max() / 2 * (1 + pad))
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


def _scale_bar(ax, xlim, ylim) -> None:
    """A bar of a round length (about a quarter of the view) in the lower-left corner."""
    span = xlim[1] - xlim[0]
    length = max([x for x in (0.2, 0.5, 1, 2, 5, 10, 20, 50) if x <= span / 3.5] or [0.1])
    x0, y0 = xlim[0] + 0.06 * span, ylim[0] + 0.06 * span
    ax.plot([x0, x0 + length], [y0, y0], color="black", lw=1.6, solid_capstyle="butt", zorder=6)
    ax.text(
        x0 + length / 2,
        y0 + 0.025 * span,
        f"{length:g} m",
        ha="center",
        va="bottom",
        fontsize=6.5,
        zorder=6,
        bbox={"fc": "white", "ec": "none", "alpha": 0.6, "pad": 0.4},
    )


def _towards_centre(ax, arena: float, xlim, ylim) -> None:
    """If the arena centre is outside the view, an arrow at the view's edge pointing to it."""
    c = np.array([arena / 2, arena / 2])
    mid = np.array([np.mean(xlim), np.mean(ylim)])
    if xlim[0] <= c[0] <= xlim[1] and ylim[0] <= c[1] <= ylim[1]:
        return
    d = (c - mid) / np.linalg.norm(c - mid)  # the view is square: axes fraction ~ data
    tip = 0.5 + d * 0.47 / np.abs(d).max()
    ax.annotate(
        "to arena centre",
        xy=tip,
        xytext=tip - 0.2 * d,
        xycoords="axes fraction",
        ha="center",
        va="center",
        fontsize=6.5,
        zorder=7,
        arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.0},
        bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 0.5},
    )


def snapshot_instant(order: np.ndarray, peak: int, window: int) -> int:
    """The period of highest raw order in [peak - window/2, peak + window/2): the windows of
    peaks at least `window` apart are disjoint, so their snapshots are distinct."""
    lo, hi = max(0, peak - window // 2), min(len(order), peak - window // 2 + max(window, 1))
    return lo + int(np.argmax(order[lo:hi]))


@styled
def plot_collective_behaviour(source, repetition: int = 0, n_peaks: int = 5, cfg=None,
                              record_every: int = 1) -> Figure:  # fmt: skip
    """Collective behaviour, one row per arena: order Φ(t) (0-1; raw, and its moving mean
    over 5 s, or a 30th of a shorter recording, in the arena's colour) and mean field value
    f_t (G / G_max, 0-1, dashed) against time (s), the n_peaks highest peaks of the smoothed Φ
    numbered in time order; right of it, a snapshot of the swarm at each peak (the instant of
    highest raw Φ near it): robots as arrows along their headings over the field (grey,
    darker = higher G), with a scale bar in m. One repetition (`repetition`) per arena.
    A peak is marked only if it stands out: a prominence of at least 0.05 in Φ, or a fifth of
    the smoothed curve's range where that is more (`order_peaks`); where none does (a flat
    curve), the title says so and the snapshots are at evenly spaced times.

    `source`: an experiment directory or a behaviour.h5, a `load_behaviour` Dataset or a
    mapping arena (m) -> Datasets, or a RunOutput of `Simulator.run(record=True)` with `cfg`
    its SimConfig and `record_every` the run's (`sources.behaviour_source`).
    """
    data = behaviour_source(source, cfg, record_every)
    arenas = list(data)
    fig = new_figure(11.5, 2.05 * len(arenas) + 0.55)
    gs = fig.add_gridspec(len(arenas), 1 + n_peaks, width_ratios=[3.6] + [1.0] * n_peaks)
    im, snapshot_axes, flat = None, [], False
    for row, arena in enumerate(arenas):
        ds, col = one_repetition(data[arena], repetition), arena_colour(arena, arenas)
        t, order, field = ds.time.values, ds.order.values, ds.mean_field.values
        w, seconds = smoothing(ds)
        smooth = moving_average(order, w)
        peaks = order_peaks(order, w, n_peaks)
        ax = fig.add_subplot(gs[row, 0])
        every = f"every {row_seconds(ds):g} s"
        ax.plot(t, order, color=col, lw=0.5, alpha=0.35, label=f"order Φ ({every})")
        ax.plot(t, smooth, color=col, lw=1.5, label=f"order Φ ({seconds:g} s mean)")
        ax.plot(t, field, color="black", lw=1.3, ls="--", label="mean field value $f_t$")
        for k, i in enumerate(peaks, start=1):
            ax.plot(t[i], smooth[i], marker="o", ms=4, color=col, mec="black", mew=0.6)
            ax.annotate(
                str(k),
                (t[i], smooth[i]),
                xytext=(0, 4),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=8,
                weight="bold",
            )
        ax.set(ylim=(0, 1.12), xlim=(t[0], t[-1]), ylabel="Φ, $f_t$ (0–1)")
        title = f"{arena_label(arena)} arena (repetition {repetition})"
        if not len(peaks):
            flat = True
            title += f": no peak of Φ stands out (prominence < {peak_threshold(smooth):.2g})"
        ax.set_title(
            title,
            color=col,
            weight="bold",
            loc="left",
        )
        ax.grid(alpha=0.25, lw=0.5)
        if row == len(arenas) - 1:
            ax.set_xlabel("time (s)")
        if row == 0:
            ax.legend(loc="upper right", ncol=3, fontsize=7, handlelength=1.5)
        cfg = sim_config_of(ds)
        pos, head = ds.positions.values, ds.headings.values
        if len(peaks):
            snaps = [snapshot_instant(order, i, w) for i in peaks]
        else:  # evenly spaced instants, the last one the recording's end
            snaps = list(np.linspace(0, len(t) - 1, n_peaks).round().astype(int))
        half = (
            max(np.ptp(pos[i][np.all(np.isfinite(pos[i]), axis=1)], axis=0).max() for i in snaps)
            / 2
            * 1.3
        )
        for k, i in enumerate(snaps, start=1):
            sx = fig.add_subplot(gs[row, k])
            xlim, ylim = square_view(pos[i], min_half=max(1.0, half), pad=0.0)
            im = draw_field(sx, cfg, xlim, ylim, resolution=120,
                            period=int(round(t[i] / cfg.control_period)))  # fmt: skip
            draw_robots(sx, pos[i], head[i], col, size=0.1)
            sx.set(xlim=xlim, ylim=ylim, aspect="equal", xticks=[], yticks=[])
            for spine in sx.spines.values():
                spine.set(visible=True, color="0.4", lw=0.6)
            which = f"{k}: " if len(peaks) else ""
            sx.set_title(
                f"{which}t = {t[i]:.1f} s\nΦ = {order[i]:.2f}", fontsize=7.5, linespacing=1.1
            )
            snapshot_axes.append(sx)
            _scale_bar(sx, xlim, ylim)
    fig.colorbar(
        im, ax=snapshot_axes, shrink=0.9, pad=0.02, aspect=12, label="field value G (0–255)"
    )
    fig.suptitle(
        "Collective behaviour: order Φ and mean field $f_t$; the swarm at the peaks of order"
        + (" (at even times where none stands out)" if flat else "")
    )
    return fig


@styled
def plot_collisions(source, cfg=None, record_every: int = 1) -> Figure:
    """Collisions against time (s): the number of robot pairs closer than 2r + 0.01 m, as a
    moving mean over 5 s (or a 30th of a shorter recording), mean over repetitions (line)
    ± sd (band), one colour per arena.

    `source`: as `plot_collective_behaviour`'s (a RunOutput's swarms are its repetitions)."""
    data = behaviour_source(source, cfg, record_every)
    arenas = list(data)
    fig = new_figure(5.4, 3.0)
    ax = fig.subplots()
    for arena, ds in data.items():
        (w, seconds), col = smoothing(ds), arena_colour(arena, arenas)
        c = moving_average(ds.collisions.values.astype(float), w)
        mean = c.mean(axis=0)
        sd = c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.zeros_like(mean)
        t = ds.time.values
        ax.fill_between(t, np.maximum(mean - sd, 0), mean + sd, color=col, alpha=0.2, lw=0)
        ax.plot(t, mean, color=col, label=f"{arena_label(arena)} ({c.shape[0]} repetitions)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("colliding pairs (count)")
    ax.set_ylim(bottom=0)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.25, lw=0.5)
    ax.set_title(f"Collisions: pairs closer than 2r + 0.01 m ({seconds:g} s mean, ± sd)")
    fig.legend(title="arena", loc="outside right upper")
    return fig


@styled
def plot_trajectories(source, repetition: int = 0, cfg=None, record_every: int = 1) -> Figure:
    """Trajectories, one panel per arena: the path of every robot over the recording (thin
    lines in the arena's colour) over the field (grey, darker = higher G, colour bar 0-255),
    starts as black squares and ends as white squares, the arena's edge as a rectangle and its
    centre as +; axes in m. One repetition (`repetition`) per arena.

    `source`: as `plot_collective_behaviour`'s (a RunOutput's swarm `repetition`)."""
    data = behaviour_source(source, cfg, record_every)
    arenas = list(data)
    fig = new_figure(3.0 * len(arenas) + 0.8, 3.35)
    axes = fig.subplots(1, len(arenas), squeeze=False)[0]
    im = None
    for ax, (arena, ds) in zip(axes, data.items(), strict=True):
        ds = one_repetition(ds, repetition)
        cfg, col, pos = sim_config_of(ds), arena_colour(arena, arenas), ds.positions.values
        xlim, ylim = square_view(pos, 1.5, pad=0.12)
        im = draw_field(ax, cfg, xlim, ylim)
        for n in range(pos.shape[1]):
            ax.plot(pos[:, n, 0], pos[:, n, 1], color=col, lw=0.7, alpha=0.85)
        for t, face, z in ((0, "black", 4), (-1, "white", 5)):  # starts, then ends on top
            ax.plot(pos[t, :, 0], pos[t, :, 1], ls="none", marker="s", ms=3.5, mfc=face,
                    mec="black", mew=0.7, zorder=z)  # fmt: skip
        ax.plot(arena / 2, arena / 2, marker="+", ms=8, mew=1.2, color="black", ls="none")
        ax.add_patch(Rectangle((0, 0), arena, arena, fill=False, lw=1.0, ec="0.3", ls=":"))
        _towards_centre(ax, arena, xlim, ylim)
        ax.set(xlim=xlim, ylim=ylim, aspect="equal", xlabel="x (m)")
        ax.set_title(f"{arena_label(arena)} arena", color=col, weight="bold")
        seconds = ds.time.values[-1] + row_seconds(ds)
    axes[0].set_ylabel("y (m)")
    handles = [
        Line2D([], [], color="0.3", lw=0.8, label="robot path"),
        Line2D([], [], ls="none", marker="s", ms=4, color="black", label="start"),
        Line2D([], [], ls="none", marker="s", ms=4, mfc="white", mec="black", label="end"),
        Line2D([], [], ls="none", marker="+", ms=7, color="black", label="arena centre"),
        Line2D([], [], ls=":", color="0.3", label="arena edge"),
    ]
    legend(fig, handles=handles, loc="outside lower center", ncol=len(handles))
    fig.colorbar(im, ax=list(axes), shrink=0.8, pad=0.02, label="field value G (0–255)")
    fig.suptitle(f"Trajectories of every robot over {seconds:.0f} s (repetition {repetition})")
    return fig


__all__ = ["plot_collective_behaviour", "plot_collisions", "plot_trajectories", "order_peaks",
           "peak_threshold"]  # fmt: skip
