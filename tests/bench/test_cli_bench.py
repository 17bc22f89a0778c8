"""`taichi-swarm bench`: an explicitly asked backend or a one-line error, and every suite."""

from __future__ import annotations

import json
import re

import pytest
from helpers import cli


@pytest.mark.parametrize("arch", ["cuda", "vulkan", "metal"])
def test_bench_never_falls_back_from_an_asked_backend(arch):
    proc = cli("bench", "--arch", arch, "--swarms", "1", "--duration", "0.1", "--no-reference")
    if proc.returncode == 0:  # the backend exists here: it must be the one that ran
        assert f"backend: {arch} on " in proc.stdout
        return
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(f"error: arch: backend {arch!r}"), errors
    assert "backend: x64" not in proc.stdout and "backend: arm64" not in proc.stdout


def test_any_gpu_is_a_gpu_or_a_one_line_error():
    # "gpu" tries cuda, vulkan, metal in child processes (Taichi's own choice also tries
    # OpenGL, whose start-up crashes the process on some machines without a GPU).
    proc = cli("bench", "--arch", "gpu", "--swarms", "1", "--duration", "0.1", "--no-reference")
    if proc.returncode == 0:
        assert "backend: x64" not in proc.stdout and "backend: arm64" not in proc.stdout
        return
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert errors == [
        "error: arch: backend 'gpu' could not start (none of cuda, vulkan, metal is available)"
    ]


def test_bench_runs_every_suite_and_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = cli(
        "bench", "--suite", "all", "--arch", "cpu", "--swarms", "2", "--robots", "5",
        "--duration", "1", "--ref-duration", "0.2", "--growth-swarms", "1", "--growth-robots",
        "5", "--growth-at-swarms", "1", "--growth-work", "1e3", "--growth-large", "1x70",
        "--growth-full", "1x5",
        "--memory-swarms", "4",
        "--memory-duration", "1", "--fastmath-rounds", "1", "--fastmath-swarms", "2",
        "--controller-swarms", "2", "--controllers", "original", "--peers-sizes", "2x5",
        "--peers-steps", "2", "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout[proc.stdout.index("backend: ") :].splitlines()[0]
    assert re.search(r" CPU threads(, LLVM vector width (8|16) \(CPU '[^']+' to LLVM\))?, "
                     r"Taichi 1\.7", first) and "; commit " in first  # fmt: skip
    for text in ("| 2 | 5 | ", "**Cost growth over S (N = 14)**", "| generation | 4 x 14 | 1 s |",
                 "| recorded_rollout | 1 x 14 |", "agreement: skipped"):  # fmt: skip
        assert text in proc.stdout
    data = json.loads(out.read_text())
    assert data["backend"]["arch"] in ("x64", "arm64") and data["commit"]
    assert ("LLVM vector width" in first) == bool(data["backend"]["vector_width"])
    assert [r["n_swarms"] for r in data["rows"]] == [2]
    assert [(r["n_swarms"], r["n_robots"], r["model"]) for r in data["growth"]] == [
        (1, 14, "kinematic"), (1, 14, "paper"), (1, 5, "kinematic"), (1, 5, "paper"),
        (1, 70, "kinematic"), (1, 70, "paper"), (1, 5, "kinematic"), (1, 5, "paper")]  # fmt: skip
    assert [r["full"] for r in data["growth"]] == [False] * 6 + [True] * 2
    assert data["growth"][-1]["duration"] == 600 and "| 1 | 5 | 10 m | 600 s | " in proc.stdout
    large = data["growth"][5]  # its memory: the field grid apart from the bytes per robot
    assert large["field_cells"] == 560 and large["field_grid_bytes"] >= 4 * 560**2
    assert large["bytes_per_robot"] > 0 and large["search"] == "grid"
    for text in ("**Large swarms", "| paper preset evals/s |", "| 1 | 70 | 22.4 m | "):
        assert text in proc.stdout
    assert [r["case"] for r in data["memory"]] == ["generation", "recorded_rollout",
                                                   "recording_chunk"]  # fmt: skip
    assert all(r["peak_above_init"] >= 0 and r["device_bytes"] > 0 for r in data["memory"])
    fm = data["fastmath"]  # one timing each way, each in its own process
    assert len(fm["on"]) == len(fm["off"]) == 1 and fm["ratio"] > 0
    assert 0 <= fm["max_fitness_difference"] < 1e-3  # the bits may differ, results do not
    assert "fast-math (kinematic, S = 2, N = 14): median" in proc.stdout
    # --controllers: only the rows named (each row is a cache-less compile in its own process)
    assert [r["controller"] for r in data["controllers"]] == ["original"]
    assert "| original | 18 | " in proc.stdout
    if "peers" in data:  # the peers extra is installed: one row of 2 swarms of 5
        assert [(r["n_swarms"], r["n_robots"]) for r in data["peers"]] == [(2, 5)]
        assert "| 2 | 5 | " in proc.stdout
    else:
        assert "peers: skipped (" in proc.stdout


def test_bench_bad_suite_is_a_usage_error():
    proc = cli("bench", "--suite", "nothing")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


@pytest.mark.parametrize(
    "args, message",
    [(["--growth-swarms", "0"], "--growth-swarms: expected integers >= 1"),
     (["--memory-swarms", "1"], "--memory-swarms: expected integers >= 2"),
     (["--growth-work", "0"], "--growth-work: expected a positive number"),
     (["--growth-large", "10x0"], "--growth-large: expected S, N >= 1, got '10x0'"),
     (["--growth-large", "10"], "--growth-large: expected SxN such as 100x14, got '10'"),
     (["--growth-full", "1x"], "--growth-full: expected SxN such as 100x14, got '1x'"),
     (["--versus-rounds", "0"], "--versus-rounds: expected integers >= 1")],
)  # fmt: skip
def test_bench_bad_sizes_are_one_line_errors(args, message):
    proc = cli("bench", *args)
    assert proc.returncode == 2 and proc.stderr.strip() == f"error: {message}"
