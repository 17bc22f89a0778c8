"""Figures and report of a one-arena experiment (issue 20): 10 m x 2 runs x 5 generations x 4
candidates of 5 s, its crossval, scalability, behaviour (with measures) and robustness re-tests
made in-process, and a ratios.h5 and adaptive.h5 of made-up fitness written by their modules'
own writers (the experiment is not a two-group one; the report draws whatever files it finds).

Checked as a reader would: no text of any figure outside the figure, `report` draws the
follow-ups' figures whenever their files are there, and report.md is well-formed Markdown.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import cli
from matplotlib.text import Text

from taichi_swarm import analysis as an
from taichi_swarm.analysis import report, style
from taichi_swarm.analysis.figures_followups import plot_adaptive
from taichi_swarm.analysis.figures_ratios import plot_ratios
from taichi_swarm.analysis.figures_robustness import plot_robustness
from taichi_swarm.study import adaptive, ratios, rundir
from taichi_swarm.study.behaviour import record_behaviour
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.retests import run_retest
from taichi_swarm.study.robustness import RobustnessConfig, run_robustness

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
QUIET = lambda *a, **k: None  # noqa: E731
FOLLOWUPS = ("robustness", "ratios", "adaptive")


def write_followups(runs_dir: Path, reps: int = 4, seed: int = 0) -> None:
    """ratios.h5 and adaptive.h5 of made-up fitness for runs_dir's best controller."""
    rng = np.random.default_rng(seed)
    exp, best = rundir.best_controllers(runs_dir)
    arena = sorted(best)[0]
    sources = rundir.run_sources(runs_dir, exp)
    rundir.record_written(runs_dir, runs_dir / "ratios.h5", runs_dir / "adaptive.h5")
    rc = ratios.RatiosConfig(repetitions=reps, ratios=(0.0, 0.5, 1.0), distances=(0.0, 1.0))
    res = {"fitness": 0.3 + 0.1 * rng.random((1, 3, 2, reps)),
           "seeds": np.zeros((1, 2, reps), np.uint64),
           "group_sizes": np.array([[[0, 14], [7, 7], [14, 0]]]),
           "controller_arena": np.array([arena]), "ratio": np.array(rc.ratios),
           "distance": np.array(rc.distances)}  # fmt: skip
    stats = ratios.statistics(res, {arena: 0.5})
    ratios.write(runs_dir / "ratios.h5", res, exp, {arena: best[arena]}, rc, stats, sources)
    ac = adaptive.AdaptiveConfig(repetitions=reps, distances=(0.0, 0.5, 1.0))
    res = {"fitness": 0.3 + 0.1 * rng.random((4, 3, reps)),
           "seeds": np.zeros((3, reps), np.uint64), "variant": np.array(adaptive.VARIANTS),
           "distance": np.array(ac.distances), "arena": arena,
           "runs": {"heterogeneous": 0, "homogeneous": 0}}  # fmt: skip
    adaptive.write(runs_dir / "adaptive.h5", res, adaptive.statistics(res), exp, exp, ac, sources)


@pytest.fixture(scope="module")
def one_arena(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("one_arena") / "one"
    exp = ExperimentConfig(name="one", arenas=(10.0,), runs=2, repetitions=2, arch=ARCH,
                           de=DEConfig(population=4, generations=5),
                           sim={"duration": 5.0})  # fmt: skip
    run_evolution(exp, out, show_progress=False)
    for kind in ("crossval", "scalability"):
        run_retest(kind, out, RetestConfig.load(kind, repetitions=4, duration=5.0), echo=QUIET)
    rc = RetestConfig.load("behaviour", repetitions=2, duration=5.0, measures=True)
    record_behaviour(out, rc, echo=QUIET)
    rc = RobustnessConfig(repetitions=4, noise_levels=(0.0, 1.0), failure_fractions=(0.0, 0.5),
                          switches=("none",), duration=5.0)  # fmt: skip
    run_robustness(out, rc, echo=QUIET)
    write_followups(out)
    return out


FIGURE_FUNCTIONS = {
    "landscape": an.plot_landscape,
    "efficacy": an.plot_efficacy,
    "flexibility": an.plot_flexibility,
    "scalability": an.plot_scalability,
    "collective_behaviour": an.plot_collective_behaviour,
    "collisions": an.plot_collisions,
    "trajectories": an.plot_trajectories,
    "robustness": lambda d: plot_robustness(an.load_robustness(d)),
    "ratios": lambda d: plot_ratios(an.load_ratios(d)),
    "adaptive": lambda d: plot_adaptive(an.load_adaptive(d)),
}


def drawn_texts(fig, dpi: float = style.DPI) -> list[tuple[str, object]]:
    """(text, window extent) of every non-empty text the figure draws at `dpi` (that of the
    saved files): titles, labels, tick labels, legends, annotations."""
    seen, draw = [], Text.draw

    def spy(self, renderer):
        draw(self, renderer)
        if self.get_visible() and self.get_text().strip():
            seen.append((self.get_text(), self.get_window_extent(renderer)))

    Text.draw = spy
    try:
        fig.set_dpi(dpi)
        fig.canvas.draw()
    finally:
        Text.draw = draw
    return seen


@pytest.mark.parametrize("name", FIGURE_FUNCTIONS)
def test_no_text_outside_the_figure(one_arena, name):
    """The landscape legend ended "its rob…", the trajectories' began "ot path", the
    scalability title ended "(30 held-ou": every text now lies inside the figure."""
    fig = FIGURE_FUNCTIONS[name](one_arena)
    texts = drawn_texts(fig)
    assert len(texts) > 5
    box = fig.bbox
    outside = [(t, e.bounds) for t, e in texts
               if e.x0 < box.x0 - 0.5 or e.x1 > box.x1 + 0.5 or e.y0 < box.y0 - 0.5
               or e.y1 > box.y1 + 0.5]  # fmt: skip
    assert not outside, f"{name}: {outside}"
    overlaps = [(a, b) for i, (a, ea) in enumerate(texts) for b, eb in texts[i + 1 :]
                if min(ea.x1, eb.x1) - max(ea.x0, eb.x0) > 1
                and min(ea.y1, eb.y1) - max(ea.y0, eb.y0) > 1]  # fmt: skip
    assert not overlaps, f"{name}: texts drawn over each other: {overlaps}"


def test_a_legend_too_wide_takes_fewer_columns():
    fig = style.new_figure(2.5, 3.0)
    ax = fig.subplots()
    for k in range(4):
        ax.plot([0, 1], [k, k], label=f"label {k}")
    style.legend(fig, loc="outside lower center", ncol=4)
    style.fit_text(fig)
    (made,) = fig.legends
    assert 1 < made._ncols < 4 and fig.get_size_inches()[0] == pytest.approx(2.5)
    box = fig.bbox
    assert all(box.x0 <= e.x0 and e.x1 <= box.x1 for _, e in drawn_texts(fig))


def test_report_draws_the_followup_figures(one_arena, tmp_path):
    """`report` draws robustness, ratios and adaptive whenever their files are there, lists
    them in report.md with their tables; without the files, it says nothing of them."""
    out = tmp_path / "report"
    proc = cli("report", str(one_arena), "--out", str(out), "--formats", "png")
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr
    md = (out / "report.md").read_text()
    for name in (*FIGURE_FUNCTIONS, *FOLLOWUPS):
        assert (out / f"{name}.png").read_bytes().startswith(b"\x89PNG"), name
    for name in FOLLOWUPS:
        assert f"![{name}]({name}.png)" in md and f"### {name}" in md
    assert "## Robustness" in md and "## Group mix and spawn distance" in md
    assert "## Adaptive controller" in md
    # one arena: no ranking of arenas to agree or disagree with the study's
    assert re.search(r"\| ranking of the arenas by final best fitness \| 10 m \| .* \| — \|", md)
    well_formed(md)


def well_formed(md: str) -> None:
    """No empty bullet; every table after a blank line under its caption (a paragraph), and
    followed by a blank line; every row with the header's number of cells."""
    lines = md.splitlines()
    assert not [ln for ln in lines if re.fullmatch(r"\s*[-*+]\s*", ln)], "empty bullet"
    k = 0
    while k < len(lines):
        if not lines[k].startswith("|"):
            k += 1
            continue
        start = k
        while k < len(lines) and lines[k].startswith("|"):
            k += 1
        table = lines[start:k]
        assert start >= 2 and lines[start - 1] == "", table[0]
        caption = lines[start - 2]
        assert caption and not caption.startswith(("|", "#", "-", "!", "*")), (caption, table[0])
        assert k == len(lines) or lines[k] == "", (table[0], lines[k])
        assert re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", table[1]), table[1]
        cells = table[0].count("|")
        assert all(row.count("|") == cells for row in table), table


def test_md_block_captions_tables_and_notes():
    text = "\n".join(["cap 1", "| a | b |", "|---|---|", "| 1 | 2 |", "note 1", "note 2", "",
                      "cap 2", "| c |", "|---|", "| 3 |", "note 3", "cap 3", "| d |",
                      "|---|"])  # fmt: skip
    md = report.md_block(text)
    assert md.split("\n\n") == [
        "cap 1", "| a | b |\n|---|---|\n| 1 | 2 |", "- note 1\n- note 2",
        "cap 2", "| c |\n|---|\n| 3 |", "- note 3", "cap 3", "| d |\n|---|",
    ]  # fmt: skip
    well_formed(md)
    # the behaviour summary with measures: two captioned tables, no stray "- " bullet
    from taichi_swarm.sim.measures import SWARM as MEASURE_TRACES
    from taichi_swarm.study.behaviour import format_behaviour

    shape = {"mean": 0.1, "sd": 0.0}
    summary = {10.0: {"fitness": shape, "order": shape, "collisions": shape, "peak_order_s": 1.0,
                      "shape": "(2, 50, 14, 2)",
                      "measures": dict.fromkeys(MEASURE_TRACES, shape)}}  # fmt: skip
    md = report.md_block(format_behaviour(summary))
    well_formed(md)
    assert md.split("\n\n")[2] == "behaviour measures (time averages; mean ± sd over repetitions)"
