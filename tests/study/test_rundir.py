"""rundir: the runs/<name>/ layout, complete runs, best controllers, re-test files, and the one
record of a run's model."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from taichi_swarm.config import SimConfig
from taichi_swarm.study import rundir, runlog
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import DEConfig

EXP = ExperimentConfig(name="t", arenas=(10.0, 12.5), runs=2,
                       de=DEConfig(population=4, generations=2), sim={"duration": 2.0})  # fmt: skip


def fake_run(path, best: float, status: str = "complete", generations: int = 2) -> None:
    """Run k of EXP (its index, seed, model and reservoir, from the path) through the real
    writer, with made-up generations."""
    from taichi_swarm.sim.seeds import reservoir
    from taichi_swarm.study import runlog

    arena, k = float(path.parent.name[len("arena") :]), int(path.stem[len("run") :])
    cfg = EXP.sim_config(arena)
    attrs = {"run": k, "experiment_seed": EXP.seed, "sim_config_json": cfg.to_json()}
    runlog.create(path, attrs=attrs, reservoir=reservoir(cfg, EXP.seed, k), population=4,
                  genes=18, repetitions=2)  # fmt: skip
    for g in range(generations):
        runlog.append_generation(path, {
            "candidates": np.zeros((4, 18)), "candidate_fitness": np.zeros((4, 2)),
            "seeds": np.zeros((4, 2), np.uint64), "population": np.zeros((4, 18)),
            "population_fitness": np.zeros(4), "best_fitness": best * (g + 1) / 2,
            "best_genome": np.full(18, best), "evaluation_seconds": 0.0,
        }, {}, g)  # fmt: skip
    if status == "complete":
        runlog.mark_complete(path)


def test_paths_are_derived_from_the_experiment(tmp_path):
    folder = tmp_path / "arena12.5"
    assert rundir.run_paths(tmp_path, EXP, 12.5) == [folder / "run0.h5", folder / "run1.h5"]
    assert rundir.existing_outputs(tmp_path / "none") == []


def test_experiment_round_trip_and_errors(tmp_path):
    rundir.write_json_atomic(tmp_path / "experiment.json", EXP.to_dict())
    assert rundir.load_experiment(tmp_path) == EXP
    assert rundir.existing_outputs(tmp_path) == [tmp_path / "experiment.json"]
    with pytest.raises(ValueError, match="not an experiment directory"):
        rundir.load_experiment(tmp_path / "none")
    (tmp_path / "experiment.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        rundir.load_experiment(tmp_path)


def test_complete_runs_and_the_best_controller(tmp_path):
    rundir.write_json_atomic(tmp_path / "experiment.json", EXP.to_dict())
    a, b = rundir.run_paths(tmp_path, EXP, 10.0)
    fake_run(a, 0.3)
    fake_run(b, 0.5)
    c, d = rundir.run_paths(tmp_path, EXP, 12.5)
    fake_run(c, 0.9, status="running")  # incomplete: never the best
    with pytest.warns(UserWarning) as caught:
        runs = rundir.complete_runs(tmp_path, EXP, 12.5)
    assert ["incomplete run" in str(w.message) for w in caught] == [True, False]  # run1: missing
    assert runs == []
    with pytest.warns(UserWarning):
        exp, best = rundir.best_controllers(tmp_path)
    assert exp == EXP and set(best) == {10.0}
    ctl = best[10.0]
    assert (ctl.run, ctl.fitness) == (1, 0.5) and np.all(ctl.genome == 0.5)


def test_a_run_of_another_experiment_is_skipped_as_resume_refuses_it(tmp_path):
    """summary counted a run file symlinked in from another experiment (40 generations where
    10 are planned; the final best moved), though --resume refuses it: the same check now."""
    rundir.write_json_atomic(tmp_path / "experiment.json", EXP.to_dict())
    a, b = rundir.run_paths(tmp_path, EXP, 10.0)
    fake_run(a, 0.3)
    other = tmp_path / "other" / "arena10" / "run1.h5"
    fake_run(other, 0.9, generations=5)  # run 1 of the same settings, beyond the 2 planned
    b.symlink_to(other)
    with pytest.warns(UserWarning, match=f"^{b}: not run 1 of this experiment \\(it holds 5 "
                      "generations, the experiment plans 2\\); skipped$"):  # fmt: skip
        assert [k for k, _ in rundir.complete_runs(tmp_path, EXP, 10.0)] == [0]
    b.unlink()
    b.symlink_to(a)  # run 0's file as run 1
    with pytest.warns(UserWarning, match="not run 1 of this experiment \\(it is run 0; its "
                      "reservoir is another\\); skipped"):  # fmt: skip
        assert [k for k, _ in rundir.complete_runs(tmp_path, EXP, 10.0)] == [0]
    data = runlog.read_run(a)
    assert rundir.not_this_run(data, EXP, 10.0, 0) == []
    assert rundir.not_this_run(data, EXP.replace(seed=1), 10.0, 0) == [
        f"its seed is {EXP.seed}, not 1",
        "its reservoir is another",
    ]


def test_a_fifo_in_place_of_a_run_file_is_skipped_not_opened(tmp_path):
    """summary, the re-tests and the report read the runs through complete_runs and
    run_sources: a FIFO there is named and skipped (h5py's open would block for ever)."""
    from helpers import fifo

    rundir.write_json_atomic(tmp_path / "experiment.json", EXP.to_dict())
    a, b = rundir.run_paths(tmp_path, EXP, 10.0)
    fake_run(a, 0.3)
    with fifo(b) as state:
        with pytest.warns(UserWarning, match=f"{b}: not a regular file \\(a FIFO\\); skipped"):
            assert [k for k, _ in rundir.complete_runs(tmp_path, EXP, 10.0)] == [0]
        sources = rundir.run_sources(tmp_path, EXP)
        assert sources["arena10/run1.h5"] == "damaged: not a regular file (a FIFO)"
    assert not state["blocked"]


def test_stored_sim_config_is_the_one_record(tmp_path):
    cfg = SimConfig(arena_size=30.0, control_period=0.2)
    assert rundir.stored_sim_config({"sim_config_json": cfg.to_json()}) == cfg
    assert rundir.stored_sim_config({"sim_config_json": cfg.to_json().encode()}) == cfg


def test_read_retest(tmp_path):
    path = tmp_path / "crossval.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update(kind="crossval", status="complete", statistics_json="[]",
                       retest_json="{}", experiment_json=json.dumps(EXP.to_dict()))  # fmt: skip
        f["fitness"] = np.ones((1, 2, 3))
        f["controller_arena"] = [10.0]
        f["test_arena"] = [10.0, 30.0]
        f["run"] = [1]
    r = rundir.read_retest(path, "crossval")
    assert r["fitness"].shape == (1, 2, 3) and list(r["test_arena"]) == [10.0, 30.0]
    assert r["statistics"] == [] and r["experiment"]["name"] == "t"
    with pytest.raises(ValueError, match="not a complete scalability re-test file"):
        rundir.read_retest(path, "scalability")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"x")
    with pytest.raises(ValueError, match="is unreadable"):
        rundir.read_retest(bad, "crossval")


def test_the_manifest_lists_what_the_experiment_wrote(tmp_path):
    rundir.write_experiment(tmp_path, EXP, written=["arena10/run0.h5"])
    assert rundir.load_experiment(tmp_path) == EXP  # the manifest is no setting
    rundir.record_written(tmp_path, tmp_path / "summary.json", tmp_path / "report" / "a.png",
                          tmp_path.parent / "elsewhere.h5")  # fmt: skip
    assert rundir.manifest(tmp_path) == ["arena10/run0.h5", "experiment.json", "report/a.png",
                                         "summary.json"]  # fmt: skip
    rundir.write_experiment(tmp_path, EXP)  # a resume keeps it
    assert "summary.json" in rundir.manifest(tmp_path)
    for name in ("arena10/run0.h5", "arena10/run0.h5.tmp", "report/a.png", "report/notes.txt"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("x")
    assert rundir.foreign_files(tmp_path) == ["report/notes.txt"]
    (tmp_path / "report/notes.txt").unlink()
    rundir.remove_owned(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_an_experiment_from_before_the_manifest_owns_what_the_package_writes(tmp_path):
    rundir.write_json_atomic(tmp_path / "experiment.json", EXP.to_dict())  # no manifest
    for name in ("arena10/run1.h5", "arena10/run7.h5", "summary.json", "report/efficacy.png",
                 "report/report.md", "report/my_notes.txt"):  # fmt: skip
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("x")
    assert rundir.manifest(tmp_path) == ["arena10/run1.h5", "experiment.json",
                                         "report/efficacy.png", "report/report.md",
                                         "summary.json"]  # fmt: skip
    assert rundir.foreign_files(tmp_path) == ["arena10/run7.h5", "report/my_notes.txt"]


def test_what_a_sigkill_mid_commit_leaves_is_cleaned_up(tmp_path):
    rundir.write_experiment(tmp_path, EXP, written=["summary.json"])
    for name in ("experiment.json.tmp", "summary.json.tmp", "arena10/run1.h5.tmp", "mine.tmp"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("half")
    rundir.discard_temporaries(tmp_path, [tmp_path / "arena10/run1.h5"])
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert left == ["experiment.json", "mine.tmp"]  # not ours: left alone
