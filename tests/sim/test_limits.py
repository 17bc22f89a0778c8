"""limits: the memory of field grids and arrays, checked before anything is allocated or
written (docs/model.md, "Limits")."""

from __future__ import annotations

import pytest

import taichi_swarm as ts
from taichi_swarm import cli
from taichi_swarm.config import FieldError, SimConfig
from taichi_swarm.sim import limits

GiB = 2**30


def test_a_grid_that_does_not_fit_names_the_arena_the_cell_size_and_the_gib():
    cfg = SimConfig(arena_size=3000.0)
    with pytest.raises(FieldError) as exc:
        limits.check_fits([(cfg, 100)], available=16 * GiB)
    assert exc.value.field == "arena_size"
    msg = exc.value.message
    for words in ("3000 m arena", "cell_size = 0.04 m", "75000 x 75000", "GiB to build",
                  "16.0 GiB available"):  # fmt: skip
        assert words in msg, (words, msg)
    assert "\n" not in msg


def test_arrays_that_do_not_fit_name_the_swarms():
    cfg = SimConfig(n_robots=10_000)
    with pytest.raises(FieldError, match=r"^n_robots: 100000 swarms of 10000 robots need"):
        limits.check_fits([(SimConfig(), 10), (cfg, 100_000)], available=16 * GiB)


def test_what_fits_passes_and_the_estimate_is_a_bound():
    cfg = SimConfig()  # the study's 10 m arena: a 250 x 250 grid
    limits.check_fits([(cfg, 1500)] * 3, available=GiB)
    # a 1500-swarm generation holds 1.8 MiB of Taichi arrays (README, "Memory")
    assert 1.8 * 2**20 < limits.simulator_bytes(cfg, 1500) < 16 * 2**20
    big = SimConfig(n_robots=1000)  # the neighbour grid's scratch: about 116 bytes per robot
    assert (
        limits.swarm_bytes(big) - limits.swarm_bytes(big.replace(neighbour_search="all_pairs"))
        >= 116 * 1000
    )


def test_the_estimate_counts_the_tiles_scratch():
    from taichi_swarm.sim import kernels_tiles, neighbours

    assert limits.TILE_TERMS == kernels_tiles.N_TERMS
    assert limits.NEAR_LIST == neighbours.MAX_NEAR + 1


def test_the_machine_has_memory():
    assert limits.available_bytes() is None or limits.available_bytes() > 0


def test_the_simulator_checks_before_it_allocates():
    with pytest.raises(FieldError, match=r"^arena_size: a 1e\+06 m arena"):
        ts.Simulator(SimConfig(arena_size=1e6), 1)


@pytest.mark.parametrize("arena", ["1e30", "1e6"])
def test_evolve_refuses_a_huge_arena_before_writing_anything(tmp_path, capsys, arena):
    out = tmp_path / "exp"
    argv = ["evolve", "--arena", arena, "--runs", "1", "--population", "4", "--generations", "1",
            "--duration", "1", "--out", str(out), "--quiet"]  # fmt: skip
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("error: arena_size: a ") and "GiB" in err[0], err
    assert not out.exists()
