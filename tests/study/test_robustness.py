"""The robustness re-test (study/robustness.py, cli.py `robustness`): best controllers under
sensor noise x robot failures x a field switch on held-out spawns.

One tiny evolved experiment (10 m, 2 runs x 2 generations x 4 candidates x 2 repetitions of
3 s) is made once; every stored number is checked against an independent recomputation with
`evaluate` on the conditions' models, and the study's controllers join through --reference.
"""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest
from helpers import cli

from taichi_swarm.config import RobotFailures, SensorNoise
from taichi_swarm.data import STUDY_CONTROLLERS
from taichi_swarm.sim.evaluate import evaluate
from taichi_swarm.sim.seeds import spawn_seed
from taichi_swarm.study import robustness as rb
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.rundir import best_controllers

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
EXP = ExperimentConfig(name="tiny", arenas=(10.0,), runs=2, repetitions=2, arch=ARCH,
                       de=DEConfig(population=4, generations=2), sim={"duration": 3.0})  # fmt: skip
RC = rb.RobustnessConfig(repetitions=3, noise_levels=(0.0, 2.0), failure_fractions=(0.0, 0.5),
                         switches=("none", "circle_corner"), switch_time=1.5)  # fmt: skip


@pytest.fixture(scope="module")
def exp_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust") / "tiny"
    run_evolution(EXP, out, show_progress=False)
    return out


@pytest.fixture(scope="module")
def result(exp_dir):
    ref = STUDY_CONTROLLERS  # the study's three best controllers
    path = rb.run_robustness(exp_dir, RC, reference=ref, echo=lambda *a: None)
    return rb.read(path), ref


def test_condition_config_scales_the_real_sensors():
    base = EXP.sim_config(10.0)
    assert rb.condition_config(base, RC, 0.0, 0.0, "none") == base
    cfg = rb.condition_config(base, RC, 2.0, 0.5, "circle_corner")
    d, h, g = SensorNoise().sigmas
    assert cfg.noise.sigmas == pytest.approx((2 * d, 2 * h, 2 * g))
    assert cfg.noise.dropout == pytest.approx(2 * SensorNoise().dropout)
    assert cfg.failures == RobotFailures(mode="stop", fraction=0.5, time=0.0)
    assert (cfg.switch_landscape, cfg.switch_time) == ("circle_corner", 1.5)


def test_every_cell_equals_evaluate_on_its_condition(exp_dir, result):
    res, _ = result
    _, best = best_controllers(exp_dir)
    labels = list(res["controller"])
    assert labels == ["ours 10 m", "study 10 m"]  # the study's 30 and 45 m: no such arena here
    assert res["fitness"].shape == (2, 2, 2, 2, 3)
    c = labels.index("ours 10 m")
    seeds = np.array([spawn_seed(EXP.seed, 6, 0, 10_000, 0, r) for r in range(3)], dtype=np.uint64)
    base = EXP.sim_config(10.0)
    for n, lv in enumerate(RC.noise_levels):
        for f, fr in enumerate(RC.failure_fractions):
            for s, sw in enumerate(RC.switches):
                cfg = rb.condition_config(base, RC, lv, fr, sw)
                want = evaluate(cfg, best[10.0].genome[None], best[10.0].reservoir[None],
                                seeds[None], reduce=None)[0]  # fmt: skip
                np.testing.assert_allclose(res["fitness"][c, n, f, s], want, rtol=1e-6)
    # the perturbations do change something
    clean = res["fitness"][c, 0, 0, 0]
    assert not np.allclose(res["fitness"][c, 1, 0, 0], clean)
    assert not np.allclose(res["fitness"][c, 0, 0, 1], clean)


def test_every_dataset_labels_itself(exp_dir, result, tmp_path):
    """CF-style long_name and units on every dataset of robustness.h5, given by the loader as
    `labels`, from the writer's table for a file written before them."""
    import shutil

    from helpers import assert_labelled, strip_labels

    from taichi_swarm.analysis import load_robustness

    names = assert_labelled(exp_dir / "robustness.h5")
    assert {"fitness", "noise", "switch", "controller", "arena", "genome", "gene"} <= names
    labels = load_robustness(exp_dir)["labels"]
    assert labels["arena"] == {"long_name": "arena side of the controller's model", "units": "m"}
    assert labels["fitness"]["units"] == "1" and "units" not in labels["switch"]
    shutil.copy(exp_dir / "robustness.h5", tmp_path / "robustness.h5")
    strip_labels(tmp_path / "robustness.h5")
    assert load_robustness(tmp_path)["labels"] == labels


def test_the_figure_takes_the_file_or_the_dict(exp_dir, result):
    """plot_robustness draws the experiment directory as it draws the dict read from it."""
    from taichi_swarm.analysis import plot_robustness

    res, _ = result

    def drawn(fig):
        return [(ln.get_xdata().tolist(), ln.get_ydata().tolist()) for ax in fig.axes
                for ln in ax.lines]  # fmt: skip

    a, b = drawn(plot_robustness(exp_dir)), drawn(plot_robustness(res))
    np.testing.assert_equal(a, b)
    assert a


def test_statistics_and_table(result):
    res, _ = result
    rows = res["statistics"]
    assert len(rows) == 2 * 8
    clean = [r for r in rows if (r["noise"], r["failure"], r["switch"]) == (0.0, 0.0, "none")]
    assert all(r["relative_change"] == 0.0 and "p_value" not in r for r in clean)
    assert all("p_value" in r for r in rows if r not in clean)
    table = rb.format_table(res, rows)
    assert "| ours 10 m |" in table and "noise x2" in table and "switch circle_corner" in table


def test_cli_keeps_a_finished_file_and_refuses_bad_input(exp_dir, result):
    _, ref = result
    kept = cli("robustness", str(exp_dir), "--reference", str(ref), "--switches", "none")
    assert kept.returncode == 0 and "kept the finished robustness re-test" in kept.stdout
    before = (exp_dir / "robustness.h5").read_bytes()
    bad = [(["--failure-mode", "broken"], "failure_mode"),
           (["--noise-levels", "-1"], "noise_levels"), (["--switches", "nowhere"], "switches"),
           (["--reference", str(exp_dir / "experiment.json"), "--switches", "none"],
            "--reference"),
           ([], "robustness.switch_time")]  # the default 300 s, in evaluations of 3 s  # fmt: skip
    for args, field in bad:
        proc = cli("robustness", str(exp_dir), "--out", str(exp_dir / "x.h5"), *args)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]
        assert len(lines) == 1 and field in lines[0], proc.stderr
    assert (exp_dir / "robustness.h5").read_bytes() == before
    assert not (exp_dir / "x.h5").exists()
    with h5py.File(exp_dir / "robustness.h5", "r") as f:
        assert f.attrs["kind"] == "robustness" and f["fitness"].shape == (2, 2, 2, 2, 3)


def test_a_switch_or_a_failure_after_the_evaluations_end_is_refused():
    """They were accepted silently: the condition tested nothing."""
    cfg = EXP.sim_config(10.0)  # 3 s evaluations
    rb.check_times(RC, [cfg])  # a switch at 1.5 s, failures at 0 s
    late = [(dict(switch_time=3.0), "robustness.switch_time"),
            (dict(failure_time=3.0), "robustness.failure_time"),
            (dict(duration=1.0), "robustness.switch_time")]  # fmt: skip
    for change, field in late:
        rc = rb.RobustnessConfig(**{**RC.to_dict(), **change})
        with pytest.raises(ValueError, match=f"^{field}: expected a time before the end of the "
                           "re-test's evaluations \\(duration = [13] s\\)"):  # fmt: skip
            rb.check_times(rc, [cfg])
    rb.check_times(rb.RobustnessConfig(**{**RC.to_dict(), "switches": ("none",),
                                          "failure_fractions": (0.0,), "switch_time": 9.0,
                                          "failure_time": 9.0}), [cfg])  # fmt: skip
