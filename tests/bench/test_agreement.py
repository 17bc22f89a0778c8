"""CPU against CUDA on fixed seeds and genomes (taichi_swarm.bench.agreement).

The comparison runs when a CUDA device answers (probed once in a spawn subprocess), when the
suite itself runs on it (TAICHI_SWARM_TEST_ARCH=cuda) or when TAICHI_SWARM_TEST_GPU=1 demands
it (then a missing device fails instead of skipping); elsewhere it skips. The helpers it uses
are also run CPU against CPU on every machine, so that path is never dead code.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import ARCH

from taichi_swarm import backend
from taichi_swarm.bench import agreement as ag


@pytest.fixture(scope="session")
def cuda() -> str:
    forced = os.environ.get("TAICHI_SWARM_TEST_GPU") == "1" or ARCH == "cuda"
    if not forced and not backend.available("cuda"):
        pytest.skip("no CUDA device (TAICHI_SWARM_TEST_GPU=1 demands one)")
    return "cuda"


def test_cpu_and_cuda_agree(cuda, best_controllers):
    genome, w_hidden, _ = best_controllers[10.0]  # the study's 10 m controller: it aggregates
    jobs = ag.agreement_jobs(long_swarms=32, long_controller=(genome, w_hidden))
    info_cpu, on_cpu = ag.run_on("cpu", jobs)
    info_gpu, on_gpu = ag.run_on(cuda, jobs)
    assert info_cpu["arch"] in ("x64", "arm64") and info_gpu["arch"] == "cuda"
    r = ag.compare(on_cpu, on_gpu)
    print(ag.format_agreement(r | {"a": info_cpu, "b": info_gpu}))
    # Short rollouts: float32 on both, so only rounding differs (see the module docstring).
    assert r["short_periods"] == ag.SHORT_PERIODS and r["short_swarms"] == ag.SHORT_SWARMS
    assert r["max_position_diff"] <= ag.POS_ATOL, r
    assert r["max_heading_diff"] <= ag.HEAD_ATOL, r
    assert r["max_fitness_diff"] <= ag.FITNESS_ATOL, r
    # 600 s: chaotic, so the spawns' fitness must agree as a distribution.
    assert r["long_swarms"] >= 30
    assert abs(r["long_mean_diff"]) <= 2 * r["long_standard_error"], r


def test_agreement_helpers_cpu_against_cpu():
    jobs = ag.agreement_jobs(short_periods=5, short_swarms=3, long_swarms=3, long_duration=1.0)
    info, in_subprocess = ag.run_on("cpu", jobs)
    assert info["arch"] in ("x64", "arm64")
    assert in_subprocess[0]["positions"].shape == (3, 5, 14, 2)
    assert in_subprocess[0]["headings"].shape == (3, 5, 14)
    assert in_subprocess[1]["fitness"].shape == (3,)
    if ARCH != "cpu":
        pytest.skip("the in-process half needs the suite on the CPU backend")
    here = [ag.rollout_here(**job) for job in jobs]
    r = ag.compare(in_subprocess, here)
    assert r["short_agrees"] and r["long_agrees"]
    # the same backend is bit for bit the same, whatever the process
    assert r["max_position_diff"] == r["max_fitness_diff"] == r["long_max_diff"] == 0.0
    np.testing.assert_array_equal(in_subprocess[1]["fitness"], here[1]["fitness"])
    text = ag.format_agreement(r | {"a": info, "b": info, "long_duration": 1.0})
    assert "| 3 swarms x 5 periods: max position difference | 0 m |" in text
    assert "3 spawns x 1 s" in text and "DISAGREE" not in text
