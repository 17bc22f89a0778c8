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


def test_versus_side_by_side_times_both_sides_at_once(monkeypatch):
    """--versus-side-by-side: a process per side, one Taichi thread each, on a core each; both
    compile a case, then time it together."""
    monkeypatch.setattr(versus, "CASES", (("kinematic", 2, 5, {}), ("kinematic", 2, 14, {})))
    seen = []
    rows = versus.run_versus(ROOT, rounds=2, duration=1.0, min_seconds=0.0,
                             progress=seen.append, side_by_side=True)  # fmt: skip
    assert seen == ["versus round 1 side by side: done", "versus round 2 side by side: done"]
    assert [(r.n_robots, len(r.this), len(r.baseline)) for r in rows] == [(5, 2, 2), (14, 2, 2)]
    assert min(x for r in rows for x in r.this + r.baseline) > 0
    info, _ = versus.run_width(rounds=1, duration=1.0, min_seconds=0.0, progress=seen.append,
                               side_by_side=True)  # fmt: skip
    assert seen[-1] == "width round 1 side by side: done" and info["cpu_threads"] == 1


def test_side_by_side_needs_two_cpus(monkeypatch, capsys):
    from taichi_swarm import cli

    monkeypatch.setattr(versus.os, "sched_getaffinity", lambda pid: {3})
    with pytest.raises(ValueError, match="side-by-side: needs 2 CPUs, .* may use 1"):
        versus.run_versus(ROOT, side_by_side=True)
    argv = ["bench", "--suite", "versus", "--baseline", str(ROOT), "--versus-side-by-side"]
    assert cli.main(argv) == 2  # refused before Taichi starts or any suite runs
    assert capsys.readouterr().err == ("error: --versus-side-by-side: needs 2 CPUs, one per "
                                       "side; this process may use 1\n")  # fmt: skip


def test_side_by_side_a_failing_side_is_one_error_and_no_hang(monkeypatch, tmp_path):
    """A baseline whose process dies (here at import): one error naming it and its last line;
    this side's process, left waiting for the other, is ended."""
    monkeypatch.setattr(versus, "CASES", (("kinematic", 2, 5, {}),))
    (tmp_path / "taichi_swarm").mkdir()
    (tmp_path / "taichi_swarm" / "__init__.py").write_text("raise ImportError('broken')\n")
    with pytest.raises(RuntimeError, match=r"timing process of .* failed \(ImportError: broken"):
        versus.run_versus(tmp_path, rounds=1, duration=1.0, min_seconds=0.0, side_by_side=True)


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
