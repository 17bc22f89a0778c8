"""Figures of the environment and of evolution (docs/model.md §1, §6, §7 and §9).

- `plot_landscape`: the scalar field of each arena with the ring of spawn-box centres and one
  example spawn box (the study's environment figure);
- `plot_efficacy`: best-so-far fitness per generation, mean and mean ± sd over runs, per arena.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from ..config import SimConfig
from ..study.rundir import load_experiment
from . import study_numbers
from .loaders import experiment_dir, field_of
from .sources import evolution_source
from .style import (
    LANDSCAPE_CMAP,
    arena_colour,
    arena_label,
    field_extent,
    integer_ticks,
    legend,
    new_figure,
    styled,
)


def _configs(source) -> list[SimConfig]:
    if isinstance(source, SimConfig):
        return [source]
    if isinstance(source, str | Path):
        exp = load_experiment(experiment_dir(source))
        return [exp.sim_config(a) for a in exp.arenas]
    if isinstance(source, Mapping):
        return list(source.values())
    return list(source)


@styled
def plot_landscape(source, seed: int = 3) -> Figure:
    """The environment, one panel per arena: the scalar field G (0-255, colour bar) over the
    arena [0, L)^2 in m, where spawn boxes are centred (dashed: by default the ring of radius
    0.4 L around the centre (+); a follow-up rule's arc or segment), and one example spawn box
    (side 3·sqrt(N/14) m, or L/10) with its robots.

    `source`: an experiment directory, a SimConfig, or an iterable / mapping of SimConfigs.
    """
    from ..sim.seeds import spawn_box, spawn_locus, spawn_one

    cfgs = _configs(source)
    if not cfgs:
        raise ValueError("landscape: no arena to draw")
    arenas = [c.arena_size for c in cfgs]
    fig = new_figure(2.55 * len(cfgs) + 0.7, 3.2)
    axes = fig.subplots(1, len(cfgs), squeeze=False)[0]
    for ax, cfg in zip(axes, cfgs, strict=True):
        L = cfg.arena_size
        im = ax.imshow(
            field_of(cfg),
            extent=field_extent(L),
            cmap=LANDSCAPE_CMAP,
            vmin=0,
            vmax=cfg.field_max,
            interpolation="bilinear",
        )
        c = (L / 2, L / 2)
        locus = spawn_locus(cfg)  # the ring of docs/model.md §6, or a rule's arc or segment
        if cfg.spawn_centre_rule == "ring":
            ring = Circle(c, cfg.spawn_distance * L, fill=False, ls="--", lw=1.1, ec="white")
            ax.add_patch(ring)
        else:
            ax.plot(locus[:, 0], locus[:, 1], ls="--", lw=1.1, color="white")
        centre, w = spawn_box(cfg, np.random.default_rng(int(seed)))
        ax.add_patch(Rectangle(centre - w / 2, w, w, fill=False, lw=1.3, ec="white"))
        pos, _ = spawn_one(cfg, seed)
        ax.plot(pos[:, 0], pos[:, 1], ls="none", marker="o", ms=1.6, color="white", zorder=4)
        ax.plot(*c, marker="+", ms=7, mew=1.2, color="white", ls="none")
        col = arena_colour(L, arenas)
        ax.add_patch(Rectangle((0, 0), L, L, fill=False, lw=1.6, ec=col, zorder=3))
        lo = min(0.0, *(centre - w / 2), *locus.min(axis=0)) - 0.02 * L
        hi = max(L, *(centre + w / 2), *locus.max(axis=0)) + 0.02 * L
        ax.set(xlim=(lo, hi), ylim=(lo, hi), aspect="equal", xlabel="x (m)")
        ax.set_title(f"{arena_label(L)} arena", color=col, weight="bold")
    axes[0].set_ylabel("y (m)")
    ring = all(c.spawn_centre_rule == "ring" for c in cfgs)
    centres = "ring of spawn-box centres (0.4 L)" if ring else "spawn-box centres"
    scaled = all(c.spawn_box_rule == "scaled" for c in cfgs)
    box = "example spawn box, side 3·√(N/14) m" if scaled else "example spawn box"
    handles = [
        Line2D([], [], ls="--", color="black", lw=1.1, label=centres),
        Patch(fc="none", ec="black", lw=1.1, label=box),
        Line2D([], [], ls="none", marker="o", ms=3, color="black", label="its robots"),
        Line2D([], [], ls="none", marker="+", ms=7, color="black", label="arena centre"),
    ]
    legend(fig, handles=handles, loc="outside lower center", ncol=4, fontsize=7.5)
    fig.colorbar(im, ax=list(axes), shrink=0.85, pad=0.02, label="field value G (0–255)")
    return fig


@styled
def plot_efficacy(source, show_study: bool = True) -> Figure:
    """Efficacy: best-so-far fitness F (mean field value / G_max, 0-1) against generation,
    per arena the mean over runs (line) and mean ± sd (band). With `show_study`, the study's
    logged mean best-so-far over its 30 runs (dashed) and its mean ± sd (hatched band) over the
    generations drawn (docs/model.md §9; `study_numbers.study_curves`), and, once the runs reach
    100 generations, the paper text's final mean ± sd as error bars; never for an experiment of
    another optimiser than the study's DE (CMA-ES, MAP-Elites: another problem).

    `source`: an experiment directory, `load_evolution`'s Dataset, or best-so-far curves in
    memory, a mapping arena (m) -> best-so-far fitness (runs, generations) from any
    optimisation loop (`sources.evolution_source`).
    """
    evo = evolution_source(source)
    show_study = show_study and evo.attrs.get("optimiser", "de") == "de"
    arenas = [float(a) for a in evo.arena.values]
    fig = new_figure(5.4, 3.1)
    ax = fig.subplots()
    g = evo.generation.values
    study = study_numbers.study_curves() if show_study else {}
    for arena in arenas:
        curves = evo.best_fitness.sel(arena=arena).values
        curves = curves[~np.all(np.isnan(curves), axis=1)]
        n = np.sum(~np.isnan(curves), axis=0)
        mean = np.array(
            [
                np.mean(col[~np.isnan(col)]) if k else np.nan
                for col, k in zip(curves.T, n, strict=True)
            ]
        )  # no run reached it: NaN
        sd = np.array(
            [np.nanstd(col, ddof=1) if k > 1 else 0.0 for col, k in zip(curves.T, n, strict=True)]
        )
        col = arena_colour(arena, arenas)
        ax.fill_between(g, mean - sd, mean + sd, color=col, alpha=0.22, lw=0)
        ax.plot(g, mean, color=col, label=f"{arena_label(arena)} ({len(curves)} runs)")
        if arena in study:
            gs = g[g < len(study[arena]["best_so_far_mean"])]
            m, s = study[arena]["best_so_far_mean"][gs], study[arena]["best_so_far_sd"][gs]
            ax.plot(gs, m, color=col, ls="--", lw=1.0,
                    label=f"study, {arena_label(arena)} (30 runs)")  # fmt: skip
            ax.fill_between(gs, m - s, m + s, facecolor="none", edgecolor=col, alpha=0.5,
                            hatch="////", lw=0)  # fmt: skip
    if show_study and len(g) >= study_numbers.GENERATIONS:
        for i, arena in enumerate(a for a in arenas if a in study_numbers.PAPER_FINAL_BEST):
            m, s = study_numbers.PAPER_FINAL_BEST[arena]
            ax.errorbar(
                study_numbers.GENERATIONS - 1 + 1.5 * (i + 1),
                m,
                yerr=s,
                fmt="D",
                ms=3.5,
                color=arena_colour(arena, arenas),
                mec="black",
                mew=0.6,
                capsize=2,
                label="paper's text, final" if i == 0 else None,
            )
    ax.set_xlabel("generation")
    integer_ticks(ax.xaxis)
    ax.set_ylabel("best fitness so far F (0–1)")
    ax.set_xlim(g[0], max(g[-1], 1))
    setting = f", {evo.attrs['duration']:g} s evaluations" if "duration" in evo.attrs else ""
    ax.set_title(f"Efficacy: best fitness, mean ± sd over runs{setting}")
    fig.legend(title="arena", loc="outside right upper")
    ax.grid(alpha=0.25, lw=0.5)
    return fig


def final_best(source) -> dict[float, np.ndarray]:
    """Per arena, the final best-so-far fitness of the runs that reached the last generation."""
    last = evolution_source(source).best_fitness.isel(generation=-1)
    return {float(a): v[~np.isnan(v)] for a, v in zip(last.arena.values, last.values, strict=True)}


__all__ = ["plot_landscape", "plot_efficacy", "final_best"]
