"""The benchmark suites at toy sizes: the main table, cost growth, memory and their formats."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.bench import growth as bench_growth
from taichi_swarm.bench import memory
from taichi_swarm.bench import speed as bench
from taichi_swarm.sim.simulator import Simulator


def test_number_formats_match_the_readme():
    assert bench.format_sci(5.1e6) == "5.1·10⁶"
    assert bench.format_sci(1.23e7) == "1.2·10⁷"
    assert bench.format_sci(3.2e-7) == "3.2·10⁻⁷"
    assert (bench.format_sci(128.4), bench.format_sci(0.5)) == ("128", "0.5")
    assert bench.format_sci(None) == "-"
    assert (bench.format_rate(63.04), bench.format_rate(0.3149), bench.format_rate(None)) == (
        "63.0",
        "0.315",
        "-",
    )
    assert bench.format_rate(5.998) == "6.00"
    assert (bench.format_ratio(97.2), bench.format_ratio(4.44), bench.format_ratio(None)) == (
        "97×",
        "4.4×",
        "-",
    )


def test_reference_plan_skips_what_does_not_fit():
    assert bench_growth.reference_plan(1, 14) == (50, "")
    periods, note = bench_growth.reference_plan(10_000, 14)  # ~1.2 s per period: 10 periods
    assert periods == 10 and note == ""
    periods, note = bench_growth.reference_plan(100, 1000)  # 1e8 pairs: ~12 GiB
    assert periods is None and "GiB" in note
    assert bench_growth.REF_BYTES_PER_PAIR * 100 * 1000**2 > bench_growth.REF_MEMORY_LIMIT


def test_plan_periods_and_arena():
    assert bench_growth.plan_periods(1, 14) == 6000  # capped at the paper's 600 s
    assert bench_growth.plan_periods(10_000, 1000) == bench_growth.MIN_PERIODS
    assert 10 < bench_growth.plan_periods(10_000, 14) < 6000
    assert bench_growth.growth_arena(5) == bench_growth.growth_arena(14) == 10.0
    assert bench_growth.growth_arena(56) == 20.0


def test_bench_case_and_table():
    row = bench.bench_case(2, 5, duration=1.0, ref_duration=0.2)
    assert row.taichi_evals_per_s > 0 and row.ref_evals_per_s > 0
    assert row.ratio == pytest.approx(row.taichi_evals_per_s / row.ref_evals_per_s)
    assert row.taichi_robot_substeps_per_s == pytest.approx(2 * 5 * 10 * 2 / row.taichi_seconds)
    env = bench.environment()
    table = bench.format_table([row], env)
    assert f"backend: {env['backend']['arch']} on " in table and f"commit {env['commit']}" in table
    assert table.splitlines()[-1].startswith("| 2 | 5 | ")


def test_growth_rows_share_the_common_case(monkeypatch):
    monkeypatch.setattr(bench, "MIN_SECONDS", 0.0)  # one timed run per row
    lines = []
    rows = bench_growth.run_growth(s_series=(1, 2), n_series=(5, 14), n_swarms=2, work=1e3,
                                   progress=lines.append)  # fmt: skip
    assert [(r.n_swarms, r.n_robots) for r in rows] == [(1, 14), (2, 14), (2, 5)]
    for r in rows:
        assert r.periods == bench_growth.MIN_PERIODS and r.repeats == 1
        assert r.ns_per_robot_substep == pytest.approx(1e9 / r.robot_substeps_per_s)
        assert r.ref_evals_per_s > 0 and r.ref_periods == 50
    table = lines[-1]
    assert "**Cost growth over S (N = 14)**" in table and "**Cost growth over N (S = 2" in table
    assert table.count("| 2 | 14 | 10 m | 1 s |") == 2  # in both tables


def test_search_used_resolves_auto():
    assert bench.search_used(Simulator(ts.SimConfig(n_robots=5, duration=1.0), 1)) == "all_pairs"
    grid = ts.SimConfig(n_robots=5, duration=1.0, neighbour_search="grid")
    assert bench.search_used(Simulator(grid, 1)) == "grid"


def test_environment_names_the_commit(monkeypatch):
    assert bench.environment()["commit"]
    monkeypatch.setenv("TAICHI_SWARM_COMMIT", "abc1234")
    assert bench.environment()["commit"] == "abc1234"


def test_device_bytes_count_the_record_buffers():
    S, N = 3, 14
    cfg = ts.SimConfig(n_robots=N, duration=1.0)
    sim = Simulator(cfg, S)
    base = memory.device_bytes(sim)
    params = S * (cfg.genome_size + cfg.layout.fixed_size) * 4  # W_out and the reservoir
    state = S * N * (8 + 4 + 8 + 8) + params + cfg.n_cells**2 * 4
    assert base >= state
    split = memory.device_split(sim)  # the field grid and its switch grid's 1 x 1 placeholder
    assert split["field grid"] == cfg.n_cells**2 * 4 + 4 and sum(split.values()) == base
    assert split["neighbour grid"] == 4 * 4 + 8  # placeholders: the grid is off at N = 14
    sim.reset(np.arange(S))
    sim.set_controllers(np.zeros((S, 18)), np.zeros((9, 9)))
    sim.run(steps=1, record=True)
    C = sim.chunk_length(True, 1)
    assert memory.device_bytes(sim) - base == S * C * 3 * 4 + S * C * N * 12


def test_memory_measurement_in_a_subprocess():
    row = memory.measure("recording_chunk", n_swarms=4, duration=2.0)
    assert 0 < row.rss_init <= row.rss_ready <= row.rss_peak
    assert row.periods == 20 and row.n_swarms == 4
    assert row.device_bytes >= 4 * 500 * 14 * 12
    assert row.host_output_bytes == 4 * 20 * (14 * 12 + 12)
    assert "| recording_chunk | 4 x 14 | 2 s |" in memory.format_memory([row])
    with pytest.raises(ValueError, match="memory case"):
        memory.measure("nothing")


def test_a_preset_is_timed_beside_the_kinematic_model():
    preset = {"wheel_efficiency": 0.6, "body_wheel_base": 0.095, "contact_friction": 0.8}
    lines = []
    rows = bench.run_bench([(2, 5)], duration=1.0, ref_duration=None, progress=lines.append,
                           presets={"paper": preset}, preset_case=(3, 5))  # fmt: skip
    assert [(r.model, r.n_swarms) for r in rows] == [("kinematic", 2), ("kinematic", 3),
                                                      ("paper", 3), ("paper+noise", 3)]  # fmt: skip
    assert all(r.taichi_evals_per_s > 0 and r.ref_evals_per_s is None for r in rows[1:])
    table = lines[-1]
    assert "| model | S swarms |" in table and "| paper | 3 | 5 |" in table
    assert bench.noise_cost(rows, "paper") == (rows[2], rows[3])  # the cost of the sensor noise
    assert "| paper+noise | 3 | 5 |" in table and bench.noise_cost(rows, "other") is None
