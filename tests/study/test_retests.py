"""Re-tests of docs/model.md §8 (retests.py, behaviour.py, stats.py, cli.py): cross-validation,
scalability and behaviour recordings of each arena's best controller on held-out spawns.

One tiny evolved experiment (arenas 10 and 30 m x 2 runs x 3 generations x 6 candidates x 2
repetitions of 20 s) is made once in-process; the re-tests run on it through the real command line
(subprocesses) and in-process, and every number they store is checked against an independent
recomputation: the run files read with h5py, the seeds from `SeedSequence` as in docs/model.md §6,
the fitness and traces from `Simulator`, the statistics from `scipy.stats.mannwhitneyu`.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import shutil
import subprocess
import warnings
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
import xarray as xr
from helpers import assert_versions, cli
from scipy.stats import mannwhitneyu

from taichi_swarm.sim.seeds import spawn
from taichi_swarm.sim.simulator import Simulator
from taichi_swarm.study import runlog, stats
from taichi_swarm.study.behaviour import record_behaviour
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.retests import run_retest
from taichi_swarm.study.rundir import best_controllers

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
REPO = Path(__file__).resolve().parents[2]
ARENAS = (10.0, 30.0)
RUNS = 2
SEED = 2022  # ExperimentConfig's default experiment seed
REPS, DURATION, BEH_REPS = 4, 20.0, 2
SIZES = (5, 14, 50)  # scalability's default swarm sizes
PURPOSE = {"evolution": 0, "crossval": 1, "scalability": 2, "behaviour": 3}
EXP = ExperimentConfig(
    name="tiny",
    arenas=ARENAS,
    runs=RUNS,
    repetitions=2,
    arch=ARCH,
    de=DEConfig(population=6, generations=3),
    sim={"duration": 20.0},
)


# Helpers -----------------------------------------------------------------------------------
def ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    assert "Traceback" not in proc.stderr
    return proc


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The CLI failed with exit 2 and exactly one `error: ...` line (warnings aside)."""
    assert proc.returncode == 2, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1, proc.stderr
    assert all(line.startswith(("error: ", "warning: ")) for line in lines), proc.stderr
    return errors[0]


def seed_of(purpose: int, *key: int, seed: int = SEED) -> int:
    """docs/model.md §6, written out independently of taichi_swarm.seeds."""
    ss = np.random.SeedSequence(seed, spawn_key=(purpose, *key))
    return int(ss.generate_state(1, np.uint64)[0])


def mm(length: float) -> int:
    return int(round(length * 1000))


def read_runs(exp_dir: Path) -> dict[tuple[float, int], dict]:
    """The run files as h5py gives them (not through the package's reader)."""
    out = {}
    for arena in ARENAS:
        for k in range(RUNS):
            with h5py.File(exp_dir / f"arena{arena:g}" / f"run{k}.h5", "r") as f:
                out[arena, k] = {
                    "best_fitness": f["evolution/best_fitness"][()],
                    "best_genome": f["evolution/best_genome"][()],
                    "seeds": f["evolution/seeds"][()],
                    "reservoir": f["controller/reservoir"][()],
                }
    return out


def best_run(runs: dict, arena: float) -> int:
    return max(range(RUNS), key=lambda k: runs[arena, k]["best_fitness"][-1])


def is_timing(name: str) -> bool:
    return "time" in name or "seconds" in name


def contents(path: Path) -> dict:
    """Every dataset (values, dtype, attached dimension names) and every group's attributes,
    timings left out (docs/model.md §10)."""
    out: dict = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dims = tuple(tuple(d.keys()) for d in obj.dims)
                out[name] = (obj[()], obj.dtype, dims)
            else:
                out[name + "/@"] = {k: v for k, v in obj.attrs.items() if not is_timing(k)}

        out["/@"] = {k: v for k, v in f.attrs.items() if not is_timing(k)}
        f.visititems(visit)
    return out


def assert_same_contents(a: Path, b: Path) -> None:
    ca, cb = contents(a), contents(b)
    assert sorted(ca) == sorted(cb)
    for name, va in ca.items():
        vb = cb[name]
        if name.endswith("@"):
            assert va.keys() == vb.keys(), name
            for k in va:
                assert np.array_equal(va[k], vb[k]), (name, k, va[k], vb[k])
        else:
            assert va[1] == vb[1] and va[2] == vb[2], name
            nan = va[1].kind == "f"
            assert np.array_equal(va[0], vb[0], equal_nan=nan), name


def copy_experiment(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.h5.tmp"))
    for extra in ("crossval.h5", "scalability.h5", "behaviour.h5"):
        (dst / extra).unlink(missing_ok=True)
    return dst


def config(kind: str, **flags) -> RetestConfig:
    """What the CLI builds for these flags (floats where argparse gives floats)."""
    return RetestConfig.load(kind, None, **flags)


# Fixtures ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("retests") / "tiny"
    run_evolution(EXP, out, show_progress=False)  # conftest already started this backend
    return out


@pytest.fixture(scope="module")
def runs(experiment) -> dict:
    return read_runs(experiment)


@pytest.fixture(scope="module")
def by_cli(experiment, tmp_path_factory) -> SimpleNamespace:
    """crossval, scalability and behaviour through the command line, into their own folder."""
    out = tmp_path_factory.mktemp("cli_out")
    common = ("--duration", str(DURATION), "--arch", ARCH)
    paths = {k: out / f"{k}.h5" for k in ("crossval", "scalability", "behaviour")}
    procs = {
        "crossval": cli("crossval", str(experiment), "--repetitions", str(REPS), *common,
                        "--out", str(paths["crossval"])),
        "scalability": cli("scalability", str(experiment), "--repetitions", str(REPS), *common,
                           "--out", str(paths["scalability"])),
        "behaviour": cli("behaviour", str(experiment), "--repetitions", str(BEH_REPS), *common,
                         "--out", str(paths["behaviour"])),
    }  # fmt: skip
    return SimpleNamespace(paths=paths, procs=procs)


@pytest.fixture(scope="module")
def files(by_cli) -> dict[str, Path]:
    for proc in by_cli.procs.values():
        ok(proc)
    return by_cli.paths


@pytest.fixture(scope="module")
def in_process(experiment, tmp_path_factory) -> dict[str, Path]:
    """The same three re-tests through run_retest / record_behaviour."""
    out = tmp_path_factory.mktemp("in_process")
    echo = [].append
    paths = {}
    for kind in ("crossval", "scalability"):
        rc = config(kind, repetitions=REPS, duration=DURATION)
        paths[kind] = run_retest(kind, experiment, rc, out=out / f"{kind}.h5", echo=echo)
    rc = config("behaviour", repetitions=BEH_REPS, duration=DURATION)
    paths["behaviour"] = record_behaviour(experiment, rc, out=out / "behaviour.h5", echo=echo)
    return paths


# The command line --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["crossval", "scalability", "behaviour"])
def test_cli_runs_and_prints_the_table(by_cli, kind):
    proc = ok(by_cli.procs[kind])
    assert f"written: {by_cli.paths[kind]}" in proc.stdout
    assert by_cli.paths[kind].is_file()
    assert not by_cli.paths[kind].with_name(f"{kind}.h5.tmp").exists()
    assert "| 10 m |" in proc.stdout and "| 30 m |" in proc.stdout
    if kind == "crossval":
        assert "10 m controller, 10 m vs 30 m: Mann-Whitney U p = " in proc.stdout
    if kind == "scalability":
        assert "| N=5 | N=14 | N=50 |" in proc.stdout
        assert "30 m controller, N=14 vs N=50: Mann-Whitney U p = " in proc.stdout


def test_cli_writes_nothing_into_the_experiment(experiment, files):
    found = {str(p.relative_to(experiment)) for p in experiment.rglob("*") if p.is_file()}
    assert found == {"experiment.json"} | {
        f"arena{a:g}/run{k}.h5" for a in ARENAS for k in range(RUNS)
    }


def test_default_output_is_in_runs_dir(experiment, tmp_path):
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    rc = config("crossval", repetitions=2, duration=5.0)
    path = run_retest("crossval", exp_dir, rc, echo=[].append)
    assert path == exp_dir / "crossval.h5" and path.is_file()
    path = record_behaviour(exp_dir, config("behaviour", repetitions=1, duration=2.0),
                            echo=[].append)  # fmt: skip
    assert path == exp_dir / "behaviour.h5" and path.is_file()
    assert not list(exp_dir.rglob("*.tmp"))


def test_a_kept_retest_says_when_its_run_files_changed(experiment, tmp_path):
    """A finished re-test records the content hash of every run file; kept, it names each run
    file that changed, was damaged or went missing since."""
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    rc = config("crossval", repetitions=2, duration=5.0)
    path = run_retest("crossval", exp_dir, rc, echo=[].append)
    with h5py.File(path, "r") as f:
        sources = json.loads(f.attrs["sources_json"])
    assert sorted(sources) == [f"arena{a:g}/run{k}.h5" for a in ARENAS for k in range(RUNS)]
    assert all(len(h) == 64 for h in sources.values())
    runlog.mark_complete(exp_dir / "arena10/run0.h5")  # a new end_time only: the same content
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # unchanged: nothing to say
        run_retest("crossval", exp_dir, rc, echo=[].append)
    longer = EXP.replace(de=DEConfig(population=EXP.de.population, generations=4))
    run_evolution(longer, exp_dir, resume=True, show_progress=False)  # one generation more
    (exp_dir / "arena30/run1.h5").write_bytes(b"corrupt")
    with pytest.warns(UserWarning) as caught:
        run_retest("crossval", exp_dir, rc, echo=[].append)
    said = sorted(str(w.message) for w in caught)
    assert said[0] == (f"crossval.h5: {exp_dir / 'arena10/run0.h5'} changed since crossval.h5 was "
                       "computed; --overwrite recomputes it")  # fmt: skip
    assert said[-1].startswith(f"crossval.h5: {exp_dir / 'arena30/run1.h5'} is damaged: not a "
                               "readable HDF5 run log")  # fmt: skip


# File layout (xarray, named dimensions) ----------------------------------------------------
def test_crossval_layout(files):
    with xr.open_dataset(files["crossval"], engine="h5netcdf") as ds:
        assert ds["fitness"].dims == ("controller_arena", "test_arena", "repetition")
        assert ds["fitness"].shape == (2, 2, REPS)
        assert ds["seeds"].dims == ("test_arena", "repetition")
        assert ds["seeds"].dtype == np.uint64
        assert ds["genome"].dims == ("controller_arena", "gene")
        assert ds["genome"].shape == (2, 18)
        assert ds["reservoir"].dims == ("controller_arena", "hidden", "input")
        assert ds["reservoir"].shape == (2, 9, 9)
        assert ds["run"].dims == ds["evolution_fitness"].dims == ("controller_arena",)
        np.testing.assert_array_equal(ds["controller_arena"].values, ARENAS)
        np.testing.assert_array_equal(ds["test_arena"].values, ARENAS)
        np.testing.assert_array_equal(ds["repetition"].values, np.arange(REPS))
        fit = ds["fitness"].values
    assert np.isfinite(fit).all() and (fit > 0).all() and (fit < 1).all()


def test_scalability_layout(files):
    with xr.open_dataset(files["scalability"], engine="h5netcdf") as ds:
        dims = ("controller_arena", "n_robots", "repetition")
        assert ds["fitness"].dims == dims and ds["fitness"].shape == (2, 3, REPS)
        assert ds["seeds"].dims == dims and ds["seeds"].dtype == np.uint64
        assert ds["final_positions"].dims == (*dims, "robot", "xy")
        assert ds["final_positions"].shape == (2, 3, REPS, max(SIZES), 2)
        assert ds["genome"].shape == (2, 18)
        assert ds["reservoir"].dims == ("controller_arena", "hidden", "input")
        np.testing.assert_array_equal(ds["controller_arena"].values, ARENAS)
        np.testing.assert_array_equal(ds["n_robots"].values, SIZES)
        assert np.isfinite(ds["fitness"].values).all()


def test_behaviour_layout(files):
    T = round(DURATION / 0.1)
    with h5py.File(files["behaviour"], "r") as f:
        assert sorted(f) == ["arena10", "arena30"]
    for arena in ARENAS:
        with xr.open_dataset(files["behaviour"], engine="h5netcdf", group=f"arena{arena:g}") as g:
            assert g["positions"].dims == ("repetition", "period", "robot", "xy")
            assert g["positions"].shape == (BEH_REPS, T, 14, 2)
            assert g["headings"].dims == ("repetition", "period", "robot")
            assert g["headings"].shape == (BEH_REPS, T, 14)
            for name in ("mean_field", "order", "collisions"):
                assert g[name].dims == ("repetition", "period"), name
                assert g[name].shape == (BEH_REPS, T), name
            assert g["collisions"].dtype == np.int32
            assert g["fitness"].dims == g["seeds"].dims == ("repetition",)
            assert g["genome"].dims == ("gene",) and g["genome"].shape == (18,)
            assert g["reservoir"].dims == ("hidden", "input")
            np.testing.assert_array_equal(g["period"].values, np.arange(T))
            assert "arena_size" not in g.attrs  # one record: sim_config_json
            sim = json.loads(g.attrs["sim_config_json"])
            assert sim["arena_size"] == arena and sim["duration"] == DURATION
            assert np.isfinite(g["positions"].values).all()
            order = g["order"].values
            assert ((order >= 0) & (order <= 1 + 1e-6)).all()


# Provenance --------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["crossval", "scalability", "behaviour"])
def test_provenance(files, kind):

    with h5py.File(files[kind], "r") as f:
        a = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    assert a["schema_version"] == 1
    assert a["kind"] == kind
    assert a["status"] == "complete"
    assert ExperimentConfig.from_json(a["experiment_json"]) == EXP
    reps = BEH_REPS if kind == "behaviour" else REPS
    stored = json.loads(a["retest_json"])
    assert stored["kind"] == kind and stored["repetitions"] == reps
    assert stored["duration"] == DURATION and stored["arenas"] is None and stored["seed"] is None
    assert RetestConfig(**stored) == config(kind, repetitions=reps, duration=DURATION)
    head = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert a["git_commit"] == (head or "unknown")
    assert a["git_dirty"] in (True, False)
    if ARCH == "cpu":
        assert a["backend_arch"] in ("x64", "arm64")
    else:
        assert a["backend_arch"] == ARCH or ARCH == "gpu"
    assert a["backend_device"]
    assert_versions(a)
    created = dt.datetime.fromisoformat(a["created_time"])
    assert created.utcoffset() == dt.timedelta(0)
    assert dt.timedelta(0) <= dt.datetime.now(dt.UTC) - created < dt.timedelta(minutes=30)
    if kind != "behaviour":
        assert isinstance(json.loads(a["statistics_json"]), list)


# The controllers re-tested -----------------------------------------------------------------
@pytest.mark.parametrize("kind", ["crossval", "scalability"])
def test_controllers_are_each_arenas_best_run(files, runs, kind):
    with h5py.File(files[kind], "r") as f:
        genome, res, run = f["genome"][()], f["reservoir"][()], f["run"][()]
        evo_fit = f["evolution_fitness"][()]
    for c, arena in enumerate(ARENAS):
        k = best_run(runs, arena)
        assert run[c] == k
        np.testing.assert_array_equal(genome[c], runs[arena, k]["best_genome"][-1])
        np.testing.assert_array_equal(res[c], runs[arena, k]["reservoir"])
        assert evo_fit[c] == runs[arena, k]["best_fitness"][-1]


def test_behaviour_controllers_are_each_arenas_best_run(files, runs):
    with h5py.File(files["behaviour"], "r") as f:
        for arena in ARENAS:
            g, k = f[f"arena{arena:g}"], best_run(runs, arena)
            assert g.attrs["run"] == k
            assert g.attrs["evolution_fitness"] == runs[arena, k]["best_fitness"][-1]
            np.testing.assert_array_equal(g["genome"][()], runs[arena, k]["best_genome"][-1])
            np.testing.assert_array_equal(g["reservoir"][()], runs[arena, k]["reservoir"])


def test_best_run_follows_the_highest_final_best_fitness(experiment, runs, tmp_path):
    """Make the other run of each arena the best one (its final best-so-far fitness raised):
    the re-test must switch to that run's genome and reservoir."""
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    want = {}
    for arena in ARENAS:
        k = 1 - best_run(runs, arena)
        path = exp_dir / f"arena{arena:g}" / f"run{k}.h5"
        with h5py.File(path, "a") as f:
            f["evolution/best_fitness"][-1] = 0.99
        runlog.reseal(path)  # changed on purpose: its checksums follow
        want[arena] = k
    exp, best = best_controllers(exp_dir)
    assert exp == EXP
    assert sorted(best) == list(ARENAS)
    for arena, k in want.items():
        assert best[arena].run == k and best[arena].fitness == 0.99
        np.testing.assert_array_equal(best[arena].genome, runs[arena, k]["best_genome"][-1])
        np.testing.assert_array_equal(best[arena].reservoir, runs[arena, k]["reservoir"])
    assert not np.array_equal(best[10.0].reservoir, runs[10.0, 1 - want[10.0]]["reservoir"])
    path = run_retest("crossval", exp_dir, config("crossval", repetitions=2, duration=5.0),
                      echo=[].append)  # fmt: skip
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["run"][()], [want[a] for a in ARENAS])
        for c, arena in enumerate(ARENAS):
            np.testing.assert_array_equal(f["reservoir"][c], runs[arena, want[arena]]["reservoir"])


# Held-out seeds ----------------------------------------------------------------------------
def stored_seeds(files) -> dict[str, np.ndarray]:
    out = {}
    for kind in ("crossval", "scalability"):
        with h5py.File(files[kind], "r") as f:
            out[kind] = f["seeds"][()]
    with h5py.File(files["behaviour"], "r") as f:
        out["behaviour"] = np.stack([f[f"arena{a:g}/seeds"][()] for a in ARENAS])
    return out


def test_held_out_seeds_follow_the_spec(files):
    got = stored_seeds(files)
    want_cv = [[seed_of(1, 0, 0, mm(a), r) for r in range(REPS)] for a in ARENAS]
    np.testing.assert_array_equal(got["crossval"], np.array(want_cv, dtype=np.uint64))
    want_sc = [[[seed_of(2, 0, mm(a), n, r) for r in range(REPS)] for n in SIZES] for a in ARENAS]
    np.testing.assert_array_equal(got["scalability"], np.array(want_sc, dtype=np.uint64))
    want_bh = [[seed_of(3, 0, mm(a), 0, r) for r in range(BEH_REPS)] for a in ARENAS]
    np.testing.assert_array_equal(got["behaviour"], np.array(want_bh, dtype=np.uint64))
    for kind, s in got.items():
        assert s.dtype == np.uint64, kind
        assert len(np.unique(s)) == s.size, kind


def test_held_out_seeds_are_disjoint_from_evolution(files, runs):
    evolution = np.concatenate([d["seeds"].ravel() for d in runs.values()])
    assert len(evolution) == len(ARENAS) * RUNS * 3 * 6 * 2
    held_out = stored_seeds(files)
    for kind, s in held_out.items():
        assert not set(s.ravel().tolist()) & set(evolution.tolist()), kind
    everything = np.concatenate([s.ravel() for s in held_out.values()])
    assert len(np.unique(everything)) == everything.size  # the purposes do not share spawns


def test_held_out_seeds_are_deterministic_and_follow_seed_flag(experiment, files, tmp_path):
    path = run_retest("crossval", experiment, config("crossval", repetitions=REPS, seed=5,
                      duration=2.0), out=tmp_path / "cv.h5", echo=[].append)  # fmt: skip
    with h5py.File(path, "r") as f:
        seeds = f["seeds"][()]
    want = [[seed_of(1, 0, 0, mm(a), r, seed=5) for r in range(REPS)] for a in ARENAS]
    np.testing.assert_array_equal(seeds, np.array(want, dtype=np.uint64))
    assert not set(seeds.ravel().tolist()) & set(stored_seeds(files)["crossval"].ravel().tolist())


# Results recomputed independently ----------------------------------------------------------
def direct_run(cfg, genome, reservoir, seeds, **kw):
    sim = Simulator(cfg, len(seeds))
    sim.reset(np.asarray(seeds, dtype=np.uint64))
    sim.set_controllers(np.repeat(np.asarray(genome)[None], len(seeds), axis=0), reservoir)
    return sim, sim.run(**kw)


def test_crossval_fitness_equals_direct_simulation(files):
    with h5py.File(files["crossval"], "r") as f:
        fit, seeds, genome, res = (f[k][()] for k in ("fitness", "seeds", "genome", "reservoir"))
    for c in range(len(ARENAS)):
        for t, arena in enumerate(ARENAS):
            cfg = EXP.sim_config(arena).replace(duration=DURATION)
            _, out = direct_run(cfg, genome[c], res[c], seeds[t])
            np.testing.assert_array_equal(fit[c, t], out.fitness, err_msg=f"{c} in {arena}")


@pytest.mark.parametrize("kind", ["crossval", "scalability"])
def test_duration_flag_is_used(experiment, tmp_path, kind):
    """A re-test shorter than the experiment's 20 s evaluations simulates that duration."""
    extra = {"sizes": (14,)} if kind == "scalability" else {}
    rc = config(kind, repetitions=2, duration=6.0, arenas=(30.0,), **extra)
    path = run_retest(kind, experiment, rc, out=tmp_path / "r.h5", echo=[].append)
    with h5py.File(path, "r") as f:
        fit, seeds = f["fitness"][()], f["seeds"][()]
        genome, res = f["genome"][()], f["reservoir"][()]
        assert json.loads(f.attrs["retest_json"])["duration"] == 6.0
    c = -1  # the 30 m controller: last in both tables
    seeds = seeds[0] if kind == "crossval" else seeds[c, 0]
    for duration, same in ((6.0, True), (DURATION, False)):
        cfg = EXP.sim_config(30.0).replace(duration=duration)
        _, out = direct_run(cfg, genome[c], res[c], seeds)
        assert np.array_equal(fit[c, 0], out.fitness) == same, duration


@pytest.mark.parametrize("kind", ["crossval", "scalability"])
def test_spawn_box_rule_flag_is_used(experiment, tmp_path, kind):
    """A re-test's spawn box replaces the experiment's (e.g. "scaled" where L/10 is too small
    for the swarm); the file records it, and the default records nothing new. (The boxes
    differ where L/10 is not 3 sqrt(N / 14) m: 45 m for crossval, N = 5 for scalability.)"""
    arena, extra = (45.0, {}) if kind == "crossval" else (30.0, {"sizes": (5,)})
    rc = config(kind, repetitions=2, duration=2.0, arenas=(arena,),
                spawn_box_rule="arena_tenth", **extra)  # fmt: skip
    assert rc.sim_config(EXP, arena) == EXP.sim_config(arena).replace(
        duration=2.0, spawn_box_rule="arena_tenth")  # fmt: skip
    assert "spawn_box_rule" not in config(kind).to_dict()
    path = run_retest(kind, experiment, rc, out=tmp_path / "r.h5", echo=[].append)
    with h5py.File(path, "r") as f:
        fit, seeds = f["fitness"][()], f["seeds"][()]
        genome, res = f["genome"][()], f["reservoir"][()]
        assert json.loads(f.attrs["retest_json"])["spawn_box_rule"] == "arena_tenth"
    c = -1  # the 30 m controller: last in both tables
    seeds = seeds[0] if kind == "crossval" else seeds[c, 0]
    base = EXP.sim_config(arena).replace(duration=2.0, **({"n_robots": 5} if extra else {}))
    for rule, same in (("arena_tenth", True), ("scaled", False)):
        _, out = direct_run(base.replace(spawn_box_rule=rule), genome[c], res[c], seeds)
        assert np.array_equal(fit[c, 0], out.fitness) == same, rule


def test_scalability_really_changes_n(files):
    with h5py.File(files["scalability"], "r") as f:
        final = f["final_positions"][()]
        assert f["final_positions"].dtype == np.float32
    for c in range(len(ARENAS)):
        for n, N in enumerate(SIZES):
            for r in range(REPS):
                robots = ~np.isnan(final[c, n, r]).any(axis=1)
                assert robots.sum() == N, (c, N, r)
                assert robots[:N].all() and not np.isnan(final[c, n, r, :N]).any()
                assert np.isnan(final[c, n, r, N:]).all()


def test_scalability_spawn_box_scales_with_n(files):
    """Re-spawn from the stored seeds: every robot lies in a box of side 3 sqrt(N / 14) about
    the centre drawn first from the seed (docs/model.md §6), and the box is filled to its edge."""
    with h5py.File(files["scalability"], "r") as f:
        seeds = f["seeds"][()]
    for c, arena in enumerate(ARENAS):
        for n, N in enumerate(SIZES):
            cfg = EXP.sim_config(arena).replace(n_robots=N)
            w = 3.0 * math.sqrt(N / 14)
            assert math.isclose(cfg.spawn_box_side, w)
            pos, _ = spawn(cfg, seeds[c, n])
            assert pos.shape == (REPS, N, 2)
            reach = []
            for r, s in enumerate(seeds[c, n]):
                alpha = np.random.default_rng(int(s)).uniform(0, 2 * np.pi)
                centre = arena / 2 + 0.4 * arena * np.array([np.sin(alpha), np.cos(alpha)])
                off = np.abs(pos[r] - centre)
                assert (off <= w / 2 + 1e-12).all(), (arena, N, r)
                reach.append(off.max())
            assert max(reach) > 0.9 * w / 2, (arena, N)  # not a smaller box either


def test_scalability_equals_direct_simulation(files):
    with h5py.File(files["scalability"], "r") as f:
        fit, seeds, final = f["fitness"][()], f["seeds"][()], f["final_positions"][()]
        genome, res = f["genome"][()], f["reservoir"][()]
    for c, arena in enumerate(ARENAS):
        for n, N in enumerate(SIZES):
            cfg = EXP.sim_config(arena).replace(n_robots=N, duration=DURATION)
            sim, out = direct_run(cfg, genome[c], res[c], seeds[c, n])
            np.testing.assert_array_equal(fit[c, n], out.fitness, err_msg=f"{arena} N={N}")
            np.testing.assert_array_equal(final[c, n, :, :N], sim.get_state()[0])


def test_behaviour_traces_equal_simulator_run(files):
    T = round(DURATION / 0.1)
    with h5py.File(files["behaviour"], "r") as f:
        for arena in ARENAS:
            g = f[f"arena{arena:g}"]
            cfg = EXP.sim_config(arena).replace(duration=DURATION)
            _, out = direct_run(cfg, g["genome"][()], g["reservoir"][()], g["seeds"][()],
                                traces=True, record=True)  # fmt: skip
            assert out.positions.shape == (BEH_REPS, T, 14, 2)
            for name in ("positions", "headings", "mean_field", "order", "collisions"):
                assert g[name].dtype == getattr(out, name).dtype, name
                np.testing.assert_array_equal(g[name][()], getattr(out, name), err_msg=name)
            fit = g["fitness"][()]
            np.testing.assert_allclose(fit, out.fitness, rtol=0, atol=1e-12)
            np.testing.assert_allclose(fit, g["mean_field"][()].astype(float).mean(axis=1),
                                       rtol=0, atol=1e-6)  # fmt: skip


# Determinism, and keeping a finished result ------------------------------------------------
@pytest.mark.parametrize("kind", ["crossval", "scalability", "behaviour"])
def test_cli_and_in_process_give_identical_files(files, in_process, kind):
    assert_same_contents(files[kind], in_process[kind])


def test_repeat_keeps_the_file_then_overwrite_recomputes_identically(experiment, tmp_path):
    path = tmp_path / "cv.h5"
    args = ("crossval", str(experiment), "--repetitions", "3", "--duration", "10", "--arch",
            ARCH, "--out", str(path))  # fmt: skip
    first = ok(cli(*args))
    assert f"written: {path}" in first.stdout
    saved = tmp_path / "first.h5"
    shutil.copy2(path, saved)
    data, mtime = path.read_bytes(), path.stat().st_mtime_ns
    again = ok(cli(*args))
    assert "kept" in again.stdout and str(path) in again.stdout
    assert "written:" not in again.stdout
    assert "| 10 m |" in again.stdout  # the kept table is shown
    assert path.read_bytes() == data and path.stat().st_mtime_ns == mtime
    ok(cli(*args, "--overwrite"))
    assert_same_contents(saved, path)
    with h5py.File(path, "r") as f:
        assert f["fitness"].shape == (2, 2, 3)


@pytest.mark.parametrize("kind", ["scalability", "behaviour"])
def test_in_process_repeat_keeps_then_overwrites_identically(experiment, tmp_path, kind):
    extra = {} if kind == "behaviour" else {"sizes": (3, 7)}
    rc = config(kind, repetitions=2, duration=3.0, **extra)

    def fn(*args, **kw):
        if kind == "behaviour":
            return record_behaviour(*args, **kw)
        return run_retest(kind, *args, **kw)

    path = tmp_path / f"{kind}.h5"
    fn(experiment, rc, out=path, echo=[].append)
    saved = tmp_path / "first.h5"
    shutil.copy2(path, saved)
    data, mtime = path.read_bytes(), path.stat().st_mtime_ns
    said = []
    fn(experiment, rc, out=path, echo=said.append)
    assert said and said[0].startswith("kept") and str(path) in said[0]
    assert path.read_bytes() == data and path.stat().st_mtime_ns == mtime
    fn(experiment, rc, out=path, overwrite=True, echo=[].append)
    assert_same_contents(saved, path)


# Arena selection ---------------------------------------------------------------------------
def test_crossval_arena_flag_restricts_test_arenas(experiment, files, tmp_path):
    path = run_retest("crossval", experiment, config("crossval", repetitions=REPS,
                      duration=DURATION, arenas=(30.0,)), out=tmp_path / "cv.h5",
                      echo=[].append)  # fmt: skip
    with xr.open_dataset(path, engine="h5netcdf") as ds, h5py.File(files["crossval"]) as full:
        np.testing.assert_array_equal(ds["test_arena"].values, [30.0])
        np.testing.assert_array_equal(ds["controller_arena"].values, ARENAS)
        assert ds["fitness"].shape == (2, 1, REPS)
        # the spawns belong to the test arena: the same numbers as in the full table
        np.testing.assert_array_equal(ds["fitness"].values, full["fitness"][:, 1:2])
        np.testing.assert_array_equal(ds["seeds"].values, full["seeds"][1:2])


def test_scalability_arena_flag_and_config_through_cli(experiment, files, tmp_path):
    toml = tmp_path / "retest.toml"
    toml.write_text("[scalability]\nrepetitions = 3\nsizes = [5, 14]\n")
    path = tmp_path / "sc.h5"
    ok(
        cli(
            "scalability",
            str(experiment),
            "--config",
            str(toml),
            "--repetitions",
            "2",
            "--arena",
            "30",
            "--duration",
            str(DURATION),
            "--arch",
            ARCH,
            "--out",
            str(path),
        )
    )
    with xr.open_dataset(path, engine="h5netcdf") as ds, h5py.File(files["scalability"]) as full:
        np.testing.assert_array_equal(ds["controller_arena"].values, [30.0])
        np.testing.assert_array_equal(ds["n_robots"].values, [5, 14])
        assert ds["fitness"].shape == (1, 2, 2)  # --repetitions beats the file's 3
        np.testing.assert_array_equal(ds["fitness"].values, full["fitness"][1:, :2, :2])
        np.testing.assert_array_equal(ds["seeds"].values, full["seeds"][1:, :2, :2])
        assert json.loads(ds.attrs["retest_json"])["arenas"] == [30.0]


def test_behaviour_arena_flag_and_duration(experiment, files, tmp_path):
    rc = config("behaviour", repetitions=BEH_REPS, duration=DURATION, arenas=(30.0,))
    path = record_behaviour(experiment, rc, out=tmp_path / "b.h5", echo=[].append)
    with h5py.File(path, "r") as f, h5py.File(files["behaviour"], "r") as full:
        assert list(f) == ["arena30"]
        for name in ("positions", "headings", "mean_field", "order", "collisions", "fitness"):
            np.testing.assert_array_equal(f["arena30"][name][()], full["arena30"][name][()])
    rc = config("behaviour", repetitions=1, duration=7.5, arenas=(10.0,))
    path = record_behaviour(experiment, rc, out=tmp_path / "short.h5", echo=[].append)
    with h5py.File(path, "r") as f:
        assert list(f) == ["arena10"]
        assert f["arena10/positions"].shape == (1, 75, 14, 2)
        assert json.loads(f["arena10"].attrs["sim_config_json"])["duration"] == 7.5


def test_behaviour_measures(experiment, files, tmp_path):
    """measures = true: the measure traces and robot_field beside the usual datasets, equal to
    Simulator.run's; the rest of the file as without them."""
    toml = tmp_path / "m.toml"
    toml.write_text("[behaviour]\nmeasures = true\n")
    rc = RetestConfig.load("behaviour", toml, repetitions=BEH_REPS, duration=DURATION,
                           arenas=(10.0,))  # fmt: skip
    echo = []
    path = record_behaviour(experiment, rc, out=tmp_path / "b.h5", echo=echo.append)
    assert "behaviour measures" in "\n".join(echo)
    with h5py.File(path, "r") as f, h5py.File(files["behaviour"], "r") as full:
        g = f["arena10"]
        for name in ("positions", "headings", "mean_field", "order", "collisions", "fitness"):
            np.testing.assert_array_equal(g[name][()], full["arena10"][name][()])
        cfg = EXP.sim_config(10.0).replace(duration=DURATION)
        _, out = direct_run(cfg, g["genome"][()], g["reservoir"][()], g["seeds"][()],
                            traces=True, measures=True)  # fmt: skip
        for name in ("alignment", "cohesion", "separation", "n_groups", "movement"):
            assert g[name].shape == (BEH_REPS, round(DURATION / 0.1)), name
            np.testing.assert_array_equal(g[name][()], out.measure_traces[name], err_msg=name)
        assert g["robot_field"].shape == (BEH_REPS, 14)
        np.testing.assert_allclose(g["robot_field"][()], out.measures["robot_field"], atol=1e-6)
        assert "alignment" not in full["arena10"]
    with pytest.raises(ValueError, match="crossval.measures"):
        RetestConfig.load("crossval", None, measures=True)


@pytest.mark.parametrize("kind", ["scalability", "behaviour"])
def test_arena_without_a_controller_is_an_error(experiment, tmp_path, kind):
    proc = cli(kind, str(experiment), "--arena", "45", "--repetitions", "1", "--duration", "1",
               "--arch", ARCH, "--out", str(tmp_path / "x.h5"))  # fmt: skip
    line = one_line_error(proc)
    assert "--arena" in line and "45" in line
    assert not (tmp_path / "x.h5").exists()


# Statistics --------------------------------------------------------------------------------
SAMPLES = [
    ([0.1, 0.5, 0.3, 0.9, 0.7], [0.2, 0.4, 0.6, 0.8, 1.0, 1.2]),
    ([1, 2, 2, 3, 5], [2, 3, 3, 4, 6, 7]),  # ties
    (np.linspace(0, 1, 30), np.linspace(0.3, 1.3, 30)),  # large enough for the normal method
    ([3.0], [1.0, 2.0]),
]


@pytest.mark.parametrize("a, b", SAMPLES)
def test_mann_whitney_matches_scipy(a, b):
    t = stats.mann_whitney(a, b)
    ref = mannwhitneyu(a, b, alternative="two-sided")
    assert t["U"] == pytest.approx(float(ref.statistic), abs=1e-12)
    assert t["p_value"] == pytest.approx(float(ref.pvalue), rel=1e-12, abs=1e-15)
    assert t["rank_biserial"] == pytest.approx(2 * float(ref.statistic) / (len(a) * len(b)) - 1)
    swapped = stats.mann_whitney(b, a)
    assert swapped["U"] + t["U"] == pytest.approx(len(a) * len(b))
    assert swapped["rank_biserial"] == pytest.approx(-t["rank_biserial"])
    assert swapped["p_value"] == pytest.approx(t["p_value"])


@pytest.mark.parametrize(
    "a, b, u, r",
    [
        ([1, 2, 3], [4, 5, 6], 0.0, -1.0),
        ([4, 5, 6], [1, 2, 3], 9.0, 1.0),
        ([1, 4], [2, 3], 2.0, 0.0),
        ([1, 2, 2], [2, 3], 1.0, -2 / 3),  # a tie counts one half: 0 + 0.5 + 0.5
        ([2, 5, 5], [1, 5], 4.0, 1 / 3),  # (1 + 0) + (1 + 0.5) + (1 + 0.5)
    ],
)
def test_rank_biserial_by_hand(a, b, u, r):
    t = stats.mann_whitney(a, b)
    assert t["U"] == pytest.approx(u)
    assert t["rank_biserial"] == pytest.approx(r)
    assert 0 <= t["p_value"] <= 1


def test_mann_whitney_exact_p_by_hand():
    # all 20 splits of 6 ranks into 3 + 3 are equally likely; 2 are as extreme as this one
    assert stats.mann_whitney([1, 2, 3], [4, 5, 6])["p_value"] == pytest.approx(0.1)


def test_mann_whitney_needs_both_samples():
    with pytest.raises(ValueError, match="mann_whitney"):
        stats.mann_whitney([], [1.0, 2.0])


def test_describe():
    d = stats.describe([1.0, 2.0, 3.0, 4.0])
    assert d["mean"] == 2.5 and d["sd"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    assert stats.describe([3.0]) == {"mean": 3.0, "sd": 0.0}


def expected_statistics(kind: str, fit: np.ndarray, axis: np.ndarray) -> list[dict]:
    rows = []
    for c, arena in enumerate(ARENAS):
        own = arena if kind == "crossval" else 14
        i = list(axis).index(own)
        for j, other in enumerate(axis):
            if j == i:
                continue
            ref = mannwhitneyu(fit[c, i], fit[c, j], alternative="two-sided")
            u = float(ref.statistic)
            rows.append({"controller_arena": arena, "own": own, "other": other.item(),
                         "U": u, "p_value": float(ref.pvalue),
                         "rank_biserial": 2 * u / (fit.shape[-1] ** 2) - 1})  # fmt: skip
    return rows


@pytest.mark.parametrize("kind", ["crossval", "scalability"])
def test_stored_statistics_match_the_stored_fitness(files, kind):
    axis_name = "test_arena" if kind == "crossval" else "n_robots"
    with h5py.File(files[kind], "r") as f:
        got = json.loads(f.attrs["statistics_json"])
        want = expected_statistics(kind, f["fitness"][()], f[axis_name][()])
    assert len(got) == (2 if kind == "crossval" else 4)
    key = lambda row: (row["controller_arena"], row["own"], row["other"])  # noqa: E731
    assert sorted(map(key, got)) == sorted(map(key, want))
    got = {key(row): row for row in got}
    for row in want:
        g = got[key(row)]
        for name in ("U", "p_value", "rank_biserial"):
            assert g[name] == pytest.approx(row[name], rel=1e-12, abs=1e-15), (key(row), name)


# RetestConfig ------------------------------------------------------------------------------
def test_retest_config_defaults():
    assert RetestConfig.load("crossval").repetitions == 30
    assert RetestConfig.load("scalability").repetitions == 30
    assert RetestConfig.load("behaviour").repetitions == 5
    rc = RetestConfig.load("scalability")
    assert rc.sizes == (5, 14, 50) and rc.arenas is None
    assert rc.duration is None and rc.seed is None


def test_retest_config_toml_and_flags(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text("[crossval]\nrepetitions = 3\n\n[scalability]\nsizes = [5, 14]\n")
    assert RetestConfig.load("crossval", path).repetitions == 3
    assert RetestConfig.load("crossval", path, repetitions=None).repetitions == 3
    assert RetestConfig.load("crossval", path, repetitions=7).repetitions == 7
    sc = RetestConfig.load("scalability", path)
    assert sc.sizes == (5, 14) and sc.repetitions == 30
    assert RetestConfig.load("scalability", path, sizes=(50,)).sizes == (50,)
    assert RetestConfig.load("behaviour", path).repetitions == 5  # no [behaviour] table
    rc = RetestConfig.load("crossval", path, arenas=(30,), duration=5.0, seed=3)
    assert rc.arenas == (30.0,) and rc.duration == 5.0 and rc.seed == 3
    assert RetestConfig(**json.loads(json.dumps(rc.to_dict()))) == rc


def test_retest_config_from_an_experiment_toml(tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text('name = "x"\n[sim]\nduration = 5.0\n[behaviour]\nrepetitions = 2\n'
                    "arenas = [30.0]\n")  # fmt: skip
    rc = RetestConfig.load("behaviour", path)
    assert rc.repetitions == 2 and rc.arenas == (30.0,)


def test_retest_config_unknown_keys_are_named(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text("[crossval]\nrepetitons = 3\nspeed = 2\n")
    with pytest.raises(ValueError, match="unknown key") as err:
        RetestConfig.load("crossval", path)
    assert "repetitons" in str(err.value) and "speed" in str(err.value)
    assert str(path) in str(err.value)
    RetestConfig.load("scalability", path)  # another table's typo is not this one's business


BAD = [
    ("crossval", "repetitions", 0),
    ("scalability", "repetitions", -3),
    ("scalability", "sizes", [0]),
    ("scalability", "sizes", []),
    ("scalability", "sizes", [14, 100_000]),  # above MAX_ROBOTS
    ("behaviour", "duration", -1),
    ("crossval", "duration", 0),
    ("crossval", "arenas", [-10.0]),
    ("behaviour", "seed", -1),
    ("crossval", "spawn_box_rule", "tiny"),
]


@pytest.mark.parametrize("kind, field, value", BAD)
def test_retest_config_bad_values_name_the_field(tmp_path, kind, field, value):
    path = tmp_path / "r.toml"
    path.write_text(f"[{kind}]\n{field} = {json.dumps(value)}\n")
    with pytest.raises(ValueError, match=rf"^{kind}\.{field}: "):
        RetestConfig.load(kind, path)
    flag = tuple(value) if isinstance(value, list) else value
    with pytest.raises(ValueError, match=rf"^{kind}\.{field}: "):
        RetestConfig.load(kind, None, **{field: flag})


@pytest.mark.parametrize("kind, field, value", [("crossval", "arenas", (30.0, 30.0)),
                                                ("scalability", "sizes", (14, 14))])  # fmt: skip
def test_retest_config_rejects_repeated_conditions(kind, field, value):
    with pytest.raises(ValueError, match=rf"^{kind}\.{field}: "):
        RetestConfig.load(kind, None, **{field: value})


@pytest.mark.parametrize(
    "kind, args, field",
    [
        ("crossval", ("--repetitions", "0"), "crossval.repetitions"),
        ("scalability", ("--sizes", "0"), "scalability.sizes"),
        ("behaviour", ("--duration", "-1"), "behaviour.duration"),
    ],
)
def test_cli_bad_values_exit_2(experiment, tmp_path, kind, args, field):
    out = tmp_path / "x.h5"
    line = one_line_error(cli(kind, str(experiment), *args, "--out", str(out)))
    assert line.startswith(f"error: {field}: ")
    assert not out.exists()


def test_cli_unknown_toml_key_exit_2(experiment, tmp_path):
    path = tmp_path / "r.toml"
    path.write_text("[crossval]\nrepetitons = 3\n")
    line = one_line_error(cli("crossval", str(experiment), "--config", str(path)))
    assert "repetitons" in line


# Bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["crossval", "scalability", "behaviour"])
def test_missing_directory_exit_2(tmp_path, kind):
    missing = tmp_path / "nowhere"
    line = one_line_error(cli(kind, str(missing)))
    assert str(missing) in line
    assert not missing.exists()


@pytest.mark.parametrize("kind", ["crossval", "scalability", "behaviour"])
def test_empty_directory_exit_2(tmp_path, kind):
    empty = tmp_path / "empty"
    empty.mkdir()
    line = one_line_error(cli(kind, str(empty)))
    assert str(empty) in line and "experiment" in line
    assert list(empty.iterdir()) == []


def spoil(exp_dir: Path, how: str, arena: float, k: int) -> Path:
    path = exp_dir / f"arena{arena:g}" / f"run{k}.h5"
    if how == "schema":
        with h5py.File(path, "a") as f:
            f.attrs["schema_version"] = 99
    elif how == "corrupt":
        path.write_bytes(b"this is not an HDF5 file\n" * 200)
    elif how == "incomplete":
        with h5py.File(path, "a") as f:
            f.attrs["status"] = "running"
    elif how == "missing":
        path.unlink()
    return path


def warning_lines(stderr: str, path: Path) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("warning:") and
            str(path) in line]  # fmt: skip


def test_bad_run_files_are_skipped_with_a_warning(experiment, runs, tmp_path):
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    bad = {10.0: 0, 30.0: 1}
    other_schema = spoil(exp_dir, "schema", 10.0, 0)
    corrupt = spoil(exp_dir, "corrupt", 30.0, 1)
    out = tmp_path / "cv.h5"
    proc = ok(cli("crossval", str(exp_dir), "--repetitions", "2", "--duration", "5", "--arch",
                  ARCH, "--out", str(out)))  # fmt: skip
    assert len(warning_lines(proc.stderr, other_schema)) == 1, proc.stderr
    assert "99" in warning_lines(proc.stderr, other_schema)[0]
    assert len(warning_lines(proc.stderr, corrupt)) == 1, proc.stderr
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(f["controller_arena"][()], ARENAS)
        for c, arena in enumerate(ARENAS):
            k = 1 - bad[arena]
            assert f["run"][c] == k
            np.testing.assert_array_equal(f["genome"][c], runs[arena, k]["best_genome"][-1])
            np.testing.assert_array_equal(f["reservoir"][c], runs[arena, k]["reservoir"])
    with pytest.warns(UserWarning) as record:  # the same in-process, for scalability
        path = run_retest("scalability", exp_dir, config("scalability", repetitions=1,
                          duration=2.0, sizes=(3,)), out=tmp_path / "sc.h5",
                          echo=[].append)  # fmt: skip
    messages = [str(w.message) for w in record]
    assert any(str(other_schema) in m for m in messages)
    assert any(str(corrupt) in m for m in messages)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["run"][()], [1, 0])


def test_missing_and_incomplete_runs_are_skipped(experiment, runs, tmp_path):
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    missing = spoil(exp_dir, "missing", 10.0, 1)
    incomplete = spoil(exp_dir, "incomplete", 30.0, 0)
    with pytest.warns(UserWarning) as record:
        exp, best = best_controllers(exp_dir)
    messages = [str(w.message) for w in record]
    assert any(str(missing) in m and "missing" in m for m in messages), messages
    assert any(str(incomplete) in m and "incomplete" in m for m in messages), messages
    assert best[10.0].run == 0 and best[30.0].run == 1


def test_an_arena_without_complete_runs_is_left_out(experiment, runs, tmp_path):
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    spoil(exp_dir, "incomplete", 10.0, 0)
    spoil(exp_dir, "corrupt", 10.0, 1)
    out = tmp_path / "cv.h5"
    proc = ok(cli("crossval", str(exp_dir), "--repetitions", "2", "--duration", "5", "--arch",
                  ARCH, "--out", str(out)))  # fmt: skip
    assert any("arena 10 m" in line for line in proc.stderr.splitlines()
               if line.startswith("warning:")), proc.stderr  # fmt: skip
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(f["controller_arena"][()], [30.0])
        np.testing.assert_array_equal(f["test_arena"][()], ARENAS)  # still tested everywhere
        assert f["fitness"].shape == (1, 2, 2)
        k = best_run(runs, 30.0)
        np.testing.assert_array_equal(f["genome"][0], runs[30.0, k]["best_genome"][-1])


@pytest.mark.parametrize("kind", ["crossval", "behaviour"])
def test_no_usable_run_at_all_exit_2(experiment, tmp_path, kind):
    exp_dir = copy_experiment(experiment, tmp_path / "tiny")
    spoiled = [
        spoil(exp_dir, "incomplete", 10.0, 0),
        spoil(exp_dir, "incomplete", 10.0, 1),
        spoil(exp_dir, "corrupt", 30.0, 0),
        spoil(exp_dir, "schema", 30.0, 1),
    ]
    out = tmp_path / "x.h5"
    proc = cli(kind, str(exp_dir), "--repetitions", "1", "--duration", "1", "--arch", ARCH,
               "--out", str(out))  # fmt: skip
    line = one_line_error(proc)
    assert "no complete" in line and str(exp_dir) in line
    for path in spoiled:
        assert len(warning_lines(proc.stderr, path)) == 1, (path, proc.stderr)
    assert not out.exists() and not out.with_name("x.h5.tmp").exists()
