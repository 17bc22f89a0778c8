"""The MAP-Elites figures and their loader (analysis/figures_map_elites.py, loaders.py) on a tiny
MAP-Elites experiment whose `evaluate` is the synthetic stand-in `helpers.me_evaluate`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_MAP_ELITES, assert_dataset_labelled, assert_labelled, me_evaluate

from taichi_swarm.analysis import load_map_elites, plot_archive, plot_qd_progress
from taichi_swarm.analysis.loaders import MissingData
from taichi_swarm.analysis.report import write_report
from taichi_swarm.study import evolve, runlog


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("map_elites") / "exp"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(evolve, "evaluate", me_evaluate)
        evolve.run_evolution(TINY_MAP_ELITES, out, show_progress=False)
    return out


def test_loader_reshapes_the_last_archive(experiment):
    ds = load_map_elites(experiment)
    assert ds.archive.dims == ("arena", "run", "alignment", "cohesion", "separation")
    assert ds.archive.shape == (1, 2, 4, 4, 4) and ds.qd_score.shape == (1, 2, 4)
    np.testing.assert_allclose(ds.alignment.values, [0.125, 0.375, 0.625, 0.875])
    d = runlog.read_run(experiment / "arena10/run1.h5")
    np.testing.assert_array_equal(ds.archive.values[0, 1].ravel(), d["archive_objective"][-1])
    np.testing.assert_array_equal(ds.coverage.values[0, 1], d["coverage"])
    assert_dataset_labelled(ds)  # CF-style long_name and units on every variable and coordinate
    assert ds.alignment.attrs["long_name"].endswith("(cell centre)")
    assert "evolution/archive_objective" in assert_labelled(experiment / "arena10/run1.h5")


def test_figures(experiment):
    fig = plot_qd_progress(experiment)
    assert [ax.get_title() for ax in fig.axes[:2]][0] == "QD score"
    fig = plot_archive(experiment, slices=2)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[:3] == ["best over separation", "separation in [0, 0.25)",
                          "separation in [0.75, 1)"]  # fmt: skip


def test_report_draws_them_only_for_map_elites(experiment, tmp_path):
    write_report(experiment, tmp_path / "report", formats=("png",), echo=lambda *_: None)
    for name in ("map_elites_progress", "map_elites_archive", "efficacy"):
        assert (tmp_path / "report" / f"{name}.png").is_file()
    assert "(MAP-Elites), each the median over 3 spawns" in (
        tmp_path / "report" / "report.md").read_text()  # fmt: skip


def test_loader_refuses_other_experiments(tmp_path):
    from taichi_swarm.study.experiment import ExperimentConfig
    from taichi_swarm.study.rundir import write_experiment

    tmp_path.mkdir(exist_ok=True)
    write_experiment(tmp_path, ExperimentConfig())
    with pytest.raises(MissingData, match="is a de experiment, not MAP-Elites"):
        load_map_elites(tmp_path)
