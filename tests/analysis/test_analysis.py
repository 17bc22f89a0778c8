"""Analysis (taichi_swarm/analysis, docs/model.md §8–10): loaders, the seven figures, the
comparison table, `taichi-swarm report`, `taichi-swarm animate` and the notebooks.

A tiny experiment with its re-tests (arenas 10 and 30 m x 2 runs x 3 generations x 6 candidates,
20 s evaluations; crossval and scalability with 4 repetitions, behaviour 2 x 30 s) is made once
in-process. The plot functions are checked on small hand-made datasets (counting lines, boxes,
violins, points and labels of the returned Figure); the report, the animation and the notebooks
run on the tiny experiment, the report and the animation through the command line.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import PathCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.image import AxesImage
from matplotlib.quiver import Quiver
from nbclient import NotebookClient

from taichi_swarm import analysis as an
from taichi_swarm import cli
from taichi_swarm.analysis import study_numbers, style
from taichi_swarm.analysis.figures_behaviour import order_peaks
from taichi_swarm.config import SimConfig
from taichi_swarm.study import rundir
from taichi_swarm.study.behaviour import record_behaviour
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.optimisers.de import DEConfig
from taichi_swarm.study.retests import run_retest

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
REPO = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
FIGURES = (
    "landscape",
    "efficacy",
    "flexibility",
    "scalability",
    "collective_behaviour",
    "collisions",
    "trajectories",
)
PNG, PDF, GIF = b"\x89PNG\r\n\x1a\n", b"%PDF-", (b"GIF87a", b"GIF89a")
QUIET = lambda *a, **k: None  # noqa: E731


def cli_run(*args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("taichi-swarm")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "taichi_swarm.cli"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("analysis") / "tiny"
    exp = ExperimentConfig(
        name="tiny",
        arenas=(10.0, 30.0),
        runs=2,
        repetitions=2,
        arch=ARCH,
        de=DEConfig(population=6, generations=3),
        sim={"duration": 20.0},
    )
    run_evolution(exp, out, show_progress=False)
    run_retest(
        "crossval", out, RetestConfig.load("crossval", repetitions=4, duration=20.0), echo=QUIET
    )
    run_retest(
        "scalability",
        out,
        RetestConfig.load("scalability", repetitions=4, duration=20.0, sizes=(5, 14)),
        echo=QUIET,
    )
    record_behaviour(out, RetestConfig.load("behaviour", repetitions=2, duration=30.0), echo=QUIET)
    return out


def partial_copy(src: Path, dst: Path) -> Path:
    """The experiment without its re-tests."""
    ignore = shutil.ignore_patterns("crossval.h5", "scalability.h5", "behaviour.h5", "report")
    return Path(shutil.copytree(src, dst, ignore=ignore))


# Hand-made datasets -------------------------------------------------------------------------
def evolution_ds(arenas=(10.0, 30.0, 45.0), runs=4, gens=5, seed=0) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    best = np.maximum.accumulate(rng.uniform(0.1, 0.5, (len(arenas), runs, gens)), axis=2)
    return xr.Dataset(
        {"best_fitness": (("arena", "run", "generation"), best)},
        coords={"arena": list(arenas), "run": np.arange(runs), "generation": np.arange(gens)},
        attrs={"duration": 20.0},
    )


def retest_ds(axis: str, values, shift: np.ndarray, reps=10, seed=1) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    fit = 0.3 + shift[:, :, None] + rng.normal(0, 0.01, (*shift.shape, reps))
    return xr.Dataset(
        {"fitness": (("controller_arena", axis, "repetition"), fit)},
        coords={
            "controller_arena": [10.0, 30.0, 45.0][: shift.shape[0]],
            axis: list(values),
            "repetition": np.arange(reps),
        },
    )


def behaviour_ds(arena: float, T=600, N=6, reps=2, seed=2) -> xr.Dataset:
    """Five clear order peaks (at 10, 20, 30, 40, 50 s) and a swarm drifting to the centre."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.1
    order = 0.2 + sum(0.6 * np.exp(-(((t - c) / 1.5) ** 2)) for c in (10, 20, 30, 40, 50))
    order = np.tile(order, (reps, 1)).astype(np.float32)
    start = np.array([arena / 2, arena * 0.9]) + rng.uniform(-1, 1, (reps, 1, N, 2))
    pos = start + (np.array([arena / 2, arena / 2]) - start) * (t[None, :, None, None] / t[-1])
    cfg = SimConfig(arena_size=arena, duration=T * 0.1, n_robots=N)
    return xr.Dataset(
        {
            "positions": (("repetition", "time", "robot", "xy"), pos.astype(np.float32)),
            "headings": (("repetition", "time", "robot"), rng.uniform(-np.pi, np.pi, (reps, T, N))),
            "mean_field": (("repetition", "time"), np.tile(np.linspace(0.2, 0.6, T), (reps, 1))),
            "order": (("repetition", "time"), order),
            "collisions": (("repetition", "time"), rng.integers(0, 4, (reps, T))),
            "fitness": (("repetition",), np.full(reps, 0.4)),
        },
        coords={"time": t, "repetition": np.arange(reps)},
        attrs={"sim_config_json": cfg.to_json()},
    )


def texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


# Loaders ------------------------------------------------------------------------------------
def test_loaders_read_the_experiment(experiment):
    evo = an.load_evolution(experiment)
    assert evo.best_fitness.dims == ("arena", "run", "generation")
    assert evo.best_fitness.shape == (2, 2, 3) and list(evo.arena.values) == [10.0, 30.0]
    assert np.all(np.diff(evo.best_fitness.values, axis=2) >= 0)  # best so far
    cv, sc = an.load_crossval(experiment), an.load_scalability(experiment / "scalability.h5")
    assert cv.fitness.dims == ("controller_arena", "test_arena", "repetition")
    assert cv.fitness.shape == (2, 2, 4) and len(cv.attrs["statistics"]) == 2
    assert sc.fitness.shape == (2, 2, 4) and list(sc.n_robots.values) == [5, 14]
    assert an.behaviour_arenas(experiment) == [10.0, 30.0]
    beh = an.load_behaviour(experiment, 30.0)
    assert beh.positions.shape == (2, 300, 14, 2) and beh.order.shape == (2, 300)
    assert np.allclose(np.diff(beh.time.values), 0.1)


def test_every_file_and_loaded_variable_labels_itself(experiment, tmp_path):
    """CF-style long_name and units on every dataset of crossval.h5, scalability.h5 and
    behaviour.h5 (with the behaviour measures too), and on every variable and coordinate the
    loaders give; files written before the labels load with the same ones (the writers'
    tables)."""
    from helpers import assert_dataset_labelled, assert_labelled, strip_labels

    measures = tmp_path / "measures.h5"
    rc = RetestConfig.load("behaviour", repetitions=1, duration=2.0, measures=True,
                           arenas=(10.0,))  # fmt: skip
    record_behaviour(experiment, rc, out=measures, echo=QUIET)
    names = {k: assert_labelled(experiment / f"{k}.h5")
             for k in ("crossval", "scalability", "behaviour")}  # fmt: skip
    assert {"fitness", "test_arena", "controller_arena", "reservoir", "hidden"} <= names["crossval"]
    assert {"final_positions", "n_robots", "robot", "xy"} <= names["scalability"]
    assert {"arena10/positions", "arena30/period", "arena10/seeds"} <= names["behaviour"]
    assert {"arena10/alignment", "arena10/n_groups", "arena10/robot_field"} <= assert_labelled(
        measures)  # fmt: skip
    loaded = {
        "crossval": an.load_crossval(experiment),
        "scalability": an.load_scalability(experiment),
        "behaviour": an.load_behaviour(experiment, 10.0),
        "measures": an.load_behaviour(measures, 10.0),
        "evolution": an.load_evolution(experiment),
    }
    for ds in loaded.values():
        assert_dataset_labelled(ds)
    beh, cv = loaded["behaviour"], loaded["crossval"]
    assert (beh.time.attrs["units"], beh.positions.attrs["units"]) == ("s", "m")
    assert beh.headings.attrs["units"] == "rad" and beh.order.attrs["units"] == "1"
    assert cv.test_arena.attrs["units"] == "m" and cv.fitness.attrs["units"] == "1"
    assert "alignment" in loaded["measures"] and "robot_field" in loaded["measures"]
    assert loaded["scalability"].n_robots.attrs["long_name"] == "swarm size N"
    ax = beh.order.isel(repetition=0).plot()[0].axes  # xarray labels the axes itself
    assert ax.get_xlabel() == "time since the spawn [s]" and ax.get_ylabel().endswith("[1]")
    # files from before the labels: the loaders give the same labels, from the tables
    for kind in ("crossval", "scalability", "behaviour"):
        shutil.copy(experiment / f"{kind}.h5", tmp_path / f"{kind}.h5")
        strip_labels(tmp_path / f"{kind}.h5")
    shutil.copy(measures, tmp_path / "old_measures.h5")
    strip_labels(tmp_path / "old_measures.h5")
    old = {"crossval": an.load_crossval(tmp_path), "scalability": an.load_scalability(tmp_path),
           "behaviour": an.load_behaviour(tmp_path, 10.0),
           "measures": an.load_behaviour(tmp_path / "old_measures.h5", 10.0)}  # fmt: skip
    for kind, ds in old.items():
        for name, var in ds.variables.items():
            assert var.attrs == loaded[kind][name].attrs, (kind, name)


def test_loader_errors_name_the_option(experiment, tmp_path):
    with pytest.raises(ValueError, match="RUNS_DIR: no such directory"):
        an.load_evolution(tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"--arena: 12 m is not recorded .*arenas: 10, 30"):
        an.load_behaviour(experiment, 12.0)
    with pytest.raises(an.MissingData, match="crossval"):
        an.load_crossval(partial_copy(experiment, tmp_path / "partial"))


# Figures on hand-made data ------------------------------------------------------------------
def test_field_image_of_a_changing_field():
    """Figures draw a changing field as the robots sense it: the first map at t = 0, the
    switched and moved one later (the static field's image is unchanged)."""
    from taichi_swarm.analysis.figures_behaviour import field_grids, field_image
    from taichi_swarm.sim import landscapes

    static = SimConfig()
    cfg = static.replace(switch_landscape="linear_falling", switch_time=5.0, field_motion="line",
                         field_speed=0.1)  # fmt: skip
    view = ((-1.0, 11.0), (-1.0, 11.0))
    first = field_image(static, *view, resolution=60)
    np.testing.assert_array_equal(field_image(cfg, *view, resolution=60), first)
    later = field_image(cfg, *view, resolution=60, period=80, grids=field_grids(cfg))
    xs = np.linspace(-1.0, 11.0, 60)
    pts = np.stack(np.meshgrid(xs, xs), axis=-1) - [0.8, 0.0]  # moved 0.8 m along +x by 8 s
    np.testing.assert_array_equal(later, landscapes.sample(cfg, landscapes.switch_grid(cfg), pts))
    assert not np.array_equal(later, first)


def test_landscape():
    fig = an.plot_landscape([SimConfig(arena_size=10.0), SimConfig(arena_size=30.0)])
    panels = [ax for ax in fig.axes if ax.get_images()]
    assert len(panels) == 2 and len(fig.axes) == 3  # two arenas and the colour bar
    for ax, L in zip(panels, (10.0, 30.0), strict=True):
        assert ax.get_xlabel() == "x (m)" and ax.get_title() == f"{L:g} m arena"
        assert len(ax.patches) == 3  # spawn ring, spawn box, arena edge
        ring, box = ax.patches[0], ax.patches[1]
        assert ring.get_radius() == pytest.approx(0.4 * L) and ring.center == (L / 2, L / 2)
        assert box.get_width() == pytest.approx(3.0) and box.get_height() == pytest.approx(3.0)
        image = ax.get_images()[0].get_array()
        assert image.max() == pytest.approx(255.0, abs=10) and image.min() == 0
    assert panels[0].get_ylabel() == "y (m)" and "G" in fig.axes[2].get_ylabel()
    edge = panels[0].patches[2].get_edgecolor()
    assert edge == pytest.approx(to_rgba(style.arena_colour(10.0)))


def test_efficacy():
    evo = evolution_ds()
    fig = an.plot_efficacy(evo, show_study=False)
    (ax,) = fig.axes
    assert len(ax.lines) == 3 and len(ax.collections) == 3  # mean line and sd band per arena
    assert ax.get_xlabel() == "generation" and "fitness" in ax.get_ylabel()
    for line, arena in zip(ax.lines, (10.0, 30.0, 45.0), strict=True):
        assert np.allclose(line.get_ydata(), evo.best_fitness.sel(arena=arena).mean("run"))
        assert line.get_color() == style.arena_colour(arena)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["10 m (4 runs)", "30 m (4 runs)", "45 m (4 runs)"]
    # the study's logged mean best-so-far (dashed, 30 runs) over the same generations
    fig = an.plot_efficacy(evo)
    study = [ln for ln in fig.axes[0].lines if ln.get_linestyle() == "--"]
    assert len(study) == 3 and len(fig.axes[0].collections) == 6
    curves = study_numbers.study_curves()
    assert np.allclose(study[0].get_ydata(), curves[10.0]["best_so_far_mean"][:5])
    assert study[0].get_ydata()[0] == pytest.approx(0.269, abs=5e-4)  # docs/model.md §9
    # Once the runs reach the study's 100 generations, the paper text's final mean ± sd too.
    fig = an.plot_efficacy(evolution_ds(gens=100))
    assert len(fig.axes[0].containers) == 3
    # generations are whole numbers: no tick at 0.5 on 5 generations
    (ax,) = an.plot_efficacy(evolution_ds(gens=5), show_study=False).axes
    ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks)


def test_flexibility_boxes_means_and_marks():
    shift = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # 10 m ctrl best home
    fig = an.plot_flexibility(retest_ds("test_arena", [10.0, 30.0, 45.0], shift))
    assert len(fig.axes) == 3
    for ax in fig.axes:
        assert ax.get_xlabel() == "test arena"
        assert len(ax.patches) == 3  # one box per test arena
        means = [ln for ln in ax.lines if ln.get_color() == style.MEAN_COLOUR]
        assert len(means) == 1 and len(means[0].get_xdata()) == 3
    assert fig.axes[0].get_ylabel() == "fitness F (0–1)"
    assert [t.get_text() for t in fig.axes[0].texts] == ["***", "***"]  # 10 reps, clear gap
    assert set(texts(fig)[2:]) <= {"ns", "*"}
    means = [ln for ln in fig.axes[0].lines if ln.get_color() == style.MEAN_COLOUR][0]
    assert means.get_ydata()[0] == pytest.approx(0.5, abs=0.01)


def test_flexibility_uses_the_files_p_values():
    ds = retest_ds("test_arena", [10.0, 30.0], np.zeros((2, 2)))
    ds.attrs["statistics"] = [
        {"controller_arena": 10.0, "own": 10.0, "other": 30.0, "p_value": 0.004}
    ]
    fig = an.plot_flexibility(ds)
    assert [t.get_text() for t in fig.axes[0].texts] == ["**"]


def test_marks_are_the_tables_p_values():
    """The brackets mark exactly the rows the re-test file stores and its table prints (one
    reader, `retests.comparisons`): here p = 0.033 for N = 10 (the experiment's own N, not 14)
    against N = 5, although the made-up data would give ns."""
    from taichi_swarm.study import retests
    from taichi_swarm.study.stats import significance_mark

    ds = retest_ds("n_robots", [5, 10, 50], np.zeros((1, 3)))
    stats = [{"controller_arena": 10.0, "own": 10, "other": 5, "p_value": 0.033,
              "rank_biserial": 0.4},
             {"controller_arena": 10.0, "own": 10, "other": 50, "p_value": 0.4,
              "rank_biserial": 0.1}]  # fmt: skip
    ds.attrs["statistics"] = stats
    fig = an.plot_scalability(ds)
    assert sorted(t.get_text() for t in fig.axes[0].texts) == ["*", "ns"]
    table = {"fitness": ds.fitness.values, "controller_arena": ds.controller_arena.values,
             "n_robots": ds.n_robots.values}  # fmt: skip
    printed = retests.format_table("scalability", table, stats)
    assert "N=10 vs N=5: Mann-Whitney U p = 0.033" in printed
    # without stored rows the figure computes them as the file would (own N 14 here)
    del ds.attrs["statistics"]
    ds = ds.assign_coords(n_robots=[5, 14, 50])
    marks = [t.get_text() for t in an.plot_scalability(ds).axes[0].texts]
    rows = retests.statistics("scalability", {**table, "n_robots": np.array([5, 14, 50])}, 14)
    assert sorted(marks) == sorted(significance_mark(r["p_value"]) for r in rows)


def test_scalability_violins_points_and_means():
    shift = np.array([[0.0, 0.1, -0.05], [0.0, 0.0, 0.0]])
    ds = retest_ds("n_robots", [5, 14, 50], shift, reps=8)
    ds.fitness[1, 2] = 0.3  # no spread: no violin, but points and mean
    fig = an.plot_scalability(ds)
    assert len(fig.axes) == 2
    for ax, n_violins in zip(fig.axes, (3, 2), strict=True):
        assert ax.get_xlabel() == "swarm size N (robots)"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["5", "14", "50"]
        violins = [c for c in ax.collections if isinstance(c, PolyCollection)]
        points = [c for c in ax.collections if isinstance(c, PathCollection)]
        assert len(violins) == n_violins
        assert len(points) == 3 and all(len(p.get_offsets()) == 8 for p in points)
        means = [ln for ln in ax.lines if ln.get_color() == style.MEAN_COLOUR]
        assert len(means) == 1 and len(means[0].get_xdata()) == 3
    assert [t.get_text() for t in fig.axes[0].texts] == ["***", "***"]
    assert fig.axes[0].get_ylabel() == "fitness F (0–1)"


def test_order_peaks_finds_the_five_highest():
    t = np.arange(1000)
    heights = [0.5, 0.9, 0.6, 0.8, 0.7, 0.95, 0.3]
    x = sum(h * np.exp(-(((t - 70 - 140 * k) / 8.0) ** 2)) for k, h in enumerate(heights))
    assert list(order_peaks(x, window=5)) == [210, 350, 490, 630, 770]  # the 5 highest, in order


def test_order_peaks_marks_none_on_a_flat_curve():
    """Φ between 0.43 and 0.45 (issue 20): wiggles are no peaks of order; a peak must stand
    out by 0.05 in Φ, and by a fifth of the curve's range."""
    t = np.arange(600)
    flat = 0.44 + 0.01 * np.sin(t / 7.0)
    assert len(order_peaks(flat, window=5)) == 0
    # small bumps on a curve of large swings are not marked, its big peaks are
    swings = 0.1 + 0.8 * np.exp(-(((t - 300) / 20.0) ** 2)) + 0.06 * np.sin(t / 5.0) ** 8
    assert list(order_peaks(swings, window=5)) == [int(np.argmax(swings))]
    fig = an.plot_collective_behaviour({10.0: behaviour_ds(10.0).assign(
        order=(("repetition", "time"), np.tile(flat.astype(np.float32), (2, 1))))})  # fmt: skip
    (series,) = [ax for ax in fig.axes if ax.get_ylabel().startswith("Φ")]
    assert len(series.lines) == 3 and not series.texts  # no peak marker, no number
    assert "no peak of Φ stands out" in series.get_title(loc="left")
    snaps = [ax for ax in fig.axes if any(isinstance(c, Quiver) for c in ax.collections)]
    assert len(snaps) == 5 and snaps[0].get_title().startswith("t = 0.0 s")


def test_collective_behaviour_peaks_and_snapshots():
    data = {10.0: behaviour_ds(10.0), 30.0: behaviour_ds(30.0)}
    fig = an.plot_collective_behaviour(data, n_peaks=5)
    series = [ax for ax in fig.axes if ax.get_ylabel().startswith("Φ")]
    snaps = [ax for ax in fig.axes if any(isinstance(c, Quiver) for c in ax.collections)]
    assert len(series) == 2 and len(snaps) == 10
    for ax in series:
        assert len(ax.lines) == 3 + 5  # raw Φ, smoothed Φ, f_t, five peak markers
        assert [t.get_text() for t in ax.texts] == ["1", "2", "3", "4", "5"]
        peaks = [ln.get_xdata()[0] for ln in ax.lines[3:]]
        assert peaks == pytest.approx([10, 20, 30, 40, 50], abs=0.3)
    assert series[-1].get_xlabel() == "time (s)"
    assert [t.get_text() for t in series[0].get_legend().get_texts()][2].startswith("mean field")
    for ax in snaps:
        (q,) = [c for c in ax.collections if isinstance(c, Quiver)]
        assert q.N == 6 and ax.get_images()
    assert snaps[0].get_title().startswith("1: t = 10.")


def test_collisions():
    data = {10.0: behaviour_ds(10.0), 30.0: behaviour_ds(30.0), 45.0: behaviour_ds(45.0)}
    fig = an.plot_collisions(data)
    (ax,) = fig.axes
    assert len(ax.lines) == 3 and len(ax.collections) == 3
    assert ax.get_xlabel() == "time (s)" and ax.get_ylabel() == "colliding pairs (count)"
    assert [ln.get_color() for ln in ax.lines] == [style.arena_colour(a) for a in (10, 30, 45)]


def test_trajectories():
    data = {10.0: behaviour_ds(10.0, N=6), 30.0: behaviour_ds(30.0, N=6)}
    fig = an.plot_trajectories(data)
    panels = [ax for ax in fig.axes if ax.get_xlabel() == "x (m)"]
    assert len(panels) == 2
    for ax in panels:
        assert isinstance(ax.get_images()[0], AxesImage)
        paths = [ln for ln in ax.lines if ln.get_marker() in ("None", "", None)]
        starts = [ln for ln in ax.lines if ln.get_marker() == "s" and ln.get_mfc() == "black"]
        ends = [ln for ln in ax.lines if ln.get_marker() == "s" and ln.get_mfc() == "white"]
        assert len(paths) == 6 and len(starts) == 1 and len(ends) == 1
        assert len(starts[0].get_xdata()) == 6 and len(ends[0].get_xdata()) == 6
    assert panels[0].get_ylabel() == "y (m)"


def test_comparison_table():
    shift = np.array([[0.2, 0.0], [0.0, 0.1]])
    md = an.comparison_table(
        evolution=evolution_ds(gens=100),
        crossval=retest_ds("test_arena", [10.0, 30.0], shift),
        scalability=retest_ds("n_robots", [5, 14, 50], np.array([[0.0, 0.1, 0.0]] * 2)),
        behaviour={10.0: behaviour_ds(10.0)},
    )
    lines = md.splitlines()
    assert lines[0].startswith("| quantity | this experiment | study")
    assert all(ln.startswith("|") and ln.endswith("|") for ln in lines)
    # like with like: the study's logged best-so-far after 100 generations, with Mann-Whitney
    assert "0.536 ± " in md and "0.467 ± " in md and "0.392 ± " in md
    assert md.count("Mann–Whitney p = ") == 3 and "paper's text 0.46" in md
    assert "N = 14" in md and "not available" not in md
    empty = an.comparison_table()
    assert empty.count("not available") == 4


# Report, animation and notebooks on the tiny experiment -------------------------------------
def test_report_cli_writes_every_figure(experiment):
    proc = cli_run("report", str(experiment))
    assert proc.returncode == 0, proc.stderr
    out = experiment / "report"
    for name in FIGURES:
        png, pdf = (out / f"{name}.png").read_bytes(), (out / f"{name}.pdf").read_bytes()
        assert png.startswith(PNG) and pdf.startswith(PDF), name
        assert len(png) > 5000 and len(pdf) > 5000, name
    md = (out / "report.md").read_text()
    assert "| quantity | this experiment |" in md and "![efficacy](efficacy.png)" in md
    assert "## Flexibility" in md and "## Collective behaviour" in md
    assert "warning" not in proc.stderr
    # no robustness.h5, ratios.h5 or adaptive.h5: not drawn, and not named either
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(FIGURES)
    assert "robustness" not in md.lower() and "adaptive" not in md.lower()
    # the experiment's manifest lists every file its commands wrote, the report's too
    present = {p.relative_to(experiment).as_posix() for p in experiment.rglob("*") if p.is_file()}
    assert set(rundir.manifest(experiment)) == present


def test_report_skips_missing_data_with_one_line_warnings(experiment, tmp_path):
    part = partial_copy(experiment, tmp_path / "partial")
    proc = cli_run("report", str(part))
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warned) == 5 and all("figure skipped" in ln for ln in warned)
    written = sorted(p.stem for p in (part / "report").glob("*.png"))
    assert written == ["efficacy", "landscape"]
    assert "not available (no crossval.h5)" in (part / "report" / "report.md").read_text()


def test_a_half_finished_experiment_says_so_on_every_figure(experiment, tmp_path, monkeypatch):
    """2 of 3 generations (and re-tests computed before the runs were cut back): every figure
    and report.md say "incomplete", and the re-tests are named stale."""
    from taichi_swarm.analysis import report
    from taichi_swarm.study import runlog

    half = Path(shutil.copytree(experiment, tmp_path / "half", ignore=shutil.ignore_patterns(
        "report")))  # fmt: skip
    for path in sorted(half.glob("arena*/run*.h5")):
        runlog.truncate(path, 2)
    stamped = {}
    real = report.save_figure

    def spy(fig, stem, formats):
        stamped[Path(stem).name] = fig.get_supxlabel()
        return real(fig, stem, formats)

    monkeypatch.setattr(report, "save_figure", spy)
    with pytest.warns(UserWarning) as caught:
        an.write_report(half, formats=("png",), echo=QUIET)
    assert stamped == dict.fromkeys(FIGURES, "incomplete: 2 of 3 generations")
    said = [str(w.message) for w in caught]
    whole = f"report: {half} is incomplete: 2 of 3 generations; every figure and report.md say so"
    assert whole in said
    run0 = half / "arena10/run0.h5"
    assert (f"report: crossval.h5: {run0} changed since crossval.h5 was computed; --overwrite "
            "recomputes it") in said  # fmt: skip
    md = (half / "report" / "report.md").read_text()
    assert md.splitlines()[2].startswith("**Incomplete: 2 of 3 generations.** ")
    assert "- **stale:** behaviour.h5: " in md


def test_incomplete_names_runs_that_could_not_be_read():
    """One run complete and another unreadable read "incomplete: 0 of 10 generations"."""
    from types import SimpleNamespace

    from taichi_swarm.analysis.report import incomplete

    exp = SimpleNamespace(generations=3, arenas=(10.0,), runs=2)
    best = np.full((1, 2, 3), np.nan)
    best[0, 0] = [0.1, 0.2, 0.3]
    evo = xr.Dataset(
        {
            "best_fitness": (("arena", "run", "generation"), best),
            "status": (("arena", "run"), np.array([["complete", "missing"]])),
        }
    )
    assert incomplete(evo, exp) == ("incomplete: 1 of 2 runs missing or unreadable; the other "
                                    "holds all 3 generations")  # fmt: skip
    best[0, 0, 2] = np.nan
    assert incomplete(evo, exp).endswith("; the other holds 2 of 3 generations")
    assert incomplete(None, exp) == "incomplete: 2 of 2 runs missing or unreadable"
    evo["status"][:] = [["complete", "running"]]
    best[0, 1] = best[0, 0] = [0.1, 0.2, 0.3]
    assert incomplete(evo, exp) == "incomplete: 1 run not marked complete"
    evo["status"][:] = [["complete", "complete"]]
    assert incomplete(evo, exp) is None


def test_a_report_with_a_fifo_and_an_unreadable_run_says_so(experiment, tmp_path):
    """report hung on a FIFO in place of a run file; with one run unreadable it said
    "incomplete: 0 of 3 generations"."""
    from helpers import fifo

    part = partial_copy(experiment, tmp_path / "part")
    (part / "arena30/run1.h5").write_bytes(b"not HDF5")
    with fifo(part / "arena10/run1.h5") as state:
        with pytest.warns(UserWarning) as caught:
            an.write_report(part, formats=("png",), echo=QUIET)
    assert not state["blocked"]
    note = "incomplete: 2 of 4 runs missing or unreadable; the others hold all 3 generations"
    assert f"report: {part} is {note}; every figure and report.md say so" in [
        str(w.message) for w in caught]  # fmt: skip
    assert f"**{note[0].upper()}{note[1:]}.**" in (part / "report" / "report.md").read_text()


def test_a_report_names_each_run_file_it_skipped(experiment, tmp_path):
    """report said only "1 of 4 runs missing or unreadable" for a FIFO or a foreign run file
    in place of a run (its loaders' lines, which name the file and why, were silenced; summary
    names it): each skipped file is named once, as summary names it."""
    from helpers import fifo

    part = partial_copy(experiment, tmp_path / "part")
    pipe, foreign = part / "arena10/run1.h5", part / "arena30/run1.h5"
    foreign.unlink()
    foreign.symlink_to(part / "arena30/run0.h5")  # run 0 as run 1
    with fifo(pipe) as state:
        with pytest.warns(UserWarning) as caught:
            an.write_report(part, formats=("png",), echo=QUIET)
    assert not state["blocked"]
    said = [str(w.message) for w in caught]
    assert said.count(f"{pipe}: not a regular file (a FIFO); skipped") == 1, said
    assert [s for s in said if s.startswith(f"{foreign}: not run 1 of this experiment")] == [
        f"{foreign}: not run 1 of this experiment (it is run 0; its reservoir is another); "
        "skipped"]  # fmt: skip


def test_report_bad_dir_is_a_one_line_error(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: RUNS_DIR: no such directory")


def test_animate_cli_writes_a_gif(experiment, tmp_path):
    from PIL import Image

    out = tmp_path / "swarm.gif"
    proc = cli_run(
        "animate",
        str(experiment / "behaviour.h5"),
        "--arena",
        "30",
        "--out",
        str(out),
        "--every",
        "30",
        "--fps",
        "10",
        "--trail",
        "5",
        "--repetition",
        "1",
    )
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:6] in GIF and out.stat().st_size > 5000
    with Image.open(out) as im:
        assert im.n_frames == 10 and im.info["duration"] == 100


def test_animate_takes_a_run_in_memory(tmp_path):
    """The arrays of Simulator.run(record=True) animate as a behaviour file does: one frame
    per `every` recorded rows; bad arguments name the field."""
    from PIL import Image

    import taichi_swarm as ts
    from taichi_swarm.config import FieldError

    cfg = ts.SimConfig(n_robots=6, arena_size=10.0, duration=6.0)
    sim = ts.Simulator(cfg, 2)
    sim.reset(np.array([3, 4]))
    rng = np.random.default_rng(0)
    sim.set_controllers(rng.uniform(-2, 2, (2, 18)), rng.uniform(-1, 1, (9, 9)))
    run = sim.run(record=True, record_every=2)  # 60 periods, 30 rows
    out = an.animate(run, out=tmp_path / "run.gif", cfg=cfg, repetition=1, every=3,
                     record_every=2, fps=10)  # fmt: skip
    with Image.open(out) as im:
        assert im.n_frames == 10
    with pytest.raises(FieldError, match="^cfg: expected the SimConfig"):
        an.animate(run, out=tmp_path / "x.gif")
    with pytest.raises(FieldError, match=r"^repetition: expected a swarm index in 0\.\.1"):
        an.animate(run, out=tmp_path / "x.gif", cfg=cfg, repetition=2, record_every=2)
    with pytest.raises(FieldError, match=r"^record_every: expected the run's record_every \(30 "
                       r"rows recorded of 60 periods\), got 1"):  # fmt: skip
        an.animate(run, out=tmp_path / "x.gif", cfg=cfg)


def recorded_again(experiment: Path, arena: float, record_every: int = 1):
    """(RunOutput, SimConfig): the recording of `arena` in behaviour.h5 made again in memory,
    through Simulator.run(record=True), with its SimConfig, controller and spawns."""
    import h5py

    import taichi_swarm as ts

    with h5py.File(experiment / "behaviour.h5", "r") as f:
        g = f[f"arena{arena:g}"]
        cfg = SimConfig.from_dict(json.loads(g.attrs["sim_config_json"]))
        seeds, genome, reservoir = g["seeds"][()], g["genome"][()], g["reservoir"][()]
    sim = ts.Simulator(cfg, len(seeds))
    sim.reset(seeds)
    sim.set_controllers(np.repeat(genome[None], len(seeds), axis=0), reservoir)
    return sim.run(record=True, record_every=record_every), cfg


def drawn(fig) -> list[tuple]:
    """What a figure draws: every line's (x, y) and every quiver's offsets and directions."""
    out = [(ln.get_xdata(), ln.get_ydata()) for ax in fig.axes for ln in ax.lines]
    out += [(q.get_offsets(), q.U, q.V) for ax in fig.axes for q in ax.collections
            if isinstance(q, Quiver)]  # fmt: skip
    return out


def test_behaviour_figures_take_a_run_in_memory(experiment):
    """The RunOutput of Simulator.run(record=True) draws what the behaviour.h5 of the same run
    (model, controller, spawns) draws: the same trajectories, collision curves, order and f_t
    curves and snapshots, through one conversion (`behaviour_from_run`, which `animate` uses);
    with record_every = 3, every third row of them."""
    ds = an.load_behaviour(experiment, 10.0)
    run, cfg = recorded_again(experiment, 10.0)
    mem = an.behaviour_from_run(run, cfg)
    for name in ("positions", "headings", "order", "mean_field", "collisions", "time"):
        np.testing.assert_array_equal(mem[name].values, ds[name].values, err_msg=name)
        assert mem[name].attrs == ds[name].attrs, name  # labelled as the loader labels
    np.testing.assert_allclose(mem.fitness.values, ds.fitness.values, rtol=1e-12)
    for plot in (an.plot_trajectories, an.plot_collisions, an.plot_collective_behaviour):
        from_file, from_run = drawn(plot(ds)), drawn(plot(run, cfg=cfg))
        assert len(from_file) == len(from_run) > 0, plot.__name__
        for a, b in zip(from_file, from_run, strict=True):
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=plot.__name__)
    run3, _ = recorded_again(experiment, 10.0, record_every=3)
    (panel, _) = an.plot_trajectories(run3, cfg=cfg, record_every=3, repetition=1).axes
    paths = [ln for ln in panel.lines if ln.get_marker() in ("None", "", None)]
    assert len(paths) == cfg.n_robots
    np.testing.assert_array_equal(paths[2].get_ydata(), ds.positions.values[1, ::3, 2, 1])
    (ax,) = an.plot_collisions(run3, cfg=cfg, record_every=3).axes
    np.testing.assert_allclose(ax.lines[0].get_xdata(), ds.time.values[::3])


def test_figures_name_a_wrong_source_in_one_line(experiment):
    """Wrong input to a figure is one line naming the argument."""
    ds = an.load_behaviour(experiment, 10.0)
    run, cfg = recorded_again(experiment, 10.0, record_every=2)
    fit = np.zeros((1, 2, 3))
    cases = [
        (an.plot_trajectories, (42,), {}, "^source: expected an experiment directory, a behav"),
        (an.plot_collisions, (run,), {}, "^cfg: expected the SimConfig the run was made with"),
        (an.plot_trajectories, (run,), {"cfg": cfg}, r"^record_every: expected the run's .*150 "
         "rows recorded of 300 periods"),
        (an.plot_trajectories, (run,), {"cfg": cfg, "record_every": 2, "repetition": 2},
         r"^repetition: expected a repetition \(swarm\) index in 0\.\.1, got 2"),
        (an.plot_collective_behaviour, (ds,), {"cfg": cfg}, "^cfg: expected None unless source"),
        (an.plot_collisions, (ds,), {"record_every": 2}, "^record_every: expected 1 unless"),
        (an.plot_collisions, (xr.Dataset(),), {}, "^source: expected a recording Dataset .*"
         "without positions, headings"),
        (an.plot_trajectories, ({10.0: 3},), {}, r"^source\[10\.0\]: expected a load_behaviour"),
        (an.plot_flexibility, (np.zeros(3),), {}, r"^source: expected an experiment directory, "
         r"crossval\.h5.*got array\(\[0\., 0\., 0\.\]\)"),
        (an.plot_flexibility, ({"fitness": fit},), {}, "^source: .*got a mapping without "
         "controller_arena, test_arena"),
        (an.plot_flexibility, (retest_ds("n_robots", [5, 14], np.zeros((1, 2))),), {},
         r"^source: expected a crossval Dataset \(fitness \('controller_arena', 'test_arena'"),
        (an.plot_scalability, ({"fitness": fit, "controller_arena": [10.0], "n_robots": [5]},),
         {}, r"^source: expected fitness of shape \(1, 1, repetitions\)"),
        (an.plot_efficacy, ({10.0: "high"},), {}, r"^source\[10\.0\]: expected best-so-far"),
        (an.plot_efficacy, (np.zeros((2, 3)),), {}, "^source: expected an experiment directory, "
         "load_evolution's Dataset"),
        (an.plot_robustness, ({"fitness": np.zeros(3)},), {}, "^source: expected .*got a dict "
         "without controller, noise"),
        (an.plot_ratios, (5,), {}, r"^source: expected an experiment directory, ratios\.h5"),
        (an.plot_adaptive, ({"fitness": fit, "variant": ["a"], "distance": [0.0]},), {},
         r"^source: expected fitness of shape \(1, 1, repetitions\)"),
    ]  # fmt: skip
    for fn, args, kw, pattern in cases:
        with pytest.raises(ValueError, match=pattern) as caught:
            fn(*args, **kw)
        assert "\n" not in str(caught.value), str(caught.value)


def test_retest_and_efficacy_figures_take_arrays_in_memory():
    """The re-test figures draw a mapping of arrays (what `retests.crossval` returns) as they
    draw the Dataset of the same numbers; plot_efficacy best-so-far curves per arena as
    load_evolution's Dataset of them, shorter and fewer runs padded with NaN."""
    cv = retest_ds("test_arena", [10.0, 30.0], np.array([[0.2, 0.0], [0.0, 0.1]]))
    sc = retest_ds("n_robots", [5, 14, 50], np.array([[0.0, 0.1, -0.05], [0.0, 0.0, 0.0]]))
    for plot, ds, axis in ((an.plot_flexibility, cv, "test_arena"),
                           (an.plot_scalability, sc, "n_robots")):  # fmt: skip
        arrays = {"fitness": ds.fitness.values, "controller_arena": ds.controller_arena.values,
                  axis: ds[axis].values}  # fmt: skip
        a, b = plot(ds), plot(arrays)
        assert texts(a) == texts(b) and len(drawn(a)) == len(drawn(b)) > 0
        for (xa, ya), (xb, yb) in zip(drawn(a), drawn(b), strict=True):
            np.testing.assert_array_equal(xa, xb)
            np.testing.assert_array_equal(ya, yb)
    evo = evolution_ds()
    curves = {float(a): evo.best_fitness.sel(arena=a).values for a in evo.arena.values}
    a, b = an.plot_efficacy(evo, show_study=False), an.plot_efficacy(curves, show_study=False)
    for (xa, ya), (xb, yb) in zip(drawn(a), drawn(b), strict=True):
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(ya, yb)
    ragged = {10.0: [0.1, 0.2, 0.3], 30.0: [[0.1, 0.2, 0.2, 0.4], [0.3, 0.3, np.nan, np.nan]]}
    (ax,) = an.plot_efficacy(ragged, show_study=False).axes
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [0.1, 0.2, 0.3, np.nan])
    np.testing.assert_allclose(ax.lines[1].get_ydata(), [0.2, 0.25, 0.2, 0.4])


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not on PATH")
def test_animate_mp4(experiment, tmp_path):
    out = an.animate(experiment / "behaviour.h5", 10.0, tmp_path / "s.mp4", every=60)
    assert out.stat().st_size > 1000 and out.read_bytes()[4:8] == b"ftyp"


def test_animate_bad_input(experiment, tmp_path, monkeypatch, capsys):
    beh = experiment / "behaviour.h5"
    cases = [
        ((beh, 12.0, tmp_path / "a.gif"), {}, "--arena: 12 m is not recorded"),
        ((beh, 10.0, tmp_path / "a.avi"), {}, "--out: expected a .gif or .mp4"),
        ((tmp_path / "none.h5", 10.0, tmp_path / "a.gif"), {}, "BEHAVIOUR_H5: no such file"),
        ((beh, 10.0, tmp_path / "a.gif"), {"repetition": 2}, "--repetition: .* 0..1"),
        ((beh, 10.0, tmp_path / "a.gif"), {"every": 0}, "--every"),
    ]
    for args, kw, message in cases:
        with pytest.raises(ValueError, match=message):
            an.animate(*args, **kw)
    monkeypatch.setattr("taichi_swarm.analysis.animation.shutil.which", lambda name: None)
    with pytest.raises(ValueError, match="--out: writing .mp4 needs ffmpeg on PATH"):
        an.animate(beh, 10.0, tmp_path / "a.mp4")
    assert cli.main(["animate", str(beh), "--arena", "10", "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: --out: writing .mp4 needs ffmpeg" in err[0]
    assert not list(tmp_path.glob("*.gif")) and not list(tmp_path.glob("*.mp4"))


def test_a_damaged_recording_names_its_file(experiment, tmp_path, capsys):
    """A damaged chunk of behaviour.h5 failed with "error: file system: ..." (HDF5's OSError
    names no file): now the line names it."""
    import h5py

    beh = tmp_path / "behaviour.h5"
    shutil.copy(experiment / "behaviour.h5", beh)
    with h5py.File(beh, "r") as f:
        name = next(iter(f))
        info = f[f"{name}/positions"].id.get_chunk_info(0)
    data = bytearray(beh.read_bytes())
    data[info.byte_offset : info.byte_offset + info.size] = b"\xff" * info.size
    beh.write_bytes(bytes(data))
    arena = SimConfig.from_dict(json.loads(h5py.File(beh, "r")[name].attrs["sim_config_json"]))
    out = tmp_path / "a.gif"
    argv = ["animate", str(beh), "--arena", f"{arena.arena_size:g}", "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: behaviour: {beh} is damaged and cannot "
                                               "be read ("), err  # fmt: skip
    assert not out.exists()


def execute(nb, cwd: Path):
    client = NotebookClient(
        nb, kernel_name="python3", timeout=240, resources={"metadata": {"path": str(cwd)}}
    )
    return client.execute()


def test_notebook_kernel_is_this_python(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import sys; print(sys.executable)")]
    execute(nb, tmp_path)
    printed = nb.cells[0].outputs[0]["text"].strip()
    assert Path(printed).resolve() == Path(sys.executable).resolve()


def test_notebooks_are_committed_without_outputs():
    assert len(NOTEBOOKS) == 5
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, experiment, monkeypatch):
    monkeypatch.setenv("TAICHI_SWARM_EXPERIMENT", str(experiment))
    nb = execute(nbformat.read(path, as_version=4), path.parent)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 1, path.name
