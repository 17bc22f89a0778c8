"""The follow-ups' re-tests of two-group controllers (study/ratios.py, study/adaptive.py, the
`ratios` and `adaptive` commands): every stored cell against `evaluate` on its own model.

Two tiny experiments share a seed: a two-group one (4 robots in groups [2, 2]) and a
homogeneous one (4 robots), 10 m, 2 runs x 2 generations x 4 candidates x 2 repetitions of 3 s.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from helpers import cli

from taichi_swarm.sim.evaluate import evaluate
from taichi_swarm.sim.seeds import spawn_seed
from taichi_swarm.study import adaptive as ad
from taichi_swarm.study import ratios as rt
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.rundir import best_controllers

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
SIM = {"duration": 3.0, "n_robots": 4}
HETERO = ExperimentConfig(name="het", arenas=(10.0,), runs=2, repetitions=2, arch=ARCH,
                          de=DEConfig(population=4, generations=2),
                          sim={**SIM, "groups": [2, 2]})  # fmt: skip
HOMO = HETERO.replace(name="hom", sim=dict(SIM))


def held_out(purpose: int, d: int, reps: int) -> np.ndarray:
    """docs/model.md §6 keys (purpose, 0, 10 m in mm, distance index, repetition), written out."""
    return np.array([spawn_seed(HETERO.seed, purpose, 0, 10_000, d, r) for r in range(reps)],
                    dtype=np.uint64)  # fmt: skip


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("followups")
    for exp in (HETERO, HOMO):
        run_evolution(exp, root / exp.name, show_progress=False)
    return root / "het", root / "hom"


def test_group_sizes_follow_the_follow_up():
    assert [rt.group_sizes(10, r) for r in (0, 0.25, 0.5, 0.75, 1)] == [
        (0, 10), (2, 7), (5, 5), (7, 2), (10, 0),
    ]  # fmt: skip


def test_ratios_cells_equal_evaluate(dirs):
    het, _ = dirs
    rc = rt.RatiosConfig(repetitions=2, ratios=(0.0, 0.5, 1.0), distances=(0.0, 1.0))
    res = rt.read(rt.run_ratios(het, rc, echo=lambda *a: None))
    _, best = best_controllers(het)
    ctl = best[10.0]
    assert res["fitness"].shape == (1, 3, 2, 2)
    assert res["group_sizes"][0].tolist() == [[0, 4], [2, 2], [4, 0]]
    base = HETERO.sim_config(10.0)
    for d, s in enumerate(rc.distances):
        seeds = held_out(7, d, 2)
        for i, r in enumerate(rc.ratios):
            n0, n1 = rt.group_sizes(4, r)
            cfg = base.replace(n_robots=n0 + n1, groups=(n0, n1),
                               spawn_distance=base.spawn_distance * s)  # fmt: skip
            want = evaluate(cfg, ctl.genome[None], ctl.reservoir[None], seeds[None], reduce=None)
            np.testing.assert_allclose(res["fitness"][0, i, d], want[0], rtol=1e-6)
    own = [row for row in res["statistics"] if row["own"] == 0.5]
    assert len(own) == 2 * 2  # each other mix at each distance against the evolved one
    assert "best mix per distance" in rt.format_table(res)


def test_ratios_and_adaptive_files_label_themselves(dirs, tmp_path):
    """CF-style long_name and units on every dataset of ratios.h5 and adaptive.h5 (written by
    the tests above), given by the loaders as `labels`, from the writers' tables for files
    written before them."""
    import shutil

    from helpers import assert_labelled, strip_labels

    from taichi_swarm.analysis import load_adaptive, load_ratios

    het, hom = dirs
    if not (het / "ratios.h5").exists():
        rt.run_ratios(het, rt.RatiosConfig(repetitions=1, ratios=(0.5,), distances=(1.0,)),
                      echo=lambda *a: None)  # fmt: skip
    if not (het / "adaptive.h5").exists():
        ad.run_adaptive(het, hom, ad.AdaptiveConfig(repetitions=1, distances=(1.0,)),
                        echo=lambda *a: None)  # fmt: skip
    assert {"group_sizes", "ratio", "distance", "reservoir", "group"} <= assert_labelled(
        het / "ratios.h5")  # fmt: skip
    assert {"variant", "distance", "seeds"} <= assert_labelled(het / "adaptive.h5")
    for kind, load in (("ratios", load_ratios), ("adaptive", load_adaptive)):
        labels = load(het)["labels"]
        assert labels["fitness"]["units"] == "1" and labels["distance"]["long_name"]
        shutil.copy(het / f"{kind}.h5", tmp_path / f"{kind}.h5")
        strip_labels(tmp_path / f"{kind}.h5")
        assert load(tmp_path)["labels"] == labels, kind
    # the figures take the file (its directory) as they take the dict read from it
    from taichi_swarm.analysis import plot_adaptive, plot_ratios

    def drawn(fig):
        lines = [(ln.get_xdata().tolist(), ln.get_ydata().tolist()) for ax in fig.axes
                 for ln in ax.lines]  # fmt: skip
        return lines, [t.get_text() for ax in fig.axes for t in ax.texts]

    np.testing.assert_equal(drawn(plot_ratios(het)), drawn(plot_ratios(load_ratios(het))))
    a, b = plot_adaptive(het / "adaptive.h5"), plot_adaptive(load_adaptive(het))
    np.testing.assert_equal(drawn(a), drawn(b))
    assert drawn(a)[0]


def test_ratios_refuses_a_homogeneous_experiment(dirs):
    _, hom = dirs
    proc = cli("ratios", str(hom), "--repetitions", "1")
    assert proc.returncode == 2 and "two-group" in proc.stderr and "Traceback" not in proc.stderr


def test_adaptive_rows_equal_evaluate(dirs):
    het, hom = dirs
    rc = ad.AdaptiveConfig(repetitions=2, distances=(0.5, 1.0))
    res = ad.read(ad.run_adaptive(het, hom, rc, echo=lambda *a: None))
    assert list(res["variant"]) == list(ad.VARIANTS) and res["fitness"].shape == (4, 2, 2)
    _, bh = best_controllers(het)
    _, bb = best_controllers(hom)
    cfgs = ad.variant_configs(HETERO.sim_config(10.0), HOMO.sim_config(10.0))
    for d, s in enumerate(rc.distances):
        seeds = held_out(8, d, 2)
        for v, name in enumerate(ad.VARIANTS):
            ctl = bb[10.0] if name == "homogeneous" else bh[10.0]
            cfg = cfgs[name].replace(spawn_distance=cfgs[name].spawn_distance * s)
            want = evaluate(cfg, ctl.genome[None], ctl.reservoir[None], seeds[None], reduce=None)
            np.testing.assert_allclose(res["fitness"][v, d], want[0], rtol=1e-6)
    assert len(res["statistics"]) == 2 * 2 * 2
    proc = cli("adaptive", str(het), "--baseline", str(het), "--out", str(het / "x.h5"))
    assert proc.returncode == 2 and "expected 1" in proc.stderr and not (het / "x.h5").exists()
