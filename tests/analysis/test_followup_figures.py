"""Figures and tables of the follow-ups' re-tests (analysis/figures_robustness.py,
figures_ratios.py, figures_followups.py) on hand-made results with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_swarm.analysis import figures_followups as ff
from taichi_swarm.analysis import figures_ratios as fr
from taichi_swarm.analysis import figures_robustness as fb
from taichi_swarm.analysis.study_numbers import FOLLOWUP_RATIOS


def robustness_result(offset: float, label: str = "ours 10 m") -> dict:
    rng = np.random.default_rng(int(offset * 100))
    fit = 0.5 + offset + 0.01 * rng.standard_normal((1, 2, 3, 2, 8))
    fit[0, :, 1:] -= 0.2  # failures hurt
    return {"fitness": fit, "controller": np.array([label]), "arena": np.array([10.0]),
            "noise": np.array([0.0, 1.0]), "failure": np.array([0.0, 0.1, 0.5]),
            "switch": np.array(["none", "circle_corner"]),
            "retest": {"failure_mode": "stop"}}  # fmt: skip


def test_robustness_figure_combine_and_transfer():
    a, b = robustness_result(0.0), robustness_result(0.1)
    both = fb.combine({"clean": a, "rugged": b})
    assert list(both["controller"]) == ["clean: ours 10 m", "rugged: ours 10 m"]
    assert both["fitness"].shape == (2, 2, 3, 2, 8)
    fig = fb.plot_robustness(both)
    assert len(fig.axes) == 3
    rows = fb.transfer_rows(a, b, "clean", "rugged")
    assert len(rows) == 2 * 3 * 2
    assert all(r["rugged"] > r["clean"] and r["rank_biserial"] == 1.0 for r in rows)
    c = robustness_result(0.0)
    c["noise"] = np.array([0.0, 2.0])
    with pytest.raises(ValueError, match="noise axis"):
        fb.combine({"a": a, "c": c})


def test_ratios_figure_draws_the_follow_up_table_beside_ours():
    R, D = len(FOLLOWUP_RATIOS["ratio"]), len(FOLLOWUP_RATIOS["distance"])
    res = {"fitness": np.full((1, R, D, 4), 0.5), "ratio": np.array(FOLLOWUP_RATIOS["ratio"]),
           "distance": np.array(FOLLOWUP_RATIOS["distance"]), "controller_arena": np.array([10.0]),
           "group_sizes": np.array([[[int(10 * r), int(10 * (1 - r))]
                                     for r in FOLLOWUP_RATIOS["ratio"]]])}  # fmt: skip
    fig = fr.plot_ratios(res)
    heat = [ax for ax in fig.axes if ax.get_title()]
    assert len(heat) == 2 and "follow-up" in heat[1].get_title()
    res["group_sizes"] = res["group_sizes"] * 2  # 20 robots: no stored table to compare with
    assert len([ax for ax in fr.plot_ratios(res).axes if ax.get_title()]) == 1


def test_adaptive_figure():
    res = {"fitness": np.random.default_rng(0).random((4, 3, 5)), "distance": np.array([0, .5, 1]),
           "variant": np.array(["homogeneous", "heterogeneous", "adaptive (sim)",
                                "adaptive (robots)"])}  # fmt: skip
    fig = ff.plot_adaptive(res)
    assert len(fig.legends[0].get_texts()) == 4  # beside the axes, over no error bar


def test_robustness_marks_are_the_tables():
    """The figure marks each condition as the re-test's table does, from the same rows."""
    from taichi_swarm.study import robustness

    r = robustness_result(0.0)
    r["statistics"] = robustness.statistics(r)
    fig = fb.plot_robustness(r)
    marks = {ax.get_xlabel().split()[0]: [t.get_text() for t in ax.texts] for ax in fig.axes}
    table = robustness.format_table(r, r["statistics"]).splitlines()[-1]
    cells = [c.strip() for c in table.strip("|").split("|")][2:]  # noise x1, fail 0.1, 0.5, ...
    in_table = [c.split("%")[1] for c in cells]
    assert marks["failed"] == ["***", "***"] == in_table[1:3]
    assert marks["sensor"] == [m for m in in_table[:1] if m]
    assert marks["field"] == [m for m in in_table[3:] if m]
