"""calibrate: statistics, loss, the logged-data reader, the config, and an end-to-end fit that
recovers a known wheel efficiency from synthetic logs (and replays its log on a rerun)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.study import calibrate as cal


def test_statistics_by_hand():
    f = np.array([[[0.1, 0.3], [0.2, 0.6]], [[0.5, 0.1], [0.4, 0.4]]])  # (runs 2, G 2, P 2)
    s = cal.statistics(f)
    assert s["mean"] == pytest.approx([0.25, 0.4])
    assert s["sd"] == pytest.approx(
        [np.std([0.1, 0.3, 0.5, 0.1], ddof=1), np.std([0.2, 0.6, 0.4, 0.4], ddof=1)]
    )
    assert s["best"] == pytest.approx([(0.3 + 0.5) / 2, (0.6 + 0.4) / 2])


def test_loss_in_tolerances():
    logged = {10.0: {"mean": np.array([0.2]), "sd": np.array([0.1]), "best": np.array([0.3])}}
    ours = {10.0: {"mean": np.array([0.225]), "sd": np.array([0.1]), "best": np.array([0.22])}}
    total, worst = cal.loss(ours, logged)
    assert total == pytest.approx(1.0 + 0.0 + 4.0) and worst == pytest.approx(2.0)


def write_study(path, genomes, reservoirs, fitness, runs, gens, arena=10.0):
    with h5py.File(path, "w") as f:
        f.attrs["runs"], f.attrs["generations_with_genomes"] = runs, gens
        g = f.create_group(f"arena{arena:g}")
        g.attrs["arena_size"] = arena
        g["genomes"], g["genome_fitness"], g["reservoir"] = genomes, fitness, reservoirs


def test_reader_names_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="STUDY_H5: no such file"):
        cal.load_logged(tmp_path / "none.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        cal.load_logged(bad)
    short = tmp_path / "short.h5"
    write_study(short, np.zeros((2, 3, 4, 18)), np.zeros((2, 9, 9)), np.zeros((2, 3, 4)),
                runs=[0, 1], gens=[0, 5])  # fmt: skip
    with pytest.raises(ValueError, match="do not match 2 runs x 2 generations"):
        cal.load_logged(short)
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f.attrs["runs"], f.attrs["generations_with_genomes"] = [0], [0]
    with pytest.raises(ValueError, match="holds no arena"):
        cal.load_logged(empty)


@pytest.mark.parametrize(("values", "field"), [
    ({"fit": {"gravity": 1.0}}, "calibrate.fit"),
    ({"fit": {"wheel_efficiency": 3.0}}, "calibrate.fit.wheel_efficiency"),
    ({"fit_runs": [0, 1], "holdout_runs": [1]}, "calibrate.holdout_runs"),
    ({"evaluations": 0}, "calibrate.evaluations"),
    ({"sim": {"n_robots": 0}}, "n_robots"),
])  # fmt: skip
def test_config_errors_name_the_field(values, field):
    with pytest.raises(ValueError, match=field):
        cal.CalibrationConfig(**values)


def test_score_seeds_are_fixed_and_distinct():
    a = cal.score_seeds(1, 10.0, [0, 1], [0, 5], 3, 2)
    assert np.array_equal(a, cal.score_seeds(1, 10.0, [0, 1], [0, 5], 3, 2))
    assert len(np.unique(a)) == a.size and not np.array_equal(
        a, cal.score_seeds(1, 30.0, [0, 1], [0, 5], 3, 2)
    )


def test_a_fit_recovers_a_known_efficiency_and_replays(tmp_path):
    """Synthetic logs: the fitness of random genomes scored here with wheel_efficiency 0.5;
    fitting from 0.9 must come back to about 0.5, and a rerun must simulate nothing."""
    rng = np.random.default_rng(0)
    runs, gens, P = [0, 1, 2], [0, 1], 6
    genomes = rng.uniform(-3, 3, (3, 2, P, 18))
    reservoirs = rng.uniform(-1, 1, (3, 9, 9))
    cc = cal.CalibrationConfig(fit={"wheel_efficiency": 0.9}, sim={"duration": 8.0},
                               fit_runs=(0, 1, 2), holdout_runs=(), evaluations=14,
                               seed=3)  # fmt: skip
    truth = cal.LoggedRuns(10.0, np.array(runs), np.array(gens), genomes, reservoirs,
                           np.zeros((3, 2, P)))  # fmt: skip
    logged = cal.score(cc, {"wheel_efficiency": 0.5}, truth)
    study = tmp_path / "study.h5"
    write_study(study, genomes, reservoirs, logged, runs, gens)
    out = tmp_path / "cal"
    result = cal.calibrate(study, out, cc, echo=lambda s: None)
    assert result["parameters"]["wheel_efficiency"] == pytest.approx(0.5, abs=0.04)
    assert result["sets"]["fit"]["worst"] < 0.5
    assert json.loads((out / "calibration.json").read_text())["parameters"] == result["parameters"]
    assert "| 10 m | 0 |" in (out / "residuals.md").read_text()
    calls = []
    real = cal.score
    try:
        cal.score = lambda *a: calls.append(1) or real(*a)
        again = cal.calibrate(study, out, cc, echo=lambda s: None)
    finally:
        cal.score = real
    assert again["parameters"] == result["parameters"]
    assert len(calls) == 1  # only the final scoring of the fit set; every loss was replayed
    assert ts.SimConfig(**{**cc.sim, **result["parameters"]}).wheel_efficiency < 0.6


FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "study_slice.h5"


def test_logged_fitness_that_is_not_a_number_is_refused(tmp_path):
    """NaN in the logged fitness made every loss NaN, and calibrate exited 0 with "loss nan"."""
    from helpers import cli

    fitness = np.full((2, 2, 3), 0.3)
    fitness[1, 0, 2] = np.nan
    study = tmp_path / "nan.h5"
    write_study(study, np.zeros((2, 2, 3, 18)), np.zeros((2, 9, 9)), fitness, runs=[4, 5],
                gens=[0, 9])  # fmt: skip
    message = (
        f"STUDY_H5: {study} [arena10]: genome_fitness holds 1 values that are not finite "
        "numbers (first at run 5, generation 0, candidate 2); calibration needs every one"
    )
    with pytest.raises(ValueError) as info:
        cal.load_logged(study)
    assert str(info.value) == message
    proc = cli("calibrate", str(study), "--out", str(tmp_path / "cal"), "--quiet")
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [f"error: {message}"]
    assert not (tmp_path / "cal").exists()


KEY = {"study_sha256": "ab" * 32, "parameters": ["wheel_efficiency"], "sim": {"duration": 8.0},
       "fit_runs": [0, 1], "repetitions": 2, "seed": 3, "generations": None}  # fmt: skip


def test_the_log_replays_only_its_own_calibration(tmp_path):
    """The log checked only the parameter names: another config's (other fit runs, another
    duration) or another study file's losses were replayed (eta 0.694 where a fresh fit gave
    0.811). Now it is keyed on them, and a log of another calibration is refused."""
    path = tmp_path / "calibration.h5"
    log = cal.Evaluations(path, ["wheel_efficiency"], KEY)
    log.append(np.array([0.5]), (1.5, 0.7))
    again = cal.Evaluations(path, ["wheel_efficiency"], json.loads(json.dumps(KEY)))
    assert again.lookup(np.array([0.5])) == (1.5, 0.7) and again.lookup(np.array([0.6])) is None
    other = {**KEY, "fit_runs": [0, 1, 2], "sim": {"duration": 20.0}}
    with pytest.raises(ValueError, match=f"^--out: {path} logs the evaluations of another "
                       "calibration \\(fit_runs, sim differ\\); use another --out, or remove "
                       "it to start again$"):  # fmt: skip
        cal.Evaluations(path, ["wheel_efficiency"], other)
    with pytest.raises(ValueError, match="\\(the study file differ\\)"):
        cal.Evaluations(path, ["wheel_efficiency"], {**KEY, "study_sha256": "cd" * 32})
    with h5py.File(path, "a") as f:  # a log of an earlier version: no key
        del f.attrs["key_json"]
    with pytest.raises(ValueError, match="records no key of the calibration it logs"):
        cal.Evaluations(path, ["wheel_efficiency"], KEY)
    key = cal.log_key(cal.CalibrationConfig(), FIXTURE)
    assert len(key["study_sha256"]) == 64 and key["fit_runs"] == list(range(14))


def test_a_foreign_file_as_the_log_is_one_line(tmp_path):
    """A foreign HDF5 (or one without loss_worst) as calibration.h5: KeyError traceback."""
    from helpers import cli

    out = tmp_path / "cal"
    out.mkdir()
    with h5py.File(out / "calibration.h5", "w") as f:
        f.attrs["parameters"] = json.dumps(["wheel_efficiency", "heading_noise"])
        f["x"] = np.zeros((1, 2))
    proc = cli("calibrate", str(FIXTURE), "--out", str(out), "--quiet")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"error: --out: {out / 'calibration.h5'} is not an evaluation log of calibrate (it lacks "
        "loss_worst); use another --out, or remove it to start again"]  # fmt: skip
    (out / "calibration.h5").write_bytes(b"not HDF5")
    with pytest.raises(ValueError, match="is not an evaluation log of calibrate \\(Unable to"):
        cal.Evaluations(out / "calibration.h5", ["wheel_efficiency"], KEY)


def test_a_second_calibration_on_one_out_is_refused_at_once(tmp_path):
    """calibrate took no lock: two on one --out appended to one log and overwrote each other's
    results. The second is refused with one line naming the first, and writes nothing."""
    from helpers import cli

    from taichi_swarm.study.lock import experiment_lock

    out = tmp_path / "cal"
    with experiment_lock(out, "calibrate"):  # the first calibration, as it runs
        before = sorted(p.name for p in out.iterdir())
        proc = cli("calibrate", str(FIXTURE), "--out", str(out), "--quiet")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        [line] = proc.stderr.strip().splitlines()
        assert line.startswith(f"error: {out}: in use by pid ") and "calibrate" in line, line
        assert sorted(p.name for p in out.iterdir()) == before == ["experiment.lock"]
    assert not out.exists()  # the lock made the folder and nothing else came of it


@pytest.mark.parametrize(("dataset", "value"), [("loss_worst", np.nan), ("x", np.inf)])
def test_a_log_holding_values_that_are_not_finite_is_one_line(tmp_path, dataset, value):
    """A NaN loss in the log (a damaged or edited file) was replayed: calibrate exited 0 with
    another fit (wheel_efficiency 0.77 where the log's own calibration gave 0.96) and rewrote
    the log; an infinite x was kept and counted. A loss is always finite: the log is refused."""
    from helpers import cli

    out = tmp_path / "cal"
    path = out / "calibration.h5"
    names = ["wheel_efficiency", "heading_noise"]  # calibrate's defaults, as the CLI runs it
    log = cal.Evaluations(path, names, cal.log_key(cal.CalibrationConfig(), FIXTURE))
    for i in range(3):
        log.append(np.array([0.5 + i / 10, 0.2]), (10.0 - i, 2.0))
    with h5py.File(path, "a") as f:
        f[dataset][1, 0] = value
    before = path.read_bytes()
    what = "x" if dataset == "x" else "loss_worst"
    message = (f"--out: {path} holds values that are not finite numbers ({what} of evaluation "
               "1); a calibration logs only finite ones, so the log is damaged: use another "
               "--out, or remove it to start again")  # fmt: skip
    with pytest.raises(ValueError) as info:
        cal.Evaluations(path, names, cal.log_key(cal.CalibrationConfig(), FIXTURE))
    assert str(info.value) == message
    proc = cli("calibrate", str(FIXTURE), "--out", str(out), "--quiet")
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [f"error: {message}"]
    assert path.read_bytes() == before and sorted(p.name for p in out.iterdir()) == [path.name]


def test_a_replayed_log_of_another_budget_counts_only_this_fit(tmp_path):
    """A rerun with a smaller budget replays the log of the larger one (the loss at a point is
    the same), but calibration.json's `evaluations` said how many the log held (16), not how
    many this calibration asked (8, as a fresh one says)."""
    rng = np.random.default_rng(1)
    genomes, reservoirs = rng.uniform(-3, 3, (1, 1, 3, 18)), rng.uniform(-1, 1, (1, 9, 9))
    study = tmp_path / "study.h5"
    write_study(study, genomes, reservoirs, np.full((1, 1, 3), 0.2), [0], [0])
    cc = cal.CalibrationConfig(fit={"wheel_efficiency": 0.6}, sim={"duration": 2.0},
                               fit_runs=(0,), holdout_runs=(), evaluations=6, seed=3)  # fmt: skip
    quiet = lambda s: None  # noqa: E731
    fresh = cal.calibrate(study, tmp_path / "fresh", cc, echo=quiet)
    out = tmp_path / "cal"
    larger = cal.calibrate(study, out, cc.__class__(**{**cc.to_dict(), "evaluations": 12}),
                           echo=quiet)  # fmt: skip
    replayed = cal.calibrate(study, out, cc, echo=quiet)
    assert replayed == fresh
    assert replayed["evaluations"] == fresh["evaluations"] < larger["evaluations"]
    held = cal.Evaluations(out / "calibration.h5", ["wheel_efficiency"], cal.log_key(cc, study))
    assert len(held.x) >= larger["evaluations"]  # the log keeps both fits' points


PAPER = Path(__file__).resolve().parents[2] / "runs" / "paper.toml"


def slice_deviation(sim: dict) -> dict[str, np.ndarray]:
    """(ours - logged) / tolerance per statistic at generations 0 and 99 of the held-out slice."""
    cc = cal.CalibrationConfig(fit={"wheel_efficiency": 1.0}, sim=sim, fit_runs=(14,),
                               holdout_runs=())  # fmt: skip
    data = cal.load_logged(FIXTURE)[10.0]
    ours, logged = cal.statistics(cal.score(cc, {}, data)), cal.statistics(data.fitness)
    return {k: (ours[k] - logged[k]) / cal.TOLERANCES[k] for k in cal.STATISTICS}


def preset() -> dict:
    from taichi_swarm.study.experiment import ExperimentConfig

    return ExperimentConfig.from_toml(PAPER).sim


@pytest.mark.slow
def test_the_preset_reproduces_the_study_where_kinematics_does_not():
    """The study's own held-out genomes (10 m, runs 14-19, generations 0 and 99) scored with
    runs/paper.toml's model match the fitness Isaac Gym logged for them, within the targets'
    tolerances, and the study's ideal kinematic model does not: this test sees a calibration error.
    (The one statistic that resists is pinned apart below.)"""
    dev = slice_deviation(preset())
    assert np.all(np.abs(dev["mean"]) <= 1.0) and np.all(np.abs(dev["sd"]) <= 1.0), dev
    assert abs(dev["best"][0]) <= 1.0, dev
    kinematic = slice_deviation({"duration": preset().get("duration", 600.0)})
    assert max(np.abs(d).max() for d in kinematic.values()) > 2.0, kinematic


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the held-out 10 m runs' best genomes of generation 99 "
    "score 0.05 below Isaac Gym (1.26 tolerances): contact friction, which the "
    "evolution curves need, costs the study's late genomes too much (README)",
)
def test_the_preset_best_per_run_of_the_final_generation():
    assert abs(slice_deviation(preset())["best"][1]) <= 1.0
