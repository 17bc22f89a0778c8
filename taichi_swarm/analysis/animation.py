"""`taichi-swarm animate RUNS_DIR/behaviour.h5 --arena 10 --out swarm.gif`: an animation of a
collective-behaviour recording (docs/model.md §3 and §8): the robots moving over the field as
arrows along their headings, with short trails, and the time, order Φ and mean field f_t in the
title. GIF through Pillow; MP4 through ffmpeg, which must be on PATH.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.collections import LineCollection
from matplotlib.patches import Rectangle

from ..config import check_file, fail, is_int, is_number
from ..study import fsio, interrupts
from .figures_behaviour import (
    _towards_centre,
    draw_field,
    draw_robots,
    field_grids,
    field_image,
    square_view,
)
from .loaders import load_behaviour, row_seconds, sim_config_of
from .sources import behaviour_from_run, is_run_output
from .style import arena_colour, new_figure, styled

FORMATS = (".gif", ".mp4")


class _GifWriter(PillowWriter):
    """PillowWriter with one palette for every frame and no dithering: the still background
    stays bit-identical between frames, so the GIF stores only what moved (a tenth of the
    size of Pillow's per-frame dithered palettes) and holds frames as 8-bit images."""

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image

        super().grab_frame(**savefig_kwargs)
        frame = self._frames.pop().convert("RGB")
        if not self._frames:
            self._palette = frame.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        self._frames.append(frame.quantize(palette=self._palette, dither=Image.Dither.NONE))

    def finish(self):
        self._frames[0].save(
            self.outfile,
            save_all=True,
            append_images=self._frames[1:],
            duration=int(round(1000 / self.fps)),
            loop=0,
            optimize=False,
        )


def _check(path: Path, out: Path, repetition: int, fps: float, every: int, trail: float):
    if path.is_dir():
        path = path / "behaviour.h5"
    check_file("BEHAVIOUR_H5", path, " (written by `taichi-swarm behaviour`)")
    _check_frames(out, repetition, fps, every, trail)
    return path


def _check_frames(out: Path, repetition: int, fps: float, every: int, trail: float) -> None:
    if out.suffix.lower() not in FORMATS:
        raise ValueError(f"--out: expected a .gif or .mp4 file, got {str(out)!r}")
    if out.suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(
            "--out: writing .mp4 needs ffmpeg on PATH, and it is not there; "
            "install ffmpeg or ask for a .gif"
        )
    if not (is_int(repetition) and repetition >= 0):
        fail("--repetition", "an integer >= 0", repetition)
    if not (is_number(fps) and fps > 0):
        fail("--fps", "frames per second > 0", fps)
    if not (is_int(every) and every >= 1):
        fail("--every", "a frame stride >= 1 (periods)", every)
    if not (is_number(trail) and trail >= 0):
        fail("--trail", "a trail length >= 0 s", trail)


@styled
def animate(
    behaviour,
    arena: float | None = None,
    out: str | Path = "swarm.gif",
    repetition: int = 0,
    fps: float = 20.0,
    every: int = 10,
    trail: float = 10.0,
    dpi: int = 100,
    size: float = 5.0,
    cfg=None,
    record_every: int = 1,
) -> Path:
    """Write the animation of one recording; returns the output path.

    `behaviour` is a `behaviour.h5` file (or its folder) with `arena` the arena to draw and
    `repetition` the recording, or the in-memory result of `Simulator.run(record=True)` (a
    `RunOutput` with positions (S, T', N, 2), headings (S, T', N) and the traces order,
    mean_field (S, T)) with `cfg` its SimConfig, `repetition` the swarm to draw and
    `record_every` the run's. Frames are every `every`-th recorded period (0.1 s each),
    played at `fps` frames per second; each robot trails its path over the last `trail` seconds.
    The view is fixed: the square holding every robot's whole path. `size` is the frame's width
    in inches."""
    out = Path(out)
    if is_run_output(behaviour):  # the in-memory result of Simulator.run(record=True)
        ds = behaviour_from_run(behaviour, cfg, record_every, "behaviour")
        S = ds.sizes["repetition"]
        if not (is_int(repetition) and 0 <= repetition < S):
            fail("repetition", f"a swarm index in 0..{S - 1}", repetition)
        _check_frames(out, repetition, fps, every, trail)
    else:
        path = _check(Path(behaviour), out, repetition, fps, every, trail)
        ds = load_behaviour(path, arena)
        R = ds.sizes["repetition"]
        if repetition >= R:
            raise ValueError(f"--repetition: {path} holds repetitions 0..{R - 1}, got "
                             f"{repetition}")  # fmt: skip
    ds = ds.isel(repetition=repetition)
    cfg = sim_config_of(ds)
    pos, head = ds.positions.values, ds.headings.values
    order, field, t = ds.order.values, ds.mean_field.values, ds.time.values
    L = cfg.arena_size
    dt = cfg.control_period
    row_dt = row_seconds(ds)  # s between recorded rows
    frames = np.arange(0, len(t), every)
    n_trail = int(round(trail / row_dt))
    colour = arena_colour(L)

    fig = new_figure(size, size * 1.04)
    ax = fig.subplots()
    xlim, ylim = square_view(pos, 1.5, pad=0.08)
    grids = field_grids(cfg) if cfg.field_changes else None
    image = draw_field(ax, cfg, xlim, ylim, resolution=200, period=0, grids=grids)
    ax.set(xlim=xlim, ylim=ylim, aspect="equal", xlabel="x (m)", ylabel="y (m)")
    ax.plot(L / 2, L / 2, marker="+", ms=8, mew=1.2, color="black", ls="none")
    ax.add_patch(Rectangle((0, 0), L, L, fill=False, lw=1.0, ec="0.3", ls=":"))
    _towards_centre(ax, L, xlim, ylim)
    trails = LineCollection([], colors=colour, linewidths=0.7, zorder=3)
    ax.add_collection(trails)
    robots = draw_robots(ax, pos[0], head[0], colour, size=0.12)
    title = ax.set_title("", fontsize=9, family="DejaVu Sans Mono")

    def update(k: int):
        lo = max(0, k - n_trail)
        trails.set_segments([pos[lo : k + 1, n] for n in range(pos.shape[1])] if k > lo else [])
        if grids is not None:  # a changing field: as the robots sense it in this frame
            period = int(round(t[k] / dt))
            image.set_data(field_image(cfg, xlim, ylim, 200, period, grids))
        robots.set_offsets(pos[k])
        robots.set_UVC(np.cos(head[k]), np.sin(head[k]))
        title.set_text(
            f"{L:g} m arena   t = {t[k]:6.1f} s   Φ = {order[k]:.2f}   f_t = {field[k]:.2f}"
        )
        return trails, robots, title

    update(int(frames[0]))
    fig.canvas.draw()  # lay out once (constrained), then keep that layout for every frame
    fig.set_layout_engine("none")
    fsio.make_dirs(out.parent)
    tmp = out.with_name(f".{out.stem}.part{out.suffix}")
    writer = _GifWriter(fps=fps) if out.suffix.lower() == ".gif" else FFMpegWriter(fps=fps)
    try:
        with writer.saving(fig, tmp, dpi):
            for k in frames:
                update(int(k))
                writer.grab_frame()
        with interrupts.deferred():
            tmp.replace(out)
    except OSError as exc:
        raise fsio.path_error(exc, out) from None
    except subprocess.CalledProcessError:  # ffmpeg failed: say why, if the disk knows
        why = fsio.probe(tmp)
        raise fsio.FileSystemError(
            out, fsio.REASONS.get(why, "ffmpeg could not write it")
        ) from None
    finally:
        fsio.discard(tmp)
    return out


__all__ = ["animate", "FORMATS"]
