"""Tasks (docs/controllers.md "Adding a task"; `sim.tasks`): every built-in term and a plug-in
term outside the package in both kernels against the NumPy reference; the field alone is the
study's fitness; measure terms are the measures; a weighted sum is the sum of its terms;
failures count as for the field; bad tasks and plug-ins are one line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm import config
from taichi_swarm.sim import plugins, tasks
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim.landscapes import field_grid

S = 3
REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples" / "plugins"
FIXTURES = REPO / "tests" / "fixtures" / "plugins"


@pytest.fixture
def plugins_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.syspath_prepend(str(FIXTURES))
    yield
    for name in ("my_tasks", "broken_tasks"):
        sys.modules.pop(name, None)


def controllers(cfg, seed=5):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (S, cfg.genome_size)), rng.uniform(-1, 1, (S, *cfg.reservoir_shape))


def run(cfg, kernel="auto", steps=30, seeds=None, **kw):
    """(RunOutput, the NumPy reference's output) of `steps` periods from the same spawns."""
    g, w = controllers(cfg)
    sim = ts.Simulator(cfg, S, kernel=kernel)
    seeds = np.arange(S) + 40 if seeds is None else seeds
    sim.reset(seeds)
    sim.set_controllers(g, w)
    p0, h0 = sim.get_state()
    out = sim.run(steps=steps, traces=True, **kw)
    r = ref.rollout(cfg, field_grid(cfg), p0.astype(np.float64), h0.astype(np.float64), g, w,
                    steps=steps, noise_seeds=seeds)  # fmt: skip
    return out, r


CASES = {
    "field+spread+dispersion": ({"field": 1.0, "my_tasks:spread": 0.5, "dispersion": -0.05}, {}),
    "measures": ({"cohesion": 1.0, "separation": -1.0, "alignment": 0.3, "n_groups": -0.1,
                  "movement": 2.0}, {}),
    "dispersion, working robots": (
        {"dispersion": 1.0, "field": 1.0},
        {"failures": {"mode": "stop", "fraction": 0.5, "time": 0.5, "count_failed": False}}),
}  # fmt: skip


@pytest.mark.parametrize(
    ("kernel", "n_robots"), [("lanes", 6), ("general", 6), ("general", 40), ("tiles", 40)]
)
@pytest.mark.parametrize("case", sorted(CASES))
def test_kernels_match_the_numpy_reference(plugins_path, case, kernel, n_robots):
    """Each period's f_k (the traces) and the fitness of a task against the reference."""
    task, extra = CASES[case]
    if kernel == "tiles":  # the tiles run over the neighbour grid
        extra = {**extra, "neighbour_search": "grid"}
    cfg = config.SimConfig(duration=5.0, n_robots=n_robots, task=task, **extra)
    out, r = run(cfg, kernel)
    np.testing.assert_allclose(out.mean_field, r["mean_field"], atol=2e-5)
    np.testing.assert_allclose(out.fitness, r["fitness"], atol=2e-5)
    assert np.ptp(r["mean_field"]) > 1e-3  # the task's terms moved


def test_the_field_alone_is_the_studys_fitness():
    """`task = {field = 1}` is the default (the same config, no key in its dict); field = 2
    runs the general task code and gives exactly twice the study's fitness (a power of 2)."""
    assert config.SimConfig(task={"field": 1.0}) == config.SimConfig()
    assert "task" not in config.SimConfig().to_dict()
    assert tasks.task_for(config.SimConfig()).field_only
    base = config.SimConfig(duration=3.0)
    for kernel in ("lanes", "general"):
        one, _ = run(base, kernel)
        two, _ = run(base.replace(task={"field": 2.0}), kernel)
        assert not tasks.task_for(base.replace(task={"field": 2.0})).field_only
        np.testing.assert_array_equal(two.fitness, 2 * one.fitness)


def test_measure_terms_are_the_measures_and_sums_are_linear():
    """A measure's term averages to `run(measures=True)`'s measure; a weighted sum of terms
    is the weighted sum of the terms' fitnesses (float32 sums: to rounding)."""
    base = config.SimConfig(duration=3.0)
    fit = {}
    for name in ("field", "dispersion", "alignment", "cohesion"):
        out, _ = run(base.replace(task=name), measures=True)
        fit[name] = out.fitness
        if name in ("alignment", "cohesion"):
            np.testing.assert_allclose(out.fitness, out.measures[name], rtol=1e-6)
    mix = {"field": 1.0, "dispersion": -0.25, "alignment": 0.5, "cohesion": 2.0}
    out, _ = run(base.replace(task=mix))
    np.testing.assert_allclose(out.fitness, sum(w * fit[n] for n, w in mix.items()), atol=1e-5)


def test_step_gives_runs_task_fitness():
    cfg = config.SimConfig(duration=3.0, task={"dispersion": 1.0, "cohesion": 1.0})
    g, w = controllers(cfg)
    a, b = ts.Simulator(cfg, S), ts.Simulator(cfg, S)
    for sim in (a, b):
        sim.reset(np.arange(S) + 2)
        sim.set_controllers(g, w)
    ra = a.run(steps=5)
    fit = sum(b.step(b.actions()).fitness for _ in range(5)) / 5
    np.testing.assert_allclose(ra.fitness, fit, rtol=1e-6)


def test_a_plugin_term_evaluates_and_is_recorded(plugins_path):
    """`evaluate` scores a plug-in task; the run files' record names it with its source's
    SHA-256; the TOML form ([sim.task] with a quoted plug-in key) reads the same."""
    cfg = config.SimConfig.from_dict({"n_robots": 6, "task": {"my_tasks:spread": 1.0}}, "test")
    g, w = controllers(cfg)
    fit = ts.evaluate(cfg, g, w[0], np.arange(2 * S).reshape(S, 2), steps=20)
    assert fit.shape == (S,) and np.all((fit > 0) & (fit <= 1))
    record = plugins.plugin_record(cfg)
    source = EXAMPLES / "my_tasks.py"
    import hashlib

    assert record["task"][0]["spec"] == "my_tasks:spread"
    assert record["task"][0]["sha256"] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert json.loads(json.dumps(record)) == record
    assert plugins.plugin_record(config.SimConfig()) == {}
    assert config.SimConfig.from_dict(cfg.to_dict(), "test") == cfg


@pytest.mark.parametrize(
    ("task", "match"),
    [("speed", "task: expected a term's name or a table"),
     ({"field": "heavy"}, "task.field: expected a finite number"),
     ({"field": float("nan")}, "task.field: expected a finite number"),
     ({}, "task: expected"),
     ("nosuchmodule_xyz:spread", "task: plug-in module 'nosuchmodule_xyz' failed to import"),
     ("my_tasks:nothing", "task: plug-in module 'my_tasks' has no 'nothing'"),
     ("broken_tasks:plain", "task: expected a plug-in Taichi function")],
)  # fmt: skip
def test_bad_tasks_are_one_line_errors(plugins_path, task, match):
    with pytest.raises(config.FieldError, match=match) as err:
        config.SimConfig.from_dict({"task": task}, where="test")
    assert "\n" not in str(err.value)


def test_a_plugin_term_that_does_not_compile_is_one_line(plugins_path):
    cfg = config.SimConfig(n_robots=4, task="broken_tasks:broken")
    sim = ts.Simulator(cfg, 1)
    sim.reset([1])
    sim.set_controllers(np.zeros((1, cfg.genome_size)), np.zeros(cfg.reservoir_shape))
    with pytest.raises(config.FieldError, match="task: plug-in 'broken_tasks:broken' failed to "
                       "compile") as err:  # fmt: skip
        sim.run(steps=1)
    assert "\n" not in str(err.value) and "no_such_name" in str(err.value)


def test_a_term_without_a_reference_is_named(plugins_path):
    cfg = config.SimConfig(n_robots=4, duration=1.0, task="my_tasks:spread")
    fn = tasks.task_for(cfg).robot_terms[0][1]  # the one this process compiles
    keep = fn.reference
    try:
        del fn.reference
        with pytest.raises(config.FieldError, match="task: term 'spread' has no NumPy"):
            run(cfg, steps=1)
    finally:
        fn.reference = keep


def test_the_docs_show_the_example_as_it_is():
    text = (REPO / "docs" / "controllers.md").read_text()
    source = (EXAMPLES / "my_tasks.py").read_text()
    code = source[source.index("import numpy as np") :]
    assert f"```python\n{code}```" in text
