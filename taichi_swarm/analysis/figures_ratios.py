"""Figure of the ratios re-test (docs/followups.md, docs/model.md "Reality gap",
`study/ratios.py`): mean
fitness of each two-group controller over group mix x spawn distance, as heat maps, beside the
follow-up's own stored table where the swarm matches it (N = 10 in the 10 m arena)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .sources import followup_source
from .study_numbers import FOLLOWUP_RATIOS
from .style import new_figure, styled


def _heat(ax, table: np.ndarray, ratios, distances, title: str, vmin: float, vmax: float):
    """table (ratio, distance) of mean fitness, drawn with the mix on x and distance on y."""
    im = ax.imshow(table.T, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto")
    for i in range(len(ratios)):
        for d in range(len(distances)):
            v = table[i, d]
            ax.text(i, d, f"{v:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if v < (vmin + vmax) / 2 else "black")  # fmt: skip
    for d in range(len(distances)):  # the best mix of each distance, outlined
        i = int(np.argmax(table[:, d]))
        ax.add_patch(_outline(i, d))
    ax.set_xticks(range(len(ratios)), [f"{r:g}" for r in ratios])
    ax.set_yticks(range(len(distances)), [f"{s:g}" for s in distances])
    ax.set_xlabel("share r of controller 0")
    ax.set_title(title, fontsize=9)
    return im


def _outline(i: int, d: int):
    from matplotlib.patches import Rectangle

    return Rectangle((i - 0.5, d - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=1.2)


@styled
def plot_ratios(source) -> Figure:
    """Group mix x spawn distance: the mean fitness (0-1, colour and number) of each two-group
    controller (one heat map each) with a share r of its robots running controller 0 (x) and
    spawned at a fraction s of the evolution's spawn distance (y; 0: on the peak), the best mix
    of each distance outlined in red; beside them, the follow-up's own table (Isaac Gym) where
    the swarm matches it (N = 10 in the 10 m arena).

    `source`: an experiment directory or ratios.h5 (`load_ratios`), or the re-test in memory:
    the dict of `study.ratios.read` or of `study.ratios.ratios` (fitness (controller_arena,
    ratio, distance, repetition) with controller_arena, ratio, distance and group_sizes;
    `sources.followup_source`).
    """
    result = followup_source(source, "ratios")
    fit = np.asarray(result["fitness"]).mean(axis=-1)  # (controller, ratio, distance)
    ratios, distances = np.asarray(result["ratio"]), np.asarray(result["distance"])
    arenas = np.asarray(result["controller_arena"])
    n_robots = int(np.max(np.sum(result["group_sizes"], axis=-1)))
    ref = FOLLOWUP_RATIOS
    with_ref = (n_robots == ref["n_robots"] and np.isclose(arenas, ref["arena"]).any()
                and len(ratios) == len(ref["ratio"]) and np.allclose(ratios, ref["ratio"])
                and np.allclose(distances, ref["distance"]))  # fmt: skip
    tables = [(fit[c], f"ours: {a:g} m, N = {n_robots}") for c, a in enumerate(arenas)]
    if with_ref:
        title = f"follow-up (Isaac Gym), {ref['arena']:g} m, N = {ref['n_robots']}"
        tables.append((np.asarray(ref["mean_fitness"]).T, title))
    vmin = min(float(t.min()) for t, _ in tables)
    vmax = max(float(t.max()) for t, _ in tables)
    fig = new_figure(3.0 * len(tables) + 0.8, 3.0)
    axes = fig.subplots(1, len(tables), squeeze=False)[0]
    im = None
    for ax, (table, title) in zip(axes, tables, strict=True):
        im = _heat(ax, table, ratios, distances, title, vmin, vmax)
    axes[0].set_ylabel("spawn distance fraction s")
    fig.colorbar(im, ax=list(axes), label="mean fitness", shrink=0.9)
    fig.suptitle("Group mix x spawn distance (red: best mix per distance)", fontsize=9)
    return fig
