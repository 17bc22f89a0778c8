"""`taichi-swarm evolve` / `summary` end to end (docs/model.md §6 and §7 and §10; docs/runlog.md).

One tiny experiment (2 arenas x 2 runs x 3 generations x 6 candidates x 2 repetitions of 20 s)
is run once through the real command line in a subprocess; the tests read what it wrote.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import subprocess
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
from helpers import assert_versions, cli, plain

import taichi_swarm as ts
from taichi_swarm.config import SimConfig
from taichi_swarm.sim import seeds
from taichi_swarm.study import rundir, runlog
from taichi_swarm.study.evolve import _state_from_runs
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import VARIANTS, DEConfig, DifferentialEvolution

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
REPO = Path(__file__).resolve().parents[2]
ARENAS = (10.0, 30.0)
RUNS, GENERATIONS, POPULATION, REPETITIONS, GENES = 2, 3, 6, 2, 18
SEED = 7

# The file sets seed, name and retest_repetitions; the flags override everything else.
TOML = """
name = "tiny"
seed = 7
retest_repetitions = 3
arenas = [45.0]
runs = 5
[sim]
duration = 600.0
[de]
population = 25
generations = 100
"""

EXPECTED = ExperimentConfig(
    name="tiny",
    seed=SEED,
    arenas=ARENAS,
    runs=RUNS,
    repetitions=REPETITIONS,
    retest_repetitions=3,
    arch=ARCH,
    sim={"duration": 20.0},
    de=DEConfig(population=POPULATION, generations=GENERATIONS),
)


def run_paths(out: Path) -> list[tuple[float, int, Path]]:
    return [
        (arena, k, out / f"arena{arena:g}" / f"run{k}.h5") for arena in ARENAS for k in range(RUNS)
    ]


@pytest.fixture(scope="module")
def exp(tmp_path_factory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("evolve_cli")
    config = root / "tiny.toml"
    config.write_text(TOML)
    out = root / "out"
    proc = cli(
        "evolve", "--config", str(config), "--population", str(POPULATION),
        "--generations", str(GENERATIONS), "--duration", "20", "--runs", str(RUNS),
        "--arena", "10", "30", "--arch", ARCH, "--out", str(out), "--quiet",
        cwd=root,
    )  # fmt: skip
    return SimpleNamespace(root=root, out=out, proc=proc, paths=run_paths(out))


@pytest.fixture(scope="module")
def logs(exp) -> dict[tuple[float, int], dict]:
    assert exp.proc.returncode == 0, exp.proc.stderr
    return {(arena, k): runlog.read_run(p) for arena, k, p in exp.paths}


def test_exit_code_and_files(exp):
    assert exp.proc.returncode == 0, exp.proc.stderr
    assert "Traceback" not in exp.proc.stderr
    expected = {
        "experiment.json", "summary.json",
        "arena10/run0.h5", "arena10/run1.h5", "arena30/run0.h5", "arena30/run1.h5",
    }  # fmt: skip
    found = {str(p.relative_to(exp.out)) for p in exp.out.rglob("*") if p.is_file()}
    assert found == expected  # no temporary files left behind either
    assert not (exp.root / "runs").exists(), "--out was not honoured"
    assert rundir.load_experiment(exp.out) == EXPECTED
    written = json.loads((exp.out / "experiment.json").read_text())["written_files"]
    assert written == sorted(expected - {"experiment.json"})  # its manifest: every file it wrote


def test_stdout_prints_the_summary_table(exp):
    out = exp.proc.stdout
    assert "| arena | runs |" in out
    assert re.search(r"^\| 10 m \| 2 \| ", out, re.M)
    assert re.search(r"^\| 30 m \| 2 \| ", out, re.M)
    assert "Mann-Whitney U final best 10 vs 30 m" in out


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_root_attributes(exp, index):

    arena, k, path = run_paths(exp.out)[index]
    with h5py.File(path, "r") as f:
        a = {key: plain(v) for key, v in f.attrs.items()}
    assert a["schema_version"] == 1
    assert a["kind"] == "evolution_run"
    assert a["status"] == "complete"
    assert a["generations_complete"] == GENERATIONS
    assert "arena_size" not in a  # one record of the arena: sim_config_json
    assert a["run"] == k
    assert a["experiment_seed"] == SEED
    assert a["seed_sequence_entropy"] == str(SEED)
    assert ExperimentConfig.from_json(a["experiment_json"]) == EXPECTED
    sim = json.loads(a["sim_config_json"])
    assert sim["arena_size"] == arena
    assert SimConfig.from_dict(sim) == EXPECTED.sim_config(arena)
    assert SimConfig.from_dict(sim).duration == 20.0
    assert DEConfig.from_dict(json.loads(a["de_config_json"])) == EXPECTED.de
    assert_versions(a)
    # the checkout's commit when the run started (others may commit meanwhile: an ancestor)
    assert a["git_commit"] == "unknown" or re.fullmatch("[0-9a-f]{40}", a["git_commit"])
    if a["git_commit"] != "unknown":
        ancestor = subprocess.run(
            ["git", "-C", str(REPO), "merge-base", "--is-ancestor", a["git_commit"], "HEAD"],
            capture_output=True,
        )
        assert ancestor.returncode == 0, a["git_commit"]
    assert isinstance(a["git_dirty"], bool)
    if ARCH == "cpu":
        assert a["backend_arch"] in ("x64", "arm64")
    else:
        assert a["backend_arch"] == ARCH or ARCH == "gpu"
    assert a["backend_device"]
    start = dt.datetime.fromisoformat(a["start_time"])
    end = dt.datetime.fromisoformat(a["end_time"])
    assert start.utcoffset() == dt.timedelta(0) and end.utcoffset() == dt.timedelta(0)
    assert start <= end <= dt.datetime.now(dt.UTC)
    assert end - start < dt.timedelta(minutes=10)


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_evolution_datasets(exp, logs, index):
    arena, k, path = run_paths(exp.out)[index]
    P, R, G, n = POPULATION, REPETITIONS, GENERATIONS, GENES
    shapes = {
        "candidates": (G, P, n), "candidate_fitness": (G, P, R), "seeds": (G, P, R),
        "population": (G, P, n), "population_fitness": (G, P), "best_fitness": (G,),
        "best_genome": (G, n), "evaluation_seconds": (G,), "rng_state": (G,),
        "generation": (G,),
    }  # fmt: skip
    with h5py.File(path, "r") as f:
        evo = f["evolution"]
        assert {name: evo[name].shape for name in shapes} == shapes
        assert evo["seeds"].dtype == np.uint64
        for name in ("candidates", "candidate_fitness", "population", "best_fitness"):
            assert evo[name].dtype == np.float64, name
        np.testing.assert_array_equal(evo["generation"][()], np.arange(G))
    d = logs[(arena, k)]
    assert d["generations"] == G
    want = np.array(
        [
            [[seeds.spawn_seed(SEED, 0, k, g, c, r) for r in range(R)] for c in range(P)]
            for g in range(G)
        ],
        dtype=np.uint64,
    )
    np.testing.assert_array_equal(d["seeds"], want)
    assert len(np.unique(d["seeds"])) == d["seeds"].size
    for name in ("candidates", "candidate_fitness", "population", "population_fitness"):
        assert np.isfinite(d[name]).all(), name
    assert (np.abs(d["candidates"]) <= 10.0).all()
    assert np.all(np.diff(d["best_fitness"]) >= 0)
    assert np.all(d["evaluation_seconds"] > 0)
    for g, state in enumerate(d["rng_state"]):
        assert state["bit_generator"] == "PCG64", g
        np.random.Generator(np.random.PCG64()).bit_generator.state = state  # a valid state
    assert len({json.dumps(s, sort_keys=True) for s in d["rng_state"]}) == G


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_selection_uses_min_over_repetitions(logs, index):
    arena, k, _ = run_paths(Path("."))[index]
    d = logs[(arena, k)]
    seen = d["candidate_fitness"].min(axis=2)  # what selection saw (docs/model.md §5)
    np.testing.assert_array_equal(d["population_fitness"][0], seen[0])
    np.testing.assert_array_equal(d["population"][0], d["candidates"][0])
    for g in range(1, GENERATIONS):  # greedy one-to-one selection, "original" variant
        better = seen[g] > d["population_fitness"][g - 1]
        np.testing.assert_array_equal(
            d["population_fitness"][g], np.where(better, seen[g], d["population_fitness"][g - 1])
        )
        np.testing.assert_array_equal(
            d["population"][g],
            np.where(better[:, None], d["candidates"][g], d["population"][g - 1]),
        )
    for g in range(GENERATIONS):  # best so far over every candidate evaluated
        flat = seen[: g + 1].reshape(-1)
        assert d["best_fitness"][g] == flat.max()
        i = int(np.argmax(flat))
        np.testing.assert_array_equal(
            d["best_genome"][g], d["candidates"][: g + 1].reshape(-1, GENES)[i]
        )


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_candidates_are_what_the_logged_state_asks(logs, index):
    """Every later generation's candidates are the default ("original", the study's in-loop
    order) DE's asks from the state rebuilt from the rows before it, as `--resume` rebuilds it."""
    assert EXPECTED.de.variant == "original"
    arena, k, _ = run_paths(Path("."))[index]
    d = logs[(arena, k)]
    de = DifferentialEvolution(EXPECTED.de, 1)
    for g in range(1, GENERATIONS):
        x, _ = de.ask(_state_from_runs([d], g))
        np.testing.assert_array_equal(x[0], d["candidates"][g], err_msg=str(g))


def _log_rows(tmp_path: Path, config: DEConfig, runs: int, generations: int):
    """Run a DE on a fixed fitness, committing each run's rows as evolve does; returns the
    rows read back (runlog.read_run) and every state the uninterrupted DE asked from."""
    de = DifferentialEvolution(config, runs)
    state = de.init([np.random.default_rng(s) for s in range(runs)])
    P, n = config.population, config.n_genes
    paths = [tmp_path / f"{config.variant}{k}.h5" for k in range(runs)]
    for p in paths:
        runlog.create(p, attrs={}, reservoir=np.zeros((9, 9)), population=P, genes=n,
                      repetitions=1)  # fmt: skip
    asked_from = []
    for g in range(generations):
        asked_from.append(state)
        x, state = de.ask(state)
        fit = -((x - 0.3) ** 2).sum(-1)
        state = de.tell(state, x, fit)
        for k, p in enumerate(paths):
            row = {
                "candidates": x[k], "candidate_fitness": fit[k][:, None],
                "seeds": np.zeros((P, 1), np.uint64), "population": state.population[k],
                "population_fitness": state.fitness[k], "best_fitness": state.best_fitness[k],
                "best_genome": state.best_genome[k], "evaluation_seconds": 0.0,
            }  # fmt: skip
            runlog.append_generation(p, row, state.rng_states[k], g)
    asked_from.append(state)
    return [runlog.read_run(p) for p in paths], asked_from


@pytest.mark.parametrize("variant", VARIANTS)
def test_state_from_logged_rows_resumes_bit_identically(tmp_path, variant):
    """At every generation, the state rebuilt from the logged rows equals the uninterrupted one
    (the population before the last selection included) and asks exactly what it asks."""
    config = DEConfig(population=5, n_genes=3, generations=7, CR=0.5, variant=variant)
    de = DifferentialEvolution(config, 2)
    rows, asked_from = _log_rows(tmp_path, config, runs=2, generations=7)
    for g in range(1, 7):
        rebuilt, straight = _state_from_runs(rows, g), asked_from[g]
        for name in ("population", "fitness", "previous", "best_genome", "best_fitness"):
            assert np.array_equal(getattr(rebuilt, name), getattr(straight, name)), (g, name)
        assert rebuilt.rng_states == straight.rng_states and rebuilt.generation == g
        a, _ = de.ask(rebuilt)
        b, _ = de.ask(straight)
        assert np.array_equal(a, b), g


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_initial_population_and_reservoir_from_the_experiment_seed(logs, index):
    arena, k, _ = run_paths(Path("."))[index]
    d = logs[(arena, k)]
    # evolve.py: DE generator k = default_rng(SeedSequence(seed, spawn_key=(10, k)))
    rng = np.random.default_rng(np.random.SeedSequence(SEED, spawn_key=(10, k)))
    np.testing.assert_array_equal(d["candidates"][0], rng.uniform(-2, 2, size=(POPULATION, GENES)))
    assert d["rng_state"][0] == rng.bit_generator.state
    cfg = EXPECTED.sim_config(arena)
    np.testing.assert_array_equal(d["reservoir"], seeds.reservoir(cfg, SEED, k))
    assert d["reservoir"].shape == (9, 9) and d["reservoir"].dtype == np.float64


def test_runs_differ_and_arenas_pair(logs):
    """Run k of every arena shares its reservoir, DE stream and spawn seeds (evolve.py)."""
    a0, a1 = logs[(10.0, 0)], logs[(10.0, 1)]
    assert not np.array_equal(a0["candidates"][0], a1["candidates"][0])
    assert not np.array_equal(a0["reservoir"], a1["reservoir"])
    b0 = logs[(30.0, 0)]
    np.testing.assert_array_equal(a0["candidates"][0], b0["candidates"][0])
    np.testing.assert_array_equal(a0["reservoir"], b0["reservoir"])
    np.testing.assert_array_equal(a0["seeds"], b0["seeds"])
    assert not np.array_equal(a0["candidate_fitness"][0], b0["candidate_fitness"][0])


@pytest.mark.parametrize("index", range(len(ARENAS) * RUNS))
def test_checkpoint_matches_last_generation(exp, index):
    _, _, path = run_paths(exp.out)[index]
    with h5py.File(path, "r") as f:
        evo, ck = f["evolution"], f["checkpoint"]
        assert ck.attrs["generation"] == GENERATIONS
        assert plain(ck.attrs["rng_state"]) == plain(evo["rng_state"][-1])
        for name, src in (
            ("population", "population"), ("fitness", "population_fitness"),
            ("best_genome", "best_genome"), ("best_fitness", "best_fitness"),
        ):  # fmt: skip
            np.testing.assert_array_equal(ck[name][()], evo[src][-1], err_msg=name)


def test_xarray_named_dimensions(exp):
    import xarray as xr

    _, _, path = exp.paths[0]
    with xr.open_dataset(path, engine="h5netcdf", group="evolution") as ds:
        assert dict(ds.sizes) == {
            "generation": GENERATIONS, "candidate": POPULATION, "gene": GENES,
            "repetition": REPETITIONS,
        }  # fmt: skip
        assert ds["candidates"].dims == ("generation", "candidate", "gene")
        assert ds["candidate_fitness"].dims == ("generation", "candidate", "repetition")
        assert ds["seeds"].dims == ("generation", "candidate", "repetition")
        assert ds["population_fitness"].dims == ("generation", "candidate")
        assert ds["best_fitness"].dims == ("generation",)
        assert ds["best_genome"].dims == ("generation", "gene")
        assert ds["rng_state"].dims == ("generation",)
        np.testing.assert_array_equal(ds["generation"].values, np.arange(GENERATIONS))
        seen = ds["candidate_fitness"].min("repetition")
        np.testing.assert_array_equal(seen.values[0], ds["population_fitness"].values[0])
        json.loads(str(ds["rng_state"].values[-1]))
    with xr.open_dataset(path, engine="h5netcdf", group="controller") as ctl:
        assert ctl["reservoir"].dims == ("hidden", "input")
        assert ctl["reservoir"].shape == (9, 9)


def _keys(obj) -> list[str]:
    if isinstance(obj, dict):
        return [k for key, v in obj.items() for k in (key, *_keys(v))]
    if isinstance(obj, list):
        return [k for v in obj for k in _keys(v)]
    return []


def test_summary_json_contents(exp, logs):
    s = json.loads((exp.out / "summary.json").read_text())
    timing = [k for k in _keys(s) if "time" in k.lower() or "second" in k.lower()]
    assert timing == []
    assert s["experiment"] == "tiny"
    assert s["retest_repetitions"] == 3
    assert set(s["arenas"]) == {"10", "30"}
    for arena in ARENAS:
        a = s["arenas"][f"{arena:g}"]
        assert a["runs"] == [0, 1]
        final = [logs[(arena, k)]["best_fitness"][-1] for k in range(RUNS)]
        assert a["final_best_fitness"] == final
        assert a["final_best_mean"] == pytest.approx(np.mean(final))
        assert a["final_best_sd"] == pytest.approx(np.std(final, ddof=1))
        for key in ("retest_final_best", "retest_generation0_best"):
            assert len(a[key]) == RUNS
            assert all(0 <= v <= 1 for v in a[key])
    assert set(s["mann_whitney_final_best"]) == {"10 vs 30"}
    mw = s["mann_whitney_final_best"]["10 vs 30"]
    assert 0 <= mw["p_value"] <= 1 and -1 <= mw["rank_biserial"] <= 1


def test_summary_command_rewrites_summary_identically(exp):
    path = exp.out / "summary.json"
    before = path.read_bytes()
    path.unlink()
    proc = cli("summary", str(exp.out), "--arch", ARCH, cwd=exp.root)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert path.read_bytes() == before
    assert "| arena | runs |" in proc.stdout
    assert re.search(r"^\| 10 m \| 2 \| ", proc.stdout, re.M)
    assert re.search(r"^\| 30 m \| 2 \| ", proc.stdout, re.M)
    # the table printed by `summary` is the one `evolve` printed
    table = [line for line in proc.stdout.splitlines() if line.startswith(("|", "Mann"))]
    assert table and all(line in exp.proc.stdout.splitlines() for line in table)


@pytest.mark.parametrize("arena, k, g, c", [(10.0, 0, 0, 0), (30.0, 1, 2, 5), (10.0, 1, 1, 3)])
def test_candidate_fitness_reproducible_in_process(logs, arena, k, g, c):
    d = logs[(arena, k)]
    cfg = EXPECTED.sim_config(arena)
    per_rep = ts.evaluate(
        cfg, d["candidates"][g, c][None], d["reservoir"], d["seeds"][g, c][None], reduce=None
    )
    assert per_rep.shape == (1, REPETITIONS)
    np.testing.assert_array_equal(per_rep[0], d["candidate_fitness"][g, c])
    fitness = ts.evaluate(cfg, d["candidates"][g, c][None], d["reservoir"], d["seeds"][g, c][None])
    assert fitness[0] == d["candidate_fitness"][g, c].min()


def test_evolve_with_cpu_threads(tmp_path):
    out = tmp_path / "out"
    proc = cli(
        "evolve", "--population", "4", "--generations", "2", "--duration", "5", "--runs", "2",
        "--arena", "10", "--arch", "cpu", "--cpu-threads", "1", "--out", str(out), "--quiet",
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with h5py.File(out / "arena10" / "run0.h5", "r") as f:
        assert f.attrs["backend_cpu_threads"] == 1
        assert f.attrs["status"] == "complete"
    # a resume on two threads records its own segment; the root keeps the first one's
    proc = cli(
        "evolve", "--population", "4", "--generations", "3", "--duration", "5", "--runs", "2",
        "--arena", "10", "--arch", "cpu", "--cpu-threads", "2", "--out", str(out), "--quiet",
        "--resume", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    d = runlog.read_run(out / "arena10" / "run1.h5")
    assert d["attrs"]["backend_cpu_threads"] == 1 and d["generations"] == 3
    segments = [(s["first_generation"], s["backend_cpu_threads"]) for s in d["provenance"]]
    assert segments == [(0, 1), (2, 2)]
    assert {"git_commit", "taichi_version", "start_time"} <= set(d["provenance"][1])
