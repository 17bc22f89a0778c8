"""Your own optimiser (study/optimisers/plugin.py, docs/optimisers.md): a class defined outside
the package runs R runs side by side as lone instances would, resumes by replay, flows through
the real command line (evolve, resume, a cluster, a re-test, the report) and is refused in one
line when it cannot be imported, takes other settings or misbehaves; the documented nevergrad
example resumes bit for bit as well."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import helpers
import numpy as np
import pytest

from taichi_swarm.config import FieldError
from taichi_swarm.sim.seeds import de_generator
from taichi_swarm.study import runlog
from taichi_swarm.study.fsio import PathError
from taichi_swarm.study.optimisers import base

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = ROOT / "examples" / "plugins"
BROKEN = ROOT / "tests" / "fixtures" / "plugins"
SPEC = "my_optimisers:SimpleES"
TOML = """
name = "own"
seed = 3
arenas = [10.0]
runs = 2
repetitions = 2
retest_repetitions = 2
[sim]
duration = 3.0
n_robots = 6
[optimiser]
name = "my_optimisers:SimpleES"
population = 4
generations = 3
sigma = 0.4
elite = 2
decay = 0.9
[crossval]
repetitions = 2
arenas = [10.0]
"""


@pytest.fixture(autouse=True)
def plugins_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    monkeypatch.syspath_prepend(str(BROKEN))


def sphere(x: np.ndarray) -> np.ndarray:
    return -np.sum((x - 0.5) ** 2, axis=-1)


def drive(opt, generations: int, seed: int = 1):
    """Run `opt` on the sphere; the logged candidates (G, R, P, n) and fitness (G, R, P)."""
    opt.start([de_generator(seed, k) for k in range(opt.n_runs)])
    cands, fits = [], []
    for _ in range(generations):
        x = opt.ask()
        assert np.array_equal(x, opt.ask())  # asking twice without a tell: the same
        cands.append(x)
        fits.append(sphere(x))
        opt.tell(x, fits[-1])
    return np.stack(cands), np.stack(fits)


def make(spec: str = SPEC, runs: int = 3, genes: int = 5, **settings):
    cfg = base.config_from_table({"name": spec, "population": 6, "generations": 4, **settings})
    return base.make(spec, cfg, runs, genes)


def test_runs_side_by_side_are_lone_instances_with_run_ks_generator():
    from my_optimisers import SimpleES

    opt = make(sigma=0.3, elite=2)
    cands, fits = drive(opt, 6)
    for k in range(3):
        lone = SimpleES(5, 6, de_generator(1, k), sigma=0.3, elite=2)
        for g in range(6):
            x = lone.ask()
            np.testing.assert_array_equal(x, cands[g, k])
            lone.tell(x, sphere(x))
    best = fits.max(axis=(0, 2))
    np.testing.assert_array_equal(opt.best_fitness, best)
    assert best.max() > fits[0].max()  # it optimises: the best beats the first generation's


@pytest.mark.parametrize("spec", [SPEC, "nevergrad_optimiser:Nevergrad"])
def test_resume_by_replay_continues_bit_for_bit(spec):
    if spec.startswith("nevergrad"):
        pytest.importorskip("nevergrad")
    cands, fits = drive(make(spec), 8)
    first, _ = drive(make(spec), 5)  # the same run, stopped after 5 generations
    resumed = make(spec)
    rows = [{"candidates": first[:, k]} for k in range(3)]
    resumed.resume([de_generator(1, k) for k in range(3)], rows, 5, fits[:5])
    for g in range(5, 8):
        x = resumed.ask()
        np.testing.assert_array_equal(x, cands[g])
        resumed.tell(x, fits[g])


def test_an_optimiser_that_is_not_a_function_of_its_seed_cannot_resume():
    cands, fits = drive(make("broken_optimisers:Unseeded", genes=3), 2)
    again = make("broken_optimisers:Unseeded", genes=3)
    rows = [{"candidates": cands[:, k]} for k in range(3)]
    with pytest.raises(PathError, match="generation 0: replaying the log asks other"):
        again.resume([de_generator(1, k) for k in range(3)], rows, 2, fits, paths=["a", "b", "c"])


@pytest.mark.parametrize(
    "spec, settings, field, message",
    [(SPEC, {"sgima": 1.0}, "optimiser.sgima", "unknown setting of my_optimisers:SimpleES; "
      "accepted: name, decay, elite, generations, init_high, init_low, population, sigma"),
     (SPEC, {"elite": 9}, "optimiser", "my_optimisers:SimpleES refused its settings "
      "(ValueError: elite: expected an integer in [1, population = 6], got 9)"),
     ("broken_optimisers:Required", {}, "optimiser.rate", "missing (required by "
      "broken_optimisers:Required)"),
     ("no_such_module:X", {}, "optimiser.name", "plug-in module 'no_such_module' failed to "
      "import (ModuleNotFoundError: No module named 'no_such_module')"),
     ("my_optimisers:Nothing", {}, "optimiser.name", "plug-in module 'my_optimisers' has no "
      "'Nothing'"),
     ("my_optimisers:np", {}, "optimiser.name", "'my_optimisers:np' is not a class with ask() "
      "and tell() (docs/optimisers.md, 'Your own optimiser')")],
)  # fmt: skip
def test_bad_plugins_and_settings_name_the_field(spec, settings, field, message):
    with pytest.raises(FieldError) as err:
        make(spec, **settings).start([de_generator(1, k) for k in range(3)])
    assert (err.value.field, err.value.message) == (field, message)


def test_an_ask_of_the_wrong_shape_is_one_error():
    opt = make("broken_optimisers:WrongShape")
    opt.start([de_generator(1, k) for k in range(3)])
    with pytest.raises(FieldError, match=r"WrongShape.ask\(\) of run 0 returned shape \(6, 4\)"):
        opt.ask()


def cli(root: Path, *args: str, plugins: bool = True) -> subprocess.CompletedProcess:
    return helpers.cli(*args, cwd=root, paths=[PLUGINS, BROKEN] if plugins else [])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The experiment straight, 2 generations then resumed, and on a local cluster of 2."""
    root = tmp_path_factory.mktemp("own")
    (root / "exp.toml").write_text(TOML)
    procs = [
        cli(root, "evolve", "--config", "exp.toml", "--out", "straight", "--quiet"),
        cli(root, "evolve", "--config", "exp.toml", "--out", "resumed", "--generations", "2",
            "--quiet"),
        cli(root, "evolve", "--config", "exp.toml", "--out", "resumed", "--resume", "--quiet"),
        cli(root, "evolve", "--config", "exp.toml", "--out", "cluster", "--cluster", "local:2",
            "--quiet"),
    ]  # fmt: skip
    for proc in procs:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return root


@pytest.mark.parametrize("other", ["resumed", "cluster"])
def test_evolve_resume_and_cluster_give_the_same_runs(runs, other):
    for k in range(2):
        a = runlog.read_run(runs / "straight" / f"arena10/run{k}.h5")
        b = runlog.read_run(runs / other / f"arena10/run{k}.h5")
        for name in ("candidates", "candidate_fitness", "best_fitness", "best_genome"):
            np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]))


def test_the_log_records_the_optimiser_and_its_source(runs):
    d = runlog.read_run(runs / "straight" / "arena10/run0.h5")
    assert json.loads(d["attrs"]["optimiser_config_json"]) == {
        "name": SPEC,
        "population": 4,
        "generations": 3,
        "decay": 0.9,
        "elite": 2,
        "sigma": 0.4,
    }
    record = json.loads(d["attrs"]["plugins_json"])["optimiser"]
    assert record["spec"] == SPEC and Path(record["file"]) == PLUGINS / "my_optimisers.py"
    assert len(record["sha256"]) == 64


def test_retest_and_report_take_the_run(runs):
    proc = cli(runs, "crossval", "straight", "--config", "exp.toml")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (runs / "straight" / "crossval.h5").exists()
    proc = cli(runs, "report", "straight")
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = (runs / "straight" / "report" / "report.md").read_text()
    assert f"(`{SPEC}`)" in text


def test_without_the_plugin_on_the_path_evolve_is_one_line(runs):
    proc = cli(runs, "evolve", "--config", "exp.toml", "--out", "none", "--quiet", plugins=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("error: optimiser.name: plug-in module 'my_optimisers' failed "
                                   "to import (ModuleNotFoundError: No module named "
                                   "'my_optimisers')")  # fmt: skip
    assert not (runs / "none").exists()
