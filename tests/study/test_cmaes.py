"""CMA-ES (study/optimisers/cmaes.py; docs/followups.md): pycma's draws pinned, runs independent,
restarts, chunked populations, replay-resume, and `evolve` with CMA-ES end to end, including a
SIGKILL and `--resume` that must equal the uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cma
import h5py
import numpy as np
import pytest

from taichi_swarm.sim.seeds import de_generator
from taichi_swarm.study import runlog
from taichi_swarm.study.evolve import aggregate
from taichi_swarm.study.fsio import PathError
from taichi_swarm.study.optimisers.cmaes import CMAES, CMAESConfig

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")


def sphere_fitness(x: np.ndarray) -> np.ndarray:
    """Maximised, optimum at x = 1 (inside the bounds, off the x0 box)."""
    return -((x - 1.0) ** 2).sum(-1)


def started(config: CMAESConfig, runs: int, genes: int, seed: int = 5) -> CMAES:
    opt = CMAES(config, runs, genes)
    opt.start([de_generator(seed, k) for k in range(runs)])
    return opt


def drive(opt: CMAES, generations: int) -> tuple[np.ndarray, np.ndarray]:
    """Ask/tell on the sphere; returns the asks (G, R, P, n) and fitness (G, R, P)."""
    xs, fs = [], []
    for _ in range(generations):
        x = opt.ask()
        f = sphere_fitness(x)
        opt.tell(x, f)
        xs.append(x)
        fs.append(f)
    return np.array(xs), np.array(fs)


def test_golden_first_asks():
    # run k: x0 = U(-1, 1) then pycma's seed from de_generator(5, k); pycma samples from it
    opt = started(CMAESConfig(population=4), 2, 3)
    x = opt.ask()
    assert x.shape == (2, 4, 3)
    assert [r.es.opts["seed"] for r in opt.runs] == [2020576744, 624120668]
    np.testing.assert_array_equal(
        x[0, 0], [0.18836856380597566, 1.1703630680179153, -1.2714589035931836]
    )
    np.testing.assert_array_equal(
        x[1, 3], [0.4243553698760109, -0.47773499780834505, 0.5697922515815401]
    )


def test_x0_seed_and_options_from_the_run_generator():
    c = CMAESConfig(population=6, sigma0=0.7)
    opt = started(c, 2, 4, seed=11)
    for k, run in enumerate(opt.runs):
        rng = de_generator(11, k)
        np.testing.assert_array_equal(run.es.x0, rng.uniform(-1, 1, 4))
        assert run.es.opts["seed"] == int(rng.integers(1, 2**31))
        assert run.es.popsize == 6 and run.es.sigma0 == 0.7
        assert isinstance(run.es.boundary_handler, cma.BoundTransform)


def test_a_batched_run_equals_a_lone_pycma_run_and_ignores_global_numpy():
    opt = started(CMAESConfig(population=5), 3, 4)
    xs = []
    for _ in range(8):
        x = opt.ask()
        np.random.random(7)  # the caller's use of NumPy's global RNG changes nothing
        opt.tell(x, sphere_fitness(x))
        xs.append(x)
    xs = np.array(xs)
    # a plain pycma run with run 2's x0 and seed, on NumPy's global RNG
    rng = de_generator(5, 2)
    x0, seed = rng.uniform(-1, 1, 4), int(rng.integers(1, 2**31))
    es = cma.CMAEvolutionStrategy(x0, 1.0, {"popsize": 5, "bounds": [-5, 5], "seed": seed,
                                            "verbose": -9, "verb_log": 0})  # fmt: skip
    for g in range(8):
        x = np.array(es.ask())
        np.testing.assert_array_equal(x, xs[g, 2])
        es.tell(list(x), list(-sphere_fitness(x)))
    assert not np.array_equal(xs[:, 0], xs[:, 1])


def test_asks_are_feasible_and_fitness_improves():
    c = CMAESConfig(population=8, sigma0=3.0)
    opt = started(c, 2, 3)
    xs, fs = drive(opt, 40)
    assert xs.min() >= -5 and xs.max() <= 5
    assert np.all(opt.best_fitness > -1e-3)
    best = fs.max(axis=2)  # (G, R)
    np.testing.assert_array_equal(opt.best_fitness, best.max(axis=0))
    g, k = np.unravel_index(np.argmax(fs[:, 0]), fs[:, 0].shape)
    np.testing.assert_array_equal(opt.best_genome[0], xs[g, 0, k])


def test_ask_twice_returns_the_same_and_tell_checks_candidates():
    opt = started(CMAESConfig(population=4), 1, 3)
    x = opt.ask()
    np.testing.assert_array_equal(opt.ask(), x)
    with pytest.raises(ValueError, match="candidates differ"):
        opt.tell(x + 1, sphere_fitness(x))
    with pytest.raises(ValueError, match="finite"):
        opt.tell(x, np.full((1, 4), np.nan))


def test_restarts_none_ignores_stop():
    opt = started(CMAESConfig(population=4), 1, 2)
    drive(opt, 150)
    assert opt.status(0)["restart"] == 0 and opt.runs[0].es.stop()


@pytest.mark.parametrize("restarts", ["none", "ipop", "bipop"])
def test_restarts_and_replay_then_continue_equals_uninterrupted(restarts):
    c = CMAESConfig(population=4, restarts=restarts)
    straight = started(c, 2, 2)
    xs, fs = drive(straight, 150)
    if restarts != "none":  # both runs stopped (tolfun) by generation ~80 and grew to 2 P
        for k in range(2):
            status = straight.status(k)
            assert status["restart"] == 1 and status["stops"] == [["tolfun"]], status
            assert status["popsize"] == 8 and status["regime"] == "large"
    # stop mid-way; with restarts one of the cuts lies inside a population of 2 P
    mid_iteration = False
    for cut in (120, 121):
        opt = started(c, 2, 2)
        opt.replay(xs[:cut], fs[:cut])
        mid_iteration |= any(run.told for run in opt.runs)
        rest_x, _ = drive(opt, 150 - cut)
        np.testing.assert_array_equal(rest_x, xs[cut:])
        assert opt.status(1) == straight.status(1)
        np.testing.assert_array_equal(opt.best_genome, straight.best_genome)
    assert mid_iteration == (restarts != "none")


def test_replay_of_other_candidates_names_file_and_generation():
    c = CMAESConfig(population=4)
    xs, fs = drive(started(c, 2, 3), 4)
    xs[2, 1, 0, 0] += 1e-12
    opt = started(c, 2, 3)
    with pytest.raises(PathError, match=r"run1\.h5: generation 2: replaying the log asks other"):
        opt.replay(xs, fs, paths=[Path("run0.h5"), Path("run1.h5")])


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("sigma0", 0.0, "optimiser.sigma0: expected a number > 0, got 0.0"),
        ("restarts", "lipop", "optimiser.restarts: expected one of none, ipop, bipop"),
        ("population", 1, "optimiser.population: expected an integer >= 2, got 1"),
        ("upper", -6.0, "optimiser.upper: expected a number > lower = -5.0"),
        ("popsize", 30, "optimiser: unknown key(s) popsize; accepted: generations"),
    ],
)
def test_bad_settings_one_line_naming_the_field(field, value, message):
    from taichi_swarm.study.experiment import ExperimentConfig

    with pytest.raises(ValueError) as info:
        ExperimentConfig.from_dict({"optimiser": {"name": "cmaes", field: value}})
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


# ---- evolve end to end: 1 arena x 2 runs x 6 candidates x 3 repetitions of 2 s, median of 3

TOML = """
name = "tiny_cmaes"
seed = 3
arenas = [10.0]
runs = 2
repetitions = 3
aggregate = "median"
retest_repetitions = 2
[sim]
duration = 2.0
n_robots = 6
[optimiser]
name = "cmaes"
population = 6
generations = 5
"""
FILES = ("arena10/run0.h5", "arena10/run1.h5")
GENERATIONS = 5


def args(tmp: Path, out: Path, generations: int, *extra: str) -> list[str]:
    (tmp / "cmaes.toml").write_text(TOML)
    return [sys.executable, "-m", "taichi_swarm.cli", "evolve", "--config", str(tmp / "cmaes.toml"),
            "--generations", str(generations), "--out", str(out), "--arch", ARCH, "--quiet",
            *extra]  # fmt: skip


def evolve(tmp: Path, out: Path, generations: int, *extra: str) -> None:
    proc = subprocess.run(args(tmp, out, generations, *extra), capture_output=True, text=True,
                          timeout=300, cwd=tmp)  # fmt: skip
    assert proc.returncode == 0, proc.stderr


def results(out: Path) -> dict:
    """Every non-timing dataset of the run files, and their content hashes."""
    got = {}
    for rel in FILES:
        d = runlog.read_run(out / rel)
        assert d["attrs"]["status"] == "complete" and d["generations"] == GENERATIONS
        got[rel] = runlog.content_hash(d)
        for name in d["row_datasets"]:
            if "seconds" not in name:
                got[(rel, name)] = d[name]
        got[(rel, "rng_state")] = d["rng_state"]
    return got


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=str(key))
        else:
            assert a[key] == b[key], key


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("cmaes_straight")
    evolve(tmp, tmp / "exp", GENERATIONS)
    return tmp / "exp"


def test_evolve_logs_the_median_and_what_the_optimiser_asked(straight):
    d = runlog.read_run(straight / FILES[1])
    assert d["attrs"]["optimiser"] == "cmaes" and d["attrs"]["aggregate"] == "median"
    assert "population" not in d and d["candidates"].shape == (GENERATIONS, 6, 18)
    np.testing.assert_array_equal(d["fitness"], np.median(d["candidate_fitness"], axis=2))
    np.testing.assert_array_equal(d["fitness"], aggregate(d["candidate_fitness"], "median"))
    # the logged asks are what a fresh CMA-ES told the logged fitness asks (replay)
    opt = CMAES(CMAESConfig(population=6, generations=GENERATIONS), 1, 18)
    opt.start([de_generator(3, 1)])
    opt.replay(d["candidates"][:, None], d["fitness"][:, None])
    best = np.maximum.accumulate(d["fitness"].max(axis=1))
    np.testing.assert_array_equal(d["best_fitness"], best)
    assert d["rng_state"][-1]["iteration"] == GENERATIONS


def test_sigkill_then_resume_equals_straight(straight, tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.Popen(args(tmp_path, out, GENERATIONS), cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    deadline = time.monotonic() + 240
    try:  # kill once a run holds 2 generations: mid-run, past the first commit
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                with h5py.File(out / FILES[0], "r", locking=False) as f:
                    if f.attrs["generations_complete"] >= 2:
                        break
            except (OSError, KeyError):
                pass
            time.sleep(0.01)
        killed = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        proc.kill()
    assert killed, "the run ended before the kill; the test proved nothing"
    evolve(tmp_path, out, GENERATIONS, "--resume")
    assert_same(results(out), results(straight))


def test_resume_refuses_a_log_whose_asks_differ(straight, tmp_path):
    import shutil

    from taichi_swarm.study.evolve import run_evolution
    from taichi_swarm.study.rundir import load_experiment

    out = tmp_path / "exp"
    shutil.copytree(straight, out)
    path = out / FILES[0]
    runlog.truncate(path, 3)
    with h5py.File(path, "a") as f:
        f["evolution/candidates"][1, 0, 0] += 1e-9
    runlog.reseal(path)
    with pytest.raises(PathError) as info:
        run_evolution(load_experiment(out), out, resume=True, show_progress=False)
    assert str(info.value).startswith(f"{path}: generation 1: replaying the log asks other")
    assert "\n" not in str(info.value)
    assert runlog.read_run(path)["generations"] == 3  # nothing was written
