"""The benchmark suites at toy sizes: the main table, cost growth, memory and their formats."""

from __future__ import annotations

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.bench import growth as bench_growth
from taichi_swarm.bench import memory, models
from taichi_swarm.bench import speed as bench
from taichi_swarm.sim import neighbours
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
    assert bench_growth.reference_plan(10, 10_000) == (None, "needs ~119 GiB")  # the large row


def test_plan_periods_and_arena():
    assert bench_growth.plan_periods(1, 14) == 6000  # capped at the paper's 600 s
    assert bench_growth.plan_periods(10_000, 1000) == bench_growth.MIN_PERIODS
    assert 10 < bench_growth.plan_periods(10_000, 14) < 6000
    assert bench_growth.growth_arena(5) == bench_growth.growth_arena(14) == 10.0
    assert bench_growth.growth_arena(56) == 20.0
    # The large row: 10 periods (1 s), a 267 m arena, its field grid 6683^2 cells (170 MiB)
    assert bench_growth.LARGE == ((10, 10_000),)
    assert bench_growth.plan_periods(10, 10_000) == bench_growth.MIN_PERIODS
    assert bench_growth.growth_arena(10_000) == 267.3
    assert ts.SimConfig(arena_size=267.3).n_cells == 6683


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
                                   progress=lines.append, models=("kinematic",),
                                   large=(), full=())  # fmt: skip
    assert [(r.n_swarms, r.n_robots) for r in rows] == [(1, 14), (2, 14), (2, 5)]
    for r in rows:
        assert r.periods == bench_growth.MIN_PERIODS and r.repeats == 1
        assert r.ns_per_robot_substep == pytest.approx(1e9 / r.robot_substeps_per_s)
        assert r.ref_evals_per_s > 0 and r.ref_periods == 50
    table = lines[-1]
    assert "**Cost growth over S (N = 14)**" in table and "**Cost growth over N (S = 2" in table
    assert table.count("| 2 | 14 | 10 m | 1 s |") == 2  # in both tables
    assert "Large swarms" not in table and "cost " not in table and "Whole evaluations" not in table


def test_growth_times_both_models_and_a_large_row_with_its_memory(monkeypatch):
    monkeypatch.setattr(bench, "MIN_SECONDS", 0.0)
    lines = []
    rows = bench_growth.run_growth(s_series=(2,), n_series=(14,), n_swarms=2, work=1e3,
                                   progress=lines.append, large=((2, 70),),
                                   full=((1, 5), (1, 70)))  # fmt: skip
    assert [(r.n_swarms, r.n_robots, r.model, r.full) for r in rows] == [
        (2, 14, "kinematic", False), (2, 14, "paper", False), (2, 70, "kinematic", False),
        (2, 70, "paper", False), (1, 5, "kinematic", True), (1, 5, "paper", True),
        (1, 70, "kinematic", True), (1, 70, "paper", True)]  # fmt: skip
    kin, pre = rows[2:4]
    whole = rows[4:]  # whole evaluations: 600 s whatever the work, no reference
    assert all(r.periods == 6000 and r.duration == 600 for r in whole)
    assert all(r.ref_periods is None and r.ref_note == "not asked" for r in whole)
    assert kin.ref_periods and kin.ref_evals_per_s > 0 and kin.ratio > 0
    assert pre.ref_evals_per_s is None and pre.ref_note == "the reference runs the kinematic model"
    assert all(r.evals_per_s > 0 for r in rows) and kin.search == pre.search == "grid"
    # Memory: the field grid (and the switch grid's 1 x 1 placeholder) apart from the rest
    K, near = neighbours.grid_side(70), neighbours.MAX_NEAR + 1
    assert kin.field_cells == 560 and kin.field_grid_bytes == 4 * 560**2 + 4
    # cell_start (K^2 + 1), cell_items, robot_cell, near (MAX_NEAR + 1) int32 and ref vec2
    assert kin.neighbour_grid_bytes == 2 * 4 * (K * K + 1 + 70 * (1 + 1 + near + 2))
    assert kin.bytes_per_robot == (kin.neighbour_grid_bytes + kin.swarm_bytes) / 140
    assert 28 < kin.bytes_per_robot - kin.neighbour_grid_bytes / 140 < 200
    table = lines[-1]
    assert "| kinematic evals/s | paper preset evals/s |" in table
    assert "| cost paper preset / kinematic |" in table
    assert "**Large swarms" in table and table.count("| 2 | 70 | 22.4 m | 1 s |") == 1
    line = next(x for x in table.splitlines() if x.startswith("| 2 | 70 | 22.4 m | 1 s |"))
    assert line.count("|") == 13 and f"| {kin.evals_per_s / pre.evals_per_s:.2f}× |" in line
    assert f"| 2 | 70 | 22.4 m | {kin.bytes_per_robot:.0f} B |" in table  # the memory table
    assert "| 1.2 MiB | 560² |" in table and "14.4 MiB for the 22.4 m arena" in table
    # the whole evaluations' table: ns, against the series' rows of N = 14 and of its own N
    assert "**Whole evaluations (600 s each, from the spawn)**" in table
    assert "| paper preset / N = 14 | kinematic / the series' row |" in table
    line = next(x for x in table.splitlines() if x.startswith("| 1 | 70 | 22.4 m | 600 s |"))
    ns = whole[2].ns_per_robot_substep
    assert f"| {bench_growth.format_ns(ns)} |" in line and line.count("|") == 11
    assert f"| {ns / rows[0].ns_per_robot_substep:.2f}× |" in line  # the series' (2, 14)
    assert line.endswith("| - | - |")  # (2, 70) is a large row, not the series over N


def test_growth_plans_every_default_row_and_formats_the_large_one(monkeypatch):
    """The default plan, without simulating: each (S, N) of both series and LARGE, both models
    back to back, the reference asked on the first only; N = 10 000 is told apart in memory."""
    calls = []

    def fake(S, N, work, reference, model, full):
        calls.append((S, N, model[0], reference, full))
        cells = ts.SimConfig(arena_size=bench_growth.growth_arena(N)).n_cells
        ref, note = bench_growth.reference_plan(S, N) if reference else (None, "not asked")
        return bench_growth.GrowthRow(
            S,
            N,
            bench_growth.growth_arena(N),
            10,
            1.0,
            1,
            1.0,
            1.0,
            1.0,
            1.0,
            ref_note=note,
            model=model[0],
            field_cells=cells,
            field_grid_bytes=4 * cells**2,
            neighbour_grid_bytes=100 * S * N,
            swarm_bytes=40 * S * N,
            bytes_per_robot=140.0,
            full=full,
        )

    monkeypatch.setattr(bench_growth, "growth_case", fake)
    lines = []
    rows = bench_growth.run_growth(progress=lines.append)
    cases = [(10**k, 14) for k in range(5)] + [(100, 5), (100, 50), (100, 200), (100, 1000),
                                               (10, 10_000)]  # fmt: skip
    both = ("kinematic", "paper")
    assert calls == [(S, N, m, m == "kinematic", False) for S, N in cases for m in both] + [
        (S, N, m, False, True) for S, N in ((50, 200), (20, 1000)) for m in both
    ]  # whole evaluations
    assert len(rows) == 24 and rows[-1].model == "paper" and rows[-1].full
    table = lines[-1]
    assert "| 10 | 10000 | 267.3 m | 1 s | 1.00 | 1.00 | 1 | 1 | 1.00× | - | - |" in table
    assert "| 10 | 10000 | 267.3 m | 140 B | 100 B | 13.4 MiB | 170 MiB | 6683² |" in table
    assert "2 GiB for the 267.3 m arena" in table
    assert "S = 10, N = 10000: needs ~119 GiB" in table  # the reference's reason
    assert "| 20 | 1000 | 84.5 m | 1 s | 1 | 1 | 1.00× | 1.00× | 1.00× | 1.00× |" in table


def test_growth_leaves_out_a_case_that_does_not_fit(monkeypatch):
    monkeypatch.setattr(bench_growth.limits, "available_bytes", lambda: 2**20)
    lines = []
    rows = bench_growth.run_growth(s_series=(), n_series=(), n_swarms=1, progress=lines.append,
                                   large=((1, 5),), full=())  # fmt: skip
    assert rows == [] and lines[0].startswith("growth S=    1 N=    5: skipped (arena_size: ")
    assert lines[-1].startswith("Not run (no room in memory): S = 1, N = 5: arena_size: ")
    with pytest.raises(ValueError, match="models: expected some of kinematic, paper"):
        bench_growth.run_growth(models=("other",))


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
    lines = []
    rows = bench.run_bench([(2, 5)], duration=1.0, ref_duration=None, progress=lines.append,
                           presets={"paper": models.CALIBRATED}, preset_case=(3, 5))  # fmt: skip
    assert [(r.model, r.n_swarms) for r in rows] == [("kinematic", 2), ("kinematic", 3),
                                                      ("paper", 3), ("paper+noise", 3)]  # fmt: skip
    assert all(r.taichi_evals_per_s > 0 and r.ref_evals_per_s is None for r in rows[1:])
    table = lines[-1]
    assert "| model | S swarms |" in table and "| paper | 3 | 5 |" in table
    assert bench.noise_cost(rows, "paper") == (rows[2], rows[3])  # the cost of the sensor noise
    assert "| paper+noise | 3 | 5 |" in table and bench.noise_cost(rows, "other") is None
