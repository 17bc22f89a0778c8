"""Analysis of an experiment (docs/model.md §8–9): loaders, one figure function per figure of
the study, the comparison table, the report and the animation.

    from taichi_swarm import analysis as an
    fig = an.plot_efficacy("runs/quick")           # a matplotlib Figure (Agg canvas)
    an.save_figure(fig, "efficacy")                # efficacy.png, efficacy.pdf
    an.write_report("runs/quick")                  # runs/quick/report/*.png, *.pdf, report.md

Figures: `plot_landscape`, `plot_efficacy`, `plot_flexibility`, `plot_scalability`,
`plot_collective_behaviour`, `plot_collisions`, `plot_trajectories`, and for MAP-Elites
`plot_qd_progress`, `plot_archive` (`load_map_elites`); each takes the experiment
directory or the data its loader returns (`load_evolution`, `load_crossval`,
`load_scalability`, `load_behaviour` / `load_behaviour_all`). The follow-ups' re-tests:
`plot_robustness`, `plot_ratios`, `plot_adaptive`, of what `load_robustness`, `load_ratios`
and `load_adaptive` return. They take data in memory too (`sources`): the behaviour figures and
`animate` the result of `Simulator.run(record=True)` with `cfg=` and `record_every=`
(`behaviour_from_run` gives it as `load_behaviour`'s Dataset), the re-test figures the arrays of
a re-test, `plot_efficacy` best-so-far curves per arena.

    run = sim.run(record=True, record_every=5)
    an.plot_trajectories(run, cfg=cfg, record_every=5)
"""

from .animation import animate
from .figures_behaviour import plot_collective_behaviour, plot_collisions, plot_trajectories
from .figures_evolution import plot_efficacy, plot_landscape
from .figures_followups import plot_adaptive
from .figures_map_elites import plot_archive, plot_qd_progress
from .figures_ratios import plot_ratios
from .figures_retests import plot_flexibility, plot_scalability
from .figures_robustness import plot_robustness
from .loaders import (
    MissingData,
    behaviour_arenas,
    load_adaptive,
    load_behaviour,
    load_behaviour_all,
    load_crossval,
    load_evolution,
    load_map_elites,
    load_ratios,
    load_robustness,
    load_scalability,
)
from .report import write_report
from .sources import behaviour_from_run
from .style import arena_colour, save_figure
from .tables import comparison_table

__all__ = [
    "MissingData", "animate", "arena_colour", "behaviour_arenas", "behaviour_from_run",
    "comparison_table",
    "load_adaptive", "load_behaviour", "load_behaviour_all", "load_crossval", "load_evolution",
    "load_map_elites", "load_ratios", "load_robustness", "load_scalability", "plot_adaptive",
    "plot_archive", "plot_collective_behaviour", "plot_collisions", "plot_efficacy",
    "plot_flexibility", "plot_landscape", "plot_qd_progress", "plot_ratios", "plot_robustness",
    "plot_scalability", "plot_trajectories",
    "save_figure", "write_report",
]  # fmt: skip
