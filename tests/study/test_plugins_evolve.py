"""Plug-ins through the whole pipeline (docs/controllers.md): an experiment whose controller
and task both come from a module outside the package evolves, resumes bit for bit, re-tests
and reports through the real command line, and its logs name and hash both plug-ins."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import helpers
import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.study import runlog

PLUGINS = Path(__file__).resolve().parents[2] / "examples" / "plugins"
TOML = """
name = "plugins"
seed = 5
arenas = [10.0]
runs = 1
repetitions = 2
retest_repetitions = 2
[sim]
duration = 4.0
n_robots = 6
controller = "my_controllers:Linear"
[sim.task]
field = 1.0
dispersion = -0.05
"my_tasks:spread" = 0.5
[de]
population = 5
generations = 3
"""
RUN = "arena10/run0.h5"


def cli(root: Path, *args: str, plugins: bool = True) -> subprocess.CompletedProcess:
    return helpers.cli(*args, cwd=root, paths=[PLUGINS] if plugins else [])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The experiment straight through, and the same run for 2 generations then resumed."""
    root = tmp_path_factory.mktemp("plugins")
    (root / "exp.toml").write_text(TOML)
    straight = cli(root, "evolve", "--config", "exp.toml", "--out", "straight", "--quiet")
    first = cli(root, "evolve", "--config", "exp.toml", "--out", "resumed", "--generations",
                "2", "--quiet")  # fmt: skip
    again = cli(root, "evolve", "--config", "exp.toml", "--out", "resumed", "--resume", "--quiet")
    for proc in (straight, first, again):
        assert proc.returncode == 0, proc.stderr[-3000:]
    return root


def test_resume_is_bit_identical(runs):
    a = runlog.read_run(runs / "straight" / RUN)
    b = runlog.read_run(runs / "resumed" / RUN)
    for name in ("candidate_fitness", "best_fitness"):
        np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]))


def test_logged_fitness_is_the_tasks_in_process(runs, monkeypatch):
    """A logged candidate, evaluated again here with its logged seeds, scores as logged; the
    log's config holds the task and its provenance both plug-ins with their source hashes."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    d = runlog.read_run(runs / "straight" / RUN)
    cfg = ts.SimConfig.from_dict(json.loads(d["attrs"]["sim_config_json"]), "log")
    assert cfg.task == (("dispersion", -0.05), ("field", 1.0), ("my_tasks:spread", 0.5))
    assert cfg.controller == "my_controllers:Linear"
    plugins = json.loads(d["attrs"]["plugins_json"])
    parts = [plugins["controller"], *plugins["task"]]
    assert {p["spec"] for p in parts} == {"my_controllers:Linear", "my_tasks:spread"}
    assert all(len(p["sha256"]) == 64 for p in parts)
    g, c = 2, 3
    per_rep = ts.evaluate(cfg, d["candidates"][g, c][None], d["reservoir"],
                          d["seeds"][g, c][None], reduce=None)  # fmt: skip
    np.testing.assert_array_equal(per_rep[0], d["candidate_fitness"][g, c])


def test_retests_and_report_take_the_plugins(runs):
    for args in (("crossval", "straight"), ("scalability", "straight", "--sizes", "4", "8"),
                 ("report", "straight")):  # fmt: skip
        proc = cli(runs, *args)
        assert proc.returncode == 0, proc.stderr[-3000:]
    text = (runs / "straight" / "report" / "report.md").read_text()
    assert "Controller `my_controllers:Linear`" in text
    assert "`-0.05 dispersion + 1 field + 0.5 my_tasks:spread`" in text


def test_without_the_plugins_on_the_path_it_is_one_line(runs):
    proc = cli(runs, "crossval", "straight", plugins=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and "failed to import" in lines[-1]
    assert "Traceback" not in proc.stderr
