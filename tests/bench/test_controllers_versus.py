"""The controllers and versus bench suites (bench/controllers.py, bench/versus.py): their rows
come from real runs (a fresh process compiles without the cache; the other checkout's
processes alternate with this one's), and a bad baseline is one clear error."""

from __future__ import annotations

from pathlib import Path

import pytest

from taichi_swarm import backend
from taichi_swarm.bench import controllers as bc
from taichi_swarm.bench import models, speed, versus

ROOT = Path(__file__).resolve().parents[2]


def test_controller_rows_time_compile_and_cost(monkeypatch):
    monkeypatch.setattr(speed, "MIN_SECONDS", 0.0)
    rows = bc.run_controllers(2, duration=1.0, names=("original",))
    (r,) = rows
    assert (r.controller, r.genes, r.n_robots, r.kernel) == ("original", 18, 20, "lanes")
    assert r.first_call_seconds > r.warm_call_seconds > 0 and r.compile_seconds > 0
    assert r.evals_per_s == pytest.approx(2 * (1.0 / 600.0) / r.seconds)
    assert r.relative_cost == 1.0
    assert "| original | 18 | lanes |" in bc.format_controllers(rows)


def test_versus_times_both_checkouts_alternately(monkeypatch):
    monkeypatch.setattr(versus, "CASES", (("kinematic", 2, 5, {}),))
    seen = []
    rows = versus.run_versus(ROOT, rounds=2, duration=1.0, min_seconds=0.0,
                             progress=seen.append)  # fmt: skip
    assert seen == ["versus round 1 this: done", "versus round 1 baseline: done",
                    "versus round 2 baseline: done", "versus round 2 this: done"]  # fmt: skip
    (r,) = rows
    assert len(r.this) == len(r.baseline) == 2 and min(r.this + r.baseline) > 0
    assert r.ratio > 0 and "| kinematic | 2 | 5 |" in versus.format_versus(rows, "same")


def test_versus_refuses_a_folder_that_is_no_checkout(tmp_path):
    with pytest.raises(ValueError, match="baseline: .* is not a taichi_swarm checkout"):
        versus.run_versus(tmp_path)


def test_the_paper_preset_is_runs_paper_toml():
    from taichi_swarm.study.experiment import ExperimentConfig

    sim = ExperimentConfig.from_toml(ROOT / "runs" / "paper.toml").sim
    assert models.CALIBRATED == {k: v for k, v in sim.items() if k != "duration"}
    assert bc.MODEL.items() >= models.CALIBRATED.items()


def test_width_times_the_forced_width_against_taichis_own(monkeypatch):
    """`--suite width`: the same checkout with TAICHI_SWARM_VECTOR_WIDTH=auto, then off, each
    a fresh process; the backend it reports is the auto process's."""
    monkeypatch.setattr(versus, "CASES", (("kinematic", 2, 5, {}),))
    seen = []
    info, rows = versus.run_width(rounds=1, duration=1.0, min_seconds=0.0, progress=seen.append)
    assert seen == ["width round 1 auto: done", "width round 1 off: done"]
    assert info["vector_width"] == backend.backend_info()["vector_width"]
    (r,) = rows
    assert len(r.this) == len(r.baseline) == 1 and min(r.this + r.baseline) > 0
    table = versus.format_versus(rows, "Taichi's own width", this="auto width")
    assert "| auto width (evals/s) | Taichi's own width (evals/s) |" in table
