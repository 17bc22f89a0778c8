"""The controllers file beside a behaviour recording (study/behaviour.py): what `behaviour`
writes, and that the file alone, without the run files (a clone of a published result), records
the same behaviour.h5 again bit for bit, through the command line."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import cli

from taichi_swarm.study import rundir
from taichi_swarm.study.behaviour import (
    CONTROLLERS_KIND,
    controllers_path,
    read_controllers,
    record_behaviour,
)
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.optimisers.de import DEConfig

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
QUIET = lambda *a, **k: None  # noqa: E731
DATASETS = ("positions", "headings", "mean_field", "order", "collisions", "fitness", "seeds",
            "genome", "reservoir")  # fmt: skip


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("controllers") / "tiny"
    exp = ExperimentConfig(name="tiny", arenas=(10.0, 30.0), runs=2, repetitions=1, arch=ARCH,
                           de=DEConfig(population=4, generations=2),
                           sim={"duration": 10.0})  # fmt: skip
    run_evolution(exp, out, show_progress=False)
    record_behaviour(out, RetestConfig.load("behaviour", repetitions=2, duration=15.0), echo=QUIET)
    return out


def arrays(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        return {(g, name): f[g][name][()] for g in f for name in DATASETS}


def test_behaviour_writes_what_it_played(recorded):
    path = controllers_path(recorded / "behaviour.h5")
    assert path == recorded / "behaviour_controllers.json"
    data = json.loads(path.read_text())
    assert data["kind"] == CONTROLLERS_KIND and data["behaviour"]["repetitions"] == 2
    exp, best = rundir.best_controllers(recorded)
    assert data["experiment"] == exp.to_dict()
    assert data["sources"] == rundir.run_sources(recorded, exp)
    with h5py.File(recorded / "behaviour.h5", "r") as f:
        for arena, c in data["controllers"].items():
            g = f[f"arena{arena}"]
            assert c["run"] == g.attrs["run"] == best[float(arena)].run
            np.testing.assert_array_equal(c["genome"], g["genome"][()])
            np.testing.assert_array_equal(c["reservoir"], g["reservoir"][()])
            assert c["behaviour_seeds"] == [int(s) for s in g["seeds"][()]]
    assert {"behaviour.h5", "behaviour_controllers.json"} <= set(rundir.manifest(recorded))
    exp2, best2, settings, sources = read_controllers(path)
    assert exp2 == exp and settings["duration"] == 15.0 and sources == data["sources"]
    for arena, c in best.items():
        np.testing.assert_array_equal(best2[arena].genome, c.genome)


def test_the_file_alone_records_the_same_behaviour(recorded, tmp_path):
    clone = tmp_path / "clone"
    clone.mkdir()
    shutil.copy(recorded / "behaviour_controllers.json", clone)
    proc = cli("behaviour", str(clone / "behaviour_controllers.json"), "--arch", ARCH)
    assert proc.returncode == 0, proc.stderr
    assert f"written: {clone / 'behaviour.h5'}" in proc.stdout
    want, got = arrays(recorded / "behaviour.h5"), arrays(clone / "behaviour.h5")
    assert want.keys() == got.keys()
    for key, value in want.items():
        np.testing.assert_array_equal(got[key], value, err_msg=str(key))
    with h5py.File(recorded / "behaviour.h5", "r") as a, h5py.File(clone / "behaviour.h5") as b:
        assert a.attrs["sources_json"] == b.attrs["sources_json"]  # the runs it came from
    again = json.loads((clone / "behaviour_controllers.json").read_text())
    first = json.loads((recorded / "behaviour_controllers.json").read_text())
    assert again["controllers"] == first["controllers"]
    # flags still win: one recording of one arena, the first of the same spawns
    proc = cli("behaviour", str(clone / "behaviour_controllers.json"), "--arch", ARCH,
               "--repetitions", "1", "--arena", "30",
               "--out", str(tmp_path / "one.h5"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with h5py.File(tmp_path / "one.h5", "r") as f:
        assert list(f) == ["arena30"]
        np.testing.assert_array_equal(f["arena30/positions"][()],
                                      want[("arena30", "positions")][:1])  # fmt: skip


def test_a_file_of_another_kind_is_a_one_line_error(recorded, tmp_path):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"kind": "something else"}))
    for path, message in ((other, "is not a behaviour controllers file (its kind is"),
                          (tmp_path / "missing.json", "is unreadable")):  # fmt: skip
        proc = cli("behaviour", str(path), "--arch", ARCH)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert proc.stderr.startswith("error: RUNS_DIR: ") and message in proc.stderr
