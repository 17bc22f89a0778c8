"""Controllers (docs/controllers.md; `sim.controllers`): every built-in controller's commands
and state updates in both kernels against its NumPy reference; `step(actions)` reproduces
`run` bit for bit; the Hebbian starting weights come from the candidate's key; a plug-in
controller defined outside the package runs like a built-in one; bad options are one line."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm import config
from taichi_swarm.sim import reference as ref
from taichi_swarm.sim import seeds as seedlib
from taichi_swarm.sim.landscapes import field_grid

S = 3
EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "plugins"

CASES = {
    "original": {"controller": "original"},
    "paper": {"controller": "paper"},
    "mlp": {"controller": "mlp", "controller_options": {"hidden": [6, 5], "activation": "relu"}},
    "mlp_nobias": {"controller": "mlp",
                   "controller_options": {"hidden": [4], "activation": "softplus", "bias": False}},
    "hebbian": {"controller": "hebbian"},
}  # fmt: skip


def cfg_of(name: str, n_robots: int = 6) -> config.SimConfig:
    return config.SimConfig.from_dict({**CASES[name], "n_robots": n_robots}, where="test")


def random_controllers(cfg, seed=3):
    rng = np.random.default_rng(seed)
    g = rng.uniform(-1, 1, (S, cfg.genome_size))
    w = rng.uniform(-1, 1, (S, *cfg.reservoir_shape))
    return g, w


# every controller on every kernel, but the Hebbian on the tiles (its compile is the longest;
# test_kernels_tiles runs it against the general kernel, and the stepping test below on them)
@pytest.mark.parametrize(
    ("name", "kernel"),
    [(n, k) for n in sorted(CASES) for k in ("lanes", "tiles", "general")
     if (n, k) != ("hebbian", "tiles")],
)  # fmt: skip
def test_commands_and_state_match_the_numpy_reference(name, kernel):
    """One period: the commands that `actions` reports and (Hebbian) each robot's plastic
    weights after it equal the controller's NumPy reference (float32 against float64)."""
    cfg = cfg_of(name)
    if kernel == "tiles":
        cfg = cfg.replace(neighbour_search="grid")
    sim = ts.Simulator(cfg, S, kernel=kernel)
    sim.reset(np.arange(S) + 11)
    g, w = random_controllers(cfg)
    sim.set_controllers(g, w)
    obs = sim.observe().astype(np.float64)
    params = ref.controller_params(cfg, g, w, S)
    state = ref.initial_state(cfg, params)
    cmd, new = ref.commands(cfg, obs, params, state)
    np.testing.assert_allclose(sim.actions(), cmd, atol=2e-5)
    if state is not None:
        np.testing.assert_array_equal(sim.controller_state(), state.astype(np.float32))
        sim.run(steps=1)
        np.testing.assert_allclose(sim.controller_state(), new, atol=2e-5)
        assert np.abs(new - state).max() > 1e-3  # it learnt something


def test_hebbian_rollout_matches_the_reference():
    """30 periods of the Hebbian controller, lanes kernel against the NumPy model."""
    cfg = cfg_of("hebbian", 5)
    g, w = random_controllers(cfg, seed=4)
    g *= 0.2
    w *= 0.3
    sim = ts.Simulator(cfg, S, kernel="lanes")
    seeds = np.arange(S) + 5
    sim.reset(seeds)
    sim.set_controllers(g, w)
    p0, h0 = sim.get_state()
    out = sim.run(steps=30)
    pos, _ = sim.get_state()
    r = ref.rollout(cfg, field_grid(cfg), p0.astype(np.float64),
                    h0.astype(np.float64), g, w, steps=30)  # fmt: skip
    np.testing.assert_allclose(pos, r["final_positions"], atol=1e-3)
    np.testing.assert_allclose(out.fitness, r["fitness"], atol=1e-3)
    np.testing.assert_allclose(sim.controller_state(), r["controller_state"], atol=1e-3)


@pytest.mark.parametrize(
    ("name", "n_robots"), [("paper", 14), ("paper", 80), ("hebbian", 6), ("hebbian", 80)]
)
def test_stepping_the_controllers_own_commands_is_run_bit_for_bit(name, n_robots):
    """`step(actions(learn=True))` period by period gives `run`'s states exactly,
    on the kernel `run` uses for the swarm size (lanes for 6 and 14, tiles for 80)."""
    cfg = cfg_of(name, n_robots)
    g, w = random_controllers(cfg)
    a, b = ts.Simulator(cfg, S), ts.Simulator(cfg, S)
    for sim in (a, b):
        sim.reset(np.arange(S) + 21)
        sim.set_controllers(g, w)
    ra = a.run(steps=6)
    fit = sum(b.step(b.actions(learn=True)).fitness for _ in range(6)) / 6
    for x, y in zip(a.get_state(), b.get_state(), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(ra.fitness, fit, rtol=1e-6)  # run sums f_k in float32
    if a.controller.n_state:
        np.testing.assert_array_equal(a.controller_state(), b.controller_state())


def test_step_checks_its_actions():
    cfg = cfg_of("paper")
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    with pytest.raises(ValueError, match=r"actions: expected shape \(3, 6, 2\)"):
        sim.step(np.zeros((S, 5, 2)))


def test_hebbian_starting_weights_come_from_the_candidates_key():
    cfg = cfg_of("hebbian")
    a = seedlib.start_weights(cfg, 7, 1, 2, 3)
    assert a.shape == (config.HEBBIAN_SYNAPSES,)
    np.testing.assert_array_equal(a, seedlib.start_weights(cfg, 7, 1, 2, 3))
    assert not np.array_equal(a, seedlib.start_weights(cfg, 7, 1, 2, 4))
    assert 0.07 < a.std() < 0.13  # N(0, 0.1^2)
    many = seedlib.candidate_fixed(cfg, 7, 1, 2, 5, seedlib.run_fixed(cfg, 7, 1))
    np.testing.assert_array_equal(many[3], a)
    assert seedlib.run_fixed(cfg, 7, 1).shape == (0,)


def test_layouts_give_the_gene_counts():
    assert cfg_of("hebbian").genome_size == 720
    assert cfg_of("hebbian").layout.describe().startswith("A (180,) + B (180,)")
    assert cfg_of("mlp").genome_size == 6 * 9 + 6 + 5 * 6 + 5 + 2 * 5 + 2
    assert cfg_of("mlp_nobias").genome_size == 4 * 9 + 2 * 4
    assert cfg_of("paper").genome_size == 18 and cfg_of("paper").reservoir_shape == (2, 9, 9)


@pytest.mark.parametrize(
    ("table", "match"),
    [({"controller": "mlp", "controller_options": {"hidden": [64]}}, "controller_options.hidden"),
     ({"controller": "mlp", "controller_options": {"widths": [4]}},
      "controller_options.widths: unknown key"),
     ({"controller": "mlp", "controller_options": {"activation": "gelu"}},
      "controller_options.activation"),
     ({"controller": "hebbian", "controller_options": {"eta": -1}}, "controller_options.eta"),
     ({"controller": "paper", "controller_options": {"eta": 0.1}}, "controller_options.eta"),
     ({"controller": "nosuchmodule_xyz:Thing"}, "failed to import"),
     ({"controller": "taichi_swarm.config:Nothing"}, "has no 'Nothing'"),
     ({"controller": "taichi_swarm.config:SimConfig"}, "layout"),
     ({"controller": "lstm"}, "controller: expected one of original, paper, mlp, hebbian")],
)  # fmt: skip
def test_bad_controllers_are_one_line_errors(table, match):
    with pytest.raises(config.FieldError, match=match) as err:
        config.SimConfig.from_dict(table, where="test")
    assert "\n" not in str(err.value)


@pytest.fixture
def plugins(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    yield
    sys.modules.pop("my_controllers", None)


def test_a_plugin_controller_outside_the_package_runs_like_a_built_in(plugins):
    """docs/controllers.md's example: its layout gives the genes, both kernels agree with its
    NumPy reference, and `evaluate` scores it."""
    cfg = config.SimConfig.from_dict({"controller": "my_controllers:Linear", "n_robots": 6},
                                     where="test")  # fmt: skip
    assert cfg.genome_size == 20 and cfg.reservoir_shape == (0,)
    g, w = random_controllers(cfg)
    for kernel in ("lanes", "general"):
        sim = ts.Simulator(cfg, S, kernel=kernel)
        sim.reset(np.arange(S) + 1)
        sim.set_controllers(g, w)
        obs = sim.observe().astype(np.float64)
        cmd, _ = ref.commands(cfg, obs, ref.controller_params(cfg, g, w, S))
        np.testing.assert_allclose(sim.actions(), cmd, atol=2e-5)
    fit = ts.evaluate(cfg, g, np.zeros((S, 0)), np.arange(2 * S).reshape(S, 2), steps=20)
    assert fit.shape == (S,) and np.all(np.isfinite(fit))


def test_get_and_set_state_carry_the_controller_state():
    """A Hebbian swarm stopped half way and restored into another simulator goes on exactly."""
    cfg = cfg_of("hebbian")
    g, w = random_controllers(cfg)
    a, b = ts.Simulator(cfg, S, kernel="lanes"), ts.Simulator(cfg, S, kernel="lanes")
    for sim in (a, b):
        sim.reset(np.arange(S) + 31)
        sim.set_controllers(g, w)
    a.run(steps=4)
    pos, head, st = a.get_state(controller_state=True)
    assert st.shape == (S, 6, config.HEBBIAN_SYNAPSES)
    b.set_state(pos, head, controller_state=st)
    a.run(steps=3)
    b.run(steps=3)
    for x, y in zip(a.get_state(True), b.get_state(True), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match=r"controller_state: expected shape \(3, 6, 180\)"):
        b.set_state(pos, head, controller_state=st[:, :, :5])
    plain = ts.Simulator(cfg_of("paper"), S)
    plain.reset(np.arange(S))
    with pytest.raises(ValueError, match="controller_state: controller = 'paper' has no state"):
        plain.set_state(pos, head, controller_state=st)


def test_the_docs_show_the_example_as_it_is():
    text = (Path(__file__).resolve().parents[2] / "docs" / "controllers.md").read_text()
    source = (EXAMPLES / "my_controllers.py").read_text()
    code = source[source.index("import numpy as np") :]
    assert f"```python\n{code}```" in text


def test_a_plugin_that_does_not_compile_is_one_line(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "fixtures" / "plugins"))
    cfg = config.SimConfig.from_dict({"controller": "broken_controllers:Broken", "n_robots": 4},
                                     where="test")  # fmt: skip
    sim = ts.Simulator(cfg, 1)
    sim.reset([1])
    sim.set_controllers(np.zeros((1, 2)), np.zeros((0,)))
    with pytest.raises(config.FieldError, match="controller: plug-in 'broken_controllers:Broken' "
                       "failed to compile") as err:  # fmt: skip
        sim.run(steps=1)
    assert "\n" not in str(err.value) and "no_such_name" in str(err.value)
