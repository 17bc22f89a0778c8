"""MAP-Elites (study/optimisers/map_elites.py; docs/followups.md) on synthetic objectives and
descriptors: pyribs' draws pinned, runs independent, the archive logged, replay-resume, the
descriptors of the repetition closest to the median, and `run_evolution` with MAP-Elites on a
stand-in for `evaluate` (fitness and measures from the genomes and seeds, no simulation)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import TINY_MAP_ELITES as EXP
from helpers import me_descriptors as descriptors
from helpers import me_evaluate as fake_evaluate
from helpers import me_objective as objective

from taichi_swarm.sim.seeds import de_generator
from taichi_swarm.study import evolve as evolve_module
from taichi_swarm.study import runlog
from taichi_swarm.study.evolve import pick_descriptors, run_evolution
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.fsio import PathError
from taichi_swarm.study.optimisers.map_elites import MAPElites, MAPElitesConfig

SMALL = MAPElitesConfig(population=10, emitters=5, cells=(5, 5, 5))


def started(config=SMALL, runs=2, genes=4, seed=1, first=0) -> MAPElites:
    opt = MAPElites(config, runs, genes)
    opt.start([de_generator(seed, k) for k in range(first, first + runs)])
    return opt


def drive(opt: MAPElites, generations: int):
    xs, fs, ds = [], [], []
    for _ in range(generations):
        x = opt.ask()
        f, d = objective(x), descriptors(x)
        opt.tell(x, f, d)
        xs.append(x), fs.append(f), ds.append(d)
    return np.array(xs), np.array(fs), np.array(ds)


@pytest.fixture(scope="module")
def history():
    """30 iterations of 2 runs (pyribs' numba kernels compile once, here)."""
    opt = started()
    return opt, *drive(opt, 30)


def test_golden_first_asks():
    x = started().ask()
    assert x.shape == (2, 10, 4)
    np.testing.assert_array_equal(
        x[0, 0], [-2.0774118574135243, -0.4489489486453517, -1.229407485872936, 0.5172092298471205]
    )
    np.testing.assert_array_equal(
        x[1, 9], [0.3265376254514662, -1.2893540213877677, 2.6292778331090774, -1.3439947941062758]
    )


def test_pyribs_helpers_keep_their_machine_code_on_disk():
    """`start` lets numba cache pyribs' CMA-ES helpers (compiled anew in every process
    otherwise); a second call finds them set, and the draws stay the golden ones above."""
    from numba.core.caching import NullCache
    from ribs.emitters.opt import CMAEvolutionStrategy

    from taichi_swarm.study.optimisers.map_elites import cache_pyribs_numba

    started()
    helpers = [CMAEvolutionStrategy._transform_and_check_sol, CMAEvolutionStrategy._calc_cov_update]
    assert all(not isinstance(f._cache, NullCache) for f in helpers)
    assert cache_pyribs_numba() == 0


def test_pyribs_helpers_compile_as_before_where_numba_can_write_nowhere(monkeypatch):
    """With no folder numba may write (its locators all refuse), the helpers stay uncached and
    MAP-Elites starts and asks as before, without an error."""
    from numba.core import caching
    from ribs.emitters.opt import CMAEvolutionStrategy

    from taichi_swarm.study.optimisers.map_elites import cache_pyribs_numba

    helpers = [CMAEvolutionStrategy._transform_and_check_sol, CMAEvolutionStrategy._calc_cov_update]
    for f in helpers:
        monkeypatch.setattr(f, "_cache", caching.NullCache())
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl  # its name here, or before
    monkeypatch.setattr(impl, "_locator_classes", [])
    assert cache_pyribs_numba() == 0
    assert all(isinstance(f._cache, caching.NullCache) for f in helpers)
    assert started().ask().shape == (2, 10, 4)


def test_runs_are_independent_and_a_batched_run_equals_a_lone_one(history):
    _, xs, _, _ = history
    lone = started(runs=1, first=1)
    lone_xs, _, _ = drive(lone, 30)
    np.testing.assert_array_equal(lone_xs[:, 0], xs[:, 1])
    assert not np.array_equal(xs[:, 0], xs[:, 1])


def test_emitters_batch_bounds_and_archive_log(history):
    opt, xs, fs, ds = history
    assert xs.min() >= -5 and xs.max() <= 5
    assert [e.batch_size for e in opt.schedulers[0].emitters] == [2] * 5
    for k in range(2):
        row = opt.row(k)
        cells = row["archive_objective"]
        assert cells.shape == (125,)
        assert row["qd_score"] == pytest.approx(np.nansum(cells), rel=1e-12)
        assert row["coverage"] == np.isfinite(cells).mean() > 0.1
        assert opt.best_fitness[k] == np.nanmax(cells) == fs[:, k].max()
        np.testing.assert_array_equal(row["descriptors"], ds[-1, k])
        # an elite's cell is where its descriptors fall: C order over the 5 x 5 x 5 grid
        g, c = np.unravel_index(np.argmax(fs[:, k]), fs[:, k].shape)
        coords = np.minimum((ds[g, k, c] * 5).astype(int), 4)
        assert cells[np.ravel_multi_index(tuple(coords), (5, 5, 5))] == fs[g, k, c]
    assert opt.status(0)["generation"] == 30 and opt.status(0)["elites"] > 10


def test_replay_then_continue_equals_uninterrupted(history):
    straight, xs, fs, ds = history
    opt = started()
    opt.replay(xs[:17], fs[:17], ds[:17])
    rest, _, _ = drive(opt, 13)
    np.testing.assert_array_equal(rest, xs[17:])
    for k in range(2):
        np.testing.assert_array_equal(opt.archive_objective(k), straight.archive_objective(k))
        assert opt.status(k) == straight.status(k)


def test_replay_of_other_candidates_or_tells_is_refused(history):
    _, xs, fs, ds = history
    bad = xs[:5].copy()
    bad[3, 0, 2, 1] += 1e-9
    with pytest.raises(PathError, match="generation 3: replaying the log asks other"):
        started().replay(bad, fs[:5], ds[:5])
    opt = started()
    x = opt.ask()
    with pytest.raises(ValueError, match=r"descriptors must be finite of shape \(2, 10, 3\)"):
        opt.tell(x, objective(x), None)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("population", 12, "optimiser.population: expected an integer multiple of emitters = 5"),
        ("population", 10.0, "optimiser.population: expected an integer multiple of emitters"),
        ("cells", [10, 10], "optimiser.cells: expected 3 integers >= 1, one per descriptor"),
        ("ranges", [[0, 1], [1, 0], [0, 1]], "optimiser.ranges: expected 3 [low, high] pairs"),
        ("ranker", "best", "optimiser.ranker: expected one of 2imp, imp"),
        ("descriptors", ["alignment", "alignment"], "optimiser.descriptors: expected distinct"),
        (
            "descriptors",
            ["robot_field"],
            "optimiser.descriptors: expected distinct names from "
            "alignment, cohesion, separation, n_groups, movement, n_groups_final",
        ),
        ("sigma0", -1, "optimiser.sigma0: expected a number > 0"),
    ],
)
def test_bad_settings_one_line_naming_the_field(field, value, message):
    with pytest.raises(ValueError) as info:
        ExperimentConfig.from_dict({"optimiser": {"name": "map_elites", field: value}})
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_an_archive_too_large_for_memory_is_refused_up_front(tmp_path):
    """cells = [1000, 1000, 1000] failed with a NumPy _ArrayMemoryError traceback (268 GiB) once
    the optimiser started; now one line naming the field and the GiB, before anything is
    written, as for a population too large."""
    from helpers import cli

    from taichi_swarm.sim.limits import GiB, check_fits

    big = ExperimentConfig(arenas=(10.0,), runs=3, optimiser=MAPElitesConfig(
        cells=(1000, 1000, 1000)))  # fmt: skip
    ((field, size, what, _),) = big.optimiser_arrays(3)
    assert field == "optimiser.cells" and size == 3 * 10**9 * (8 * 24 + 5)
    assert what == ("3 MAP-Elites archives (one per run and arena) of 1000 x 1000 x 1000 = "
                    "1,000,000,000 cells of 18 genes")  # fmt: skip
    with pytest.raises(
        ValueError,
        match="^optimiser.cells: 3 MAP-Elites archives .* need about "
        "550 GiB, and this machine has 16.0 GiB available; use fewer cells$",
    ):
        check_fits(big.simulators(), available=16 * GiB, extra=big.optimiser_arrays(3))
    check_fits(EXP.simulators(), available=GiB, extra=EXP.optimiser_arrays(2))  # 10 x 10 x 10
    toml = tmp_path / "big.toml"
    toml.write_text('[optimiser]\nname = "map_elites"\ncells = [1000, 1000, 1000]\n')
    proc = cli("evolve", "--config", str(toml), "--out", str(tmp_path / "out"), "--quiet")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, lines
    assert lines[0].startswith("error: optimiser.cells: 12 MAP-Elites archives (one per run and "
                               "arena) of 1000 x 1000 x 1000 = 1,000,000,000 cells")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


def test_runs_map_elites_toml():
    exp = ExperimentConfig.from_toml("runs/map_elites.toml")
    assert exp.optimiser == MAPElitesConfig()  # the follow-up's settings are the defaults
    assert exp.n_genes == 36 and exp.aggregate == "median" and exp.repetitions == 3
    assert exp.sim_config(30.0).groups == (10, 10)


def test_descriptors_come_from_the_repetition_closest_to_the_median():
    fit = np.array([[[0.3, 0.1, 0.2], [0.5, 0.5, 0.4]]])  # (runs, P, R)
    measures = {"a": np.array([[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]]),
                "b": np.array([[[7.0, 8.0, 9.0], [1.5, 2.5, 3.5]]])}  # fmt: skip
    got = pick_descriptors(fit, measures, ("b", "a"))
    np.testing.assert_array_equal(got, [[[9.0, 3.0], [1.5, 4.0]]])


# ---- run_evolution with MAP-Elites, `evaluate` replaced by a deterministic stand-in


FILES = ("arena10/run0.h5", "arena10/run1.h5")


def logged(out) -> list[dict]:
    return [runlog.read_run(out / rel) for rel in FILES]


def test_evolve_logs_the_archive_and_resumes_by_replay(tmp_path, monkeypatch):
    monkeypatch.setattr(evolve_module, "evaluate", fake_evaluate)
    straight = run_evolution(EXP, tmp_path / "straight", show_progress=False)
    part = run_evolution(EXP.with_overrides(generations=2), tmp_path / "part", show_progress=False)
    run_evolution(EXP, part, resume=True, show_progress=False)
    for a, b in zip(logged(straight), logged(part), strict=True):
        assert runlog.content_hash(a) == runlog.content_hash(b)
        assert a["attrs"]["optimiser"] == "map_elites" and a["generations"] == 4
    d = logged(straight)[1]
    assert d["descriptors"].shape == (4, 10, 3) and d["archive_objective"].shape == (4, 64)
    np.testing.assert_array_equal(d["fitness"], np.median(d["candidate_fitness"], axis=2))
    np.testing.assert_array_equal(d["coverage"], np.isfinite(d["archive_objective"]).mean(1))
    np.testing.assert_array_equal(d["best_fitness"], np.nanmax(d["archive_objective"], axis=1))
    # the descriptors are the measures of the repetition closest to the median
    fit, meas = fake_evaluate(
        None, d["candidates"][1], None, d["seeds"][1], measures=("a", "c", "s")
    )
    np.testing.assert_array_equal(d["candidate_fitness"][1], fit)
    want = pick_descriptors(fit, meas, ("a", "c", "s"))
    np.testing.assert_array_equal(d["descriptors"][1], want)


def test_evolve_end_to_end_with_the_simulated_measures(tmp_path):
    """The real `evaluate` with measures: 2 runs x 3 iterations x 10 candidates x 3 spawns of
    2 s, 6 robots; resumed after 2 iterations it equals the uninterrupted run, and each
    candidate's descriptors are the measures of its repetition closest to the median."""
    from taichi_swarm.sim.evaluate import evaluate

    exp = ExperimentConfig(
        name="tiny_me_sim", seed=6, arenas=(10.0,), runs=2, repetitions=3, aggregate="median",
        sim={"duration": 2.0, "n_robots": 6},
        optimiser=MAPElitesConfig(population=10, generations=3, cells=(4, 4, 4)),
    )  # fmt: skip
    straight = run_evolution(exp, tmp_path / "straight", show_progress=False)
    part = run_evolution(exp.with_overrides(generations=2), tmp_path / "part", show_progress=False)
    run_evolution(exp, part, resume=True, show_progress=False)
    for a, b in zip(logged(straight), logged(part), strict=True):
        assert runlog.content_hash(a) == runlog.content_hash(b)
    d = logged(straight)[0]
    names = ("alignment", "cohesion", "separation")
    cfg = exp.sim_config(10.0)
    fit, meas = evaluate(cfg, d["candidates"][2], d["reservoir"], d["seeds"][2], reduce=None,
                         measures=names)  # fmt: skip
    np.testing.assert_array_equal(fit, d["candidate_fitness"][2])
    np.testing.assert_array_equal(d["descriptors"][2], pick_descriptors(fit, meas, names))
    assert 0 <= d["descriptors"].min() and d["descriptors"].max() <= 1
    assert d["coverage"][-1] > 0 and np.isfinite(d["archive_objective"][-1]).sum() > 1
