"""Figures comparing experiments of the follow-up studies (docs/followups.md, docs/model.md
"Reality gap"):
best-so-far curves of several experiments side by side (e.g. heterogeneous against homogeneous
swarms), with the Mann-Whitney U test between their final best-so-far fitness."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..study.stats import describe, mann_whitney
from .sources import evolution_source, followup_source
from .style import integer_ticks, new_figure, styled

COLOURS = ("#1b6ca8", "#d1495b", "#3a9d5d", "#edae49", "#66462c")


def final_values(source, option: str = "source") -> np.ndarray:
    """Final best-so-far fitness of every run (all arenas pooled; the follow-ups have one) of
    an experiment directory, `load_evolution`'s Dataset or best-so-far curves in memory
    (`sources.evolution_source`)."""
    last = evolution_source(source, option).best_fitness.isel(generation=-1).values.reshape(-1)
    return last[~np.isnan(last)]


def compare_rows(sources: dict) -> list[dict]:
    """Per experiment (label -> an experiment directory, `load_evolution`'s Dataset or
    best-so-far curves in memory): runs, final best-so-far mean/sd/median; then, for each pair,
    the two-sided Mann-Whitney U test of the final best-so-far (p, rank-biserial r)."""
    finals = {label: final_values(src, f"sources[{label!r}]") for label, src in sources.items()}
    rows = [{"experiment": k, "n": len(v), "median": float(np.median(v)), **describe(v)}
            for k, v in finals.items()]  # fmt: skip
    labels = list(finals)
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            rows.append({"experiment": f"{a} vs {b}", **mann_whitney(finals[a], finals[b])})
    return rows


def format_compare(rows: list[dict]) -> str:
    lines = ["| experiment | runs | final best-so-far mean ± sd | median |", "|---|---:|---:|---:|"]
    tests = []
    for r in rows:
        if "p_value" in r:
            tests.append(f"{r['experiment']}: Mann–Whitney U p = {r['p_value']:.3g}, "
                         f"rank-biserial r = {r['rank_biserial']:+.2f}")  # fmt: skip
        else:
            lines.append(f"| {r['experiment']} | {r['n']} | {r['mean']:.3f} ± {r['sd']:.3f} | "
                         f"{r['median']:.3f} |")  # fmt: skip
    return "\n".join(lines + [""] + tests)


@styled
def plot_compare(sources: dict, title: str = "") -> Figure:
    """Best-so-far fitness against generation: per experiment the mean over runs (line), mean
    ± sd (band) and each run (thin); the legend gives the final Mann-Whitney p of the first
    two experiments.

    `sources`: label -> an experiment directory, `load_evolution`'s Dataset or a mapping arena
    (m) -> best-so-far fitness (runs, generations) (`sources.evolution_source`)."""
    fig = new_figure(5.4, 3.1)
    ax = fig.subplots()
    evos = {label: evolution_source(src, f"sources[{label!r}]") for label, src in sources.items()}
    for (label, evo), col in zip(evos.items(), COLOURS, strict=False):
        curves = evo.best_fitness.values.reshape(-1, evo.sizes["generation"])
        curves = curves[~np.all(np.isnan(curves), axis=1)]
        g = evo.generation.values
        mean, sd = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0, ddof=1)
        for c in curves:
            ax.plot(g, c, color=col, lw=0.4, alpha=0.35)
        ax.fill_between(g, mean - sd, mean + sd, color=col, alpha=0.2, lw=0)
        ax.plot(g, mean, color=col, lw=1.6, label=f"{label} ({len(curves)} runs)")
    labels = list(sources)
    if len(labels) >= 2:
        a, b = (final_values(evos[k]) for k in labels[:2])
        t = mann_whitney(a, b)
        ax.plot([], [], " ", label=f"final: Mann–Whitney p = {t['p_value']:.3g}")
    ax.set_xlabel("generation")
    integer_ticks(ax.xaxis)
    ax.set_ylabel("best fitness so far (0–1)")
    ax.set_title(title or "Best fitness so far, mean ± sd over runs")
    ax.grid(alpha=0.25, lw=0.5)
    ax.legend(fontsize=7, loc="lower right")
    return fig


@styled
def plot_adaptive(source) -> Figure:
    """The adaptive re-test: fitness (0-1) against the spawn distance fraction s (1: where
    evolution spawned), one line per controller (solid: the fixed homogeneous and
    heterogeneous ones; dashed: the adaptive one with the simulation's and the robots' field
    bands), mean ± sd over the held-out spawns they share (points offset a little in s).

    `source`: an experiment directory or adaptive.h5 (`load_adaptive`), or the re-test in
    memory: the dict of `study.adaptive.read` or of `study.adaptive.adaptive` (fitness (variant,
    distance, repetition) with variant and distance; `sources.followup_source`).
    """
    result = followup_source(source, "adaptive")
    fig = new_figure(5.8, 3.0)
    ax = fig.subplots()
    fit, s = np.asarray(result["fitness"]), np.asarray(result["distance"])
    for v, (name, col) in enumerate(zip(result["variant"], COLOURS, strict=False)):
        sd = fit[v].std(axis=-1, ddof=1) if fit.shape[-1] > 1 else np.zeros(fit.shape[1])
        ax.errorbar(s + 0.006 * (v - 1.5), fit[v].mean(axis=-1), yerr=sd, marker="o", ms=3,
                    capsize=2, lw=1.3, color=col, label=str(name),
                    ls="--" if str(name).startswith("adaptive") else "-")  # fmt: skip
    ax.set_xlabel("spawn distance fraction s (1: the evolution's spawn)")
    ax.set_ylabel("fitness (mean ± sd)")
    ax.set_title("Adaptive controller against the fixed ones")
    ax.grid(alpha=0.25, lw=0.5)
    fig.legend(fontsize=7, loc="outside right upper")  # beside the axes: over no error bar
    return fig
