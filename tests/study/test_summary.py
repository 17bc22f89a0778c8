"""summary: the numbers of `summarize` against the run files and an independent re-evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.sim.seeds import PURPOSES, spawn_seed
from taichi_swarm.study import runlog
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.rundir import run_paths
from taichi_swarm.study.summary import format_summary, summarize

EXP = ExperimentConfig(name="s", arenas=(10.0, 30.0), runs=3, retest_repetitions=3,
                       de=DEConfig(population=4, generations=2), sim={"duration": 3.0})  # fmt: skip


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("summary") / "exp"
    run_evolution(EXP, out, show_progress=False)
    return out


def test_summary_matches_the_run_files_and_a_re_evaluation(experiment):
    s = summarize(experiment, write=False)
    assert not (experiment / "summary.json").exists()  # write=False writes nothing
    assert s["experiment"] == "s" and s["retest_repetitions"] == 3
    for arena in EXP.arenas:
        runs = [runlog.read_run(p) for p in run_paths(experiment, EXP, arena)]
        a = s["arenas"][f"{arena:g}"]
        finals = [r["best_fitness"][-1] for r in runs]
        assert a["runs"] == [0, 1, 2] and a["final_best_fitness"] == finals
        assert a["final_best_mean"] == pytest.approx(np.mean(finals))
        assert a["final_best_sd"] == pytest.approx(np.std(finals, ddof=1))
        # the held-out re-test (purpose 4, key (4, run, 0, 0, r)) of run 1's final best genome
        seeds = np.array([[spawn_seed(EXP.seed, PURPOSES["retest"], 1, 0, 0, r)
                           for r in range(3)]], dtype=np.uint64)  # fmt: skip
        fit = ts.evaluate(EXP.sim_config(arena), runs[1]["best_genome"][-1][None],
                          runs[1]["reservoir"], seeds, reduce=None)  # fmt: skip
        assert a["retest_final_best"][1] == pytest.approx(fit.mean(), abs=1e-6)
    assert set(s["mann_whitney_final_best"]) == {"10 vs 30"}


def test_summary_json_and_format(experiment):
    s = summarize(experiment)
    assert json.loads((experiment / "summary.json").read_text()) == json.loads(json.dumps(s))
    text = format_summary(s)
    assert "| 10 m | 3 |" in text and "| 30 m | 3 |" in text and "Mann-Whitney U" in text


def test_no_complete_run_is_an_error(tmp_path, experiment):
    import shutil

    copy = tmp_path / "exp"
    shutil.copytree(experiment, copy)
    for p in copy.glob("arena*/run*.h5"):
        p.unlink()
    with (
        pytest.warns(UserWarning, match="missing, skipped"),
        pytest.raises(ValueError, match="no complete run to summarise"),
    ):
        summarize(copy)


def test_a_fifo_in_place_of_a_run_file_is_named_and_skipped(tmp_path, experiment):
    """`summary` hung on a FIFO in place of a run file (h5py's open blocks): now it names the
    file, skips it and summarises the other runs."""
    import shutil

    from helpers import fifo

    copy = tmp_path / "exp"
    shutil.copytree(experiment, copy)
    with fifo(copy / "arena10" / "run1.h5") as state:
        with pytest.warns(UserWarning, match="run1.h5: not a regular file \\(a FIFO\\); skipped"):
            s = summarize(copy, write=False)
    assert not state["blocked"]
    assert s["arenas"]["10"]["runs"] == [0, 2] and s["arenas"]["30"]["runs"] == [0, 1, 2]
