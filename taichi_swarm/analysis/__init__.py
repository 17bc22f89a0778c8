"""Analysis of an experiment (SPEC.md sections 8-10): loaders, one figure function per figure of
the study, the comparison table, the report and the animation.

    from taichi_swarm import analysis as an
    fig = an.plot_efficacy("runs/quick")           # a matplotlib Figure (Agg canvas)
    an.save_figure(fig, "efficacy")                # efficacy.png, efficacy.pdf
    an.write_report("runs/quick")                  # runs/quick/report/*.png, *.pdf, report.md

Figures: `plot_landscape`, `plot_efficacy`, `plot_flexibility`, `plot_scalability`,
`plot_collective_behaviour`, `plot_collisions`, `plot_trajectories`, and for MAP-Elites
`plot_qd_progress`, `plot_archive` (`load_map_elites`); each takes the experiment
directory or the data its loader returns (`load_evolution`, `load_crossval`,
`load_scalability`, `load_behaviour` / `load_behaviour_all`).
"""

from .animation import animate
from .figures_behaviour import plot_collective_behaviour, plot_collisions, plot_trajectories
from .figures_evolution import plot_efficacy, plot_landscape
from .figures_map_elites import plot_archive, plot_qd_progress
from .figures_retests import plot_flexibility, plot_scalability
from .loaders import (
    MissingData,
    behaviour_arenas,
    load_behaviour,
    load_behaviour_all,
    load_crossval,
    load_evolution,
    load_map_elites,
    load_scalability,
)
from .report import write_report
from .style import arena_colour, save_figure
from .tables import comparison_table

__all__ = [
    "MissingData", "animate", "arena_colour", "behaviour_arenas", "comparison_table",
    "load_behaviour", "load_behaviour_all", "load_crossval", "load_evolution", "load_map_elites",
    "load_scalability", "plot_archive", "plot_collective_behaviour", "plot_collisions",
    "plot_efficacy", "plot_flexibility", "plot_landscape", "plot_qd_progress", "plot_scalability",
    "plot_trajectories",
    "save_figure", "write_report",
]  # fmt: skip
