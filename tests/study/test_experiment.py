"""Experiment settings and the `evolve` command's refusals (experiment.py, evolve.py, cli.py).

Bad input is a one-line error naming the field; through the command line it exits with status 2,
prints one `error: ...` line on stderr and no traceback, and changes no file.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import cli

from taichi_swarm.cli import main as cli_main
from taichi_swarm.study import rundir, runlog
from taichi_swarm.study.experiment import ExperimentConfig
from taichi_swarm.study.optimisers.de import DEConfig

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
RUNS_DIR = Path(__file__).resolve().parents[2] / "runs"
SMALL = ("--population", "4", "--generations", "2", "--duration", "5", "--runs", "2",
         "--arena", "10", "--seed", "5", "--arch", ARCH, "--quiet")  # fmt: skip


def assert_cli_error(proc: subprocess.CompletedProcess, *names: str) -> str:
    """Exit 2, exactly one stderr line `error: ...` naming every one of `names`."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), lines[0]
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


def snapshot(root: Path) -> dict[str, bytes]:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


# (TOML text, strings the error must contain)
BAD_TOML = {
    "unknown top-level key": ("runz = 3\n", ("runz",)),
    "unknown [sim] key": ("[sim]\nwal = true\n", ("sim", "wal")),
    "unknown [de] key": ("[de]\npopsize = 10\n", ("de", "popsize")),
    "runs wrong type": ('runs = "three"\n', ("runs", "three")),
    "arenas wrong type": ('arenas = "ten"\n', ("arenas", "ten")),
    "sim.walls wrong type": ("[sim]\nwalls = 3\n", ("sim.walls",)),
    "runs zero": ("runs = 0\n", ("runs",)),
    "de.population too small": ("[de]\npopulation = 2\n", ("population", "2")),
    "de.CR above 1": ("[de]\nCR = 1.5\n", ("CR", "1.5")),
    "sim.duration negative": ("[sim]\nduration = -1\n", ("sim.duration", "-1")),
    "arena_size in [sim]": ("[sim]\narena_size = 10.0\n", ("sim.arena_size", "arenas")),
    "negative arena": ("arenas = [10.0, -30.0]\n", ("arenas",)),
    "repetitions float": ("repetitions = 2.5\n", ("repetitions",)),
    "[de] not a table": ("de = 3\n", ("de",)),
    "invalid TOML": ("runs = = 3\n[sim\n", ("TOML",)),
    # past the limits: computed until killed, after experiment.json and empty run files
    "sim.duration of 1e12 s": ("[sim]\nduration = 1e12\n", ("sim.duration", "at most 86400")),
    "sim.dt of 1e-7 s": ("[sim]\ndt = 1e-7\ncontrol_period = 1e-6\n", ("sim.dt", "1728000")),
    # what no period of an evaluation reaches would silently never happen
    "switch after the end": (
        '[sim]\nduration = 5.0\nswitch_landscape = "circle_corner"\n',
        ("sim.switch_time", "duration = 5 s", "300.0"),
    ),
    "failures after the end": (
        "[sim]\nduration = 5.0\n[sim.failures]\nfraction = 0.5\ntime = 5.0\n",
        ("sim.failures.time", "duration = 5 s"),
    ),
}


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", BAD_TOML)
def test_bad_toml_in_process(tmp_path, case):
    text, names = BAD_TOML[case]
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        ExperimentConfig.from_toml(path)
    msg = str(info.value)
    assert "\n" not in msg, msg
    for name in names:
        assert name in msg, (name, msg)


def test_unknown_keys_are_all_named(tmp_path):
    path = write(tmp_path, "runz = 3\nseeed = 1\n")
    with pytest.raises(ValueError, match=r"runz.*seeed|seeed.*runz"):
        ExperimentConfig.from_toml(path)


def test_missing_config_file_in_process(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ValueError, match="nowhere.toml"):
        ExperimentConfig.from_toml(path)


@pytest.mark.parametrize("case", BAD_TOML)
def test_bad_toml_through_the_cli(tmp_path, case):
    text, names = BAD_TOML[case]
    path = write(tmp_path, text)
    out = tmp_path / "out"
    proc = cli("evolve", "--config", str(path), "--out", str(out), "--quiet", cwd=tmp_path)
    assert_cli_error(proc, *names)
    assert not out.exists()
    if case == "invalid TOML":
        assert str(path) in proc.stderr


# the other commands' tables of an experiment file: evolve ignored them, their commands refuse
OTHER_TABLES = {
    "[crossval] typo": ("[crossval]\nrepetitons = 3\n", ("[crossval]", "repetitons")),
    "[behaviour] bad value": ("[behaviour]\nrepetitions = 0\n", ("behaviour.repetitions",)),
    "[robustness] typo": ("[robustness]\nswitch_tme = 3.0\n", ("[robustness]", "switch_tme")),
    "[ratios] bad value": ("[ratios]\nratios = [2.0]\n", ("ratios.ratios",)),
    "[adaptive] typo": ("[adaptive]\ndistance = [0.5]\n", ("[adaptive]", "distance")),
    "[report] typo": ('[report]\nformat = ["svg"]\n', ("[report]", "format", "formats")),
    "[animate] typo": ("[animate]\nfsp = 5\n", ("[animate]", "fsp")),
    "[bench] typo": ("[bench]\nswarm = [3]\n", ("[bench]", "swarm")),
    "[summary] typo": ('[summary]\narc = "cpu"\n', ("[summary]", "arc")),
}


@pytest.mark.parametrize("case", OTHER_TABLES)
def test_the_other_commands_tables_are_checked_before_the_evolution(tmp_path, case):
    text, names = OTHER_TABLES[case]
    path = write(tmp_path, text)
    out = tmp_path / "out"
    assert_cli_error(cli("evolve", "--config", str(path), "--out", str(out), "--quiet"), *names)
    assert not out.exists()


def test_missing_config_file_through_the_cli(tmp_path):
    out = tmp_path / "out"
    proc = cli("evolve", "--config", str(tmp_path / "nowhere.toml"), "--out", str(out),
               cwd=tmp_path)  # fmt: skip
    assert_cli_error(proc, "nowhere.toml")
    assert not out.exists()


@pytest.mark.parametrize(
    "flags, names",
    [
        (("--runs", "0"), ("runs",)),
        (("--population", "2"), ("population",)),
        (("--duration", "-1"), ("duration",)),
        (("--arena", "10", "-30"), ("arenas",)),
        (("--generations", "0"), ("generations",)),
        (("--duration", "1e12"), ("duration", "at most 86400 (MAX_DURATION")),
    ],
)
def test_bad_flags_through_the_cli(tmp_path, flags, names):
    out = tmp_path / "out"
    proc = cli("evolve", *flags, "--out", str(out), "--quiet", cwd=tmp_path)
    assert_cli_error(proc, *names)
    assert not out.exists()


def test_paper_config():
    exp = ExperimentConfig.from_toml(RUNS_DIR / "paper.toml")
    assert exp.name == "paper"
    assert exp.arenas == (10.0, 30.0, 45.0)
    assert exp.runs == 30
    assert exp.repetitions == 2
    assert exp.seed == 2022
    assert exp.de == DEConfig(population=25, generations=100, F=0.5, CR=0.9, variant="original")
    assert exp.de.lower == -10.0 and exp.de.upper == 10.0
    assert exp.de.init_low == -2.0 and exp.de.init_high == 2.0
    for arena in exp.arenas:
        cfg = exp.sim_config(arena)
        assert cfg.duration == 600.0 and cfg.n_periods == 6000
        assert cfg.arena_size == arena and cfg.n_robots == 14


def test_quick_config():
    """runs/quick.toml: the study's three arenas at half its 600 s, otherwise as paper.toml."""
    quick = ExperimentConfig.from_toml(RUNS_DIR / "quick.toml")
    paper = ExperimentConfig.from_toml(RUNS_DIR / "paper.toml")
    assert quick.name == "quick"
    assert quick.arenas == (10.0, 30.0, 45.0)
    assert quick.runs == 5 and quick.de.generations == 40
    assert all(quick.sim_config(a).duration == 300.0 for a in quick.arenas)
    assert quick.replace(name="paper", runs=paper.runs, sim=paper.sim, de=paper.de) == paper, (
        "quick.toml differs from paper.toml beyond name, runs, duration and generations"
    )


def test_distinct_arenas_get_distinct_directories():
    try:
        exp = ExperimentConfig(arenas=(10.0, 10.000001))
    except ValueError as exc:
        assert "arenas" in str(exc)
        return
    labels = [exp.arena_folder(a) for a in exp.arenas]
    assert len(set(labels)) == len(labels), labels


def test_summary_of_a_non_experiment_directory(tmp_path):
    proc = cli("summary", str(tmp_path / "nothing"), cwd=tmp_path)
    assert_cli_error(proc, str(tmp_path / "nothing"), "experiment.json")


def test_config_round_trips_through_json():
    exp = ExperimentConfig.from_toml(RUNS_DIR / "paper.toml")
    assert ExperimentConfig.from_json(exp.to_json()) == exp
    flagged = exp.with_overrides(arenas=(12.5,), runs=3, duration=20.0, generations=4,
                                 population=6, seed=9)  # fmt: skip
    assert flagged.arenas == (12.5,) and flagged.runs == 3 and flagged.seed == 9
    assert flagged.de.generations == 4 and flagged.de.population == 6
    assert flagged.sim_config(12.5).duration == 20.0
    assert flagged.arena_folder(12.5) == "arena12.5"
    assert ExperimentConfig.from_json(flagged.to_json()) == flagged


# --- an existing experiment directory ----------------------------------------------------------


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """A finished tiny experiment (1 arena x 2 runs x 2 generations x 4 candidates x 5 s)."""
    root = tmp_path_factory.mktemp("small")
    out = root / "exp"
    proc = cli("evolve", *SMALL, "--out", str(out), cwd=root)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture
def copy(small, tmp_path) -> Path:
    out = tmp_path / "exp"
    shutil.copytree(small, out)
    return out


def test_small_experiment_files(small):
    assert sorted(snapshot(small)) == [
        "arena10/run0.h5", "arena10/run1.h5", "experiment.json", "summary.json",
    ]  # fmt: skip
    for k in range(2):
        assert runlog.read_run(small / f"arena10/run{k}.h5")["generations"] == 2


def _truncate_to_half(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))


def _not_a_run_log(path: Path) -> None:
    path.unlink()
    with h5py.File(path, "w") as f:
        f.create_dataset("x", data=np.arange(3))


@pytest.mark.parametrize("damage", [_truncate_to_half, _garbage, _not_a_run_log])
def test_resume_refuses_a_damaged_run_file(copy, damage):
    bad = copy / "arena10" / "run1.h5"
    damage(bad)
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, "--generations", "3", "--out", str(copy), "--resume",
               cwd=copy.parent)  # fmt: skip
    assert_cli_error(proc, str(bad))
    assert snapshot(copy) == before, "a refused --resume changed files"


def _corrupt_a_data_chunk(path: Path) -> None:
    """Valid metadata, but the compressed chunk of evolution/population_fitness is garbage."""
    with h5py.File(path, "r") as f:
        info = f["evolution/population_fitness"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    data[info.byte_offset : info.byte_offset + info.size] = b"\xff" * info.size
    path.write_bytes(bytes(data))


def test_resume_refuses_a_run_file_with_a_corrupt_data_chunk(copy):
    bad = copy / "arena10" / "run1.h5"
    _corrupt_a_data_chunk(bad)
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, "--generations", "3", "--out", str(copy), "--resume",
               cwd=copy.parent)  # fmt: skip
    assert snapshot(copy) == before, "a refused --resume changed files"
    assert_cli_error(proc, str(bad))


@pytest.mark.parametrize("name", ["candidates", "population_fitness", "best_genome"])
def test_resume_refuses_a_run_file_with_a_dataset_short_of_a_generation(copy, capsys, name):
    """Resume read such files as they were: zeros in place of a generation's candidates in a
    file marked complete, or an IndexError."""
    bad = copy / "arena10" / "run1.h5"
    with h5py.File(bad, "a") as f:
        f[f"evolution/{name}"].resize(1, axis=0)
    before = snapshot(copy)
    argv = ["evolve", *SMALL, "--generations", "3", "--out", str(copy), "--resume"]
    assert cli_main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"error: {bad}: damaged run log: evolution/{name} holds 1 generation, the file 2; "
        "--resume trusts none of it: restore the file, or start again with --overwrite"
    ]
    assert snapshot(copy) == before


def test_resume_refuses_a_run_file_of_another_run(copy, capsys):
    shutil.copy(copy / "arena10" / "run0.h5", copy / "arena10" / "run1.h5")
    before = snapshot(copy)
    assert cli_main(["evolve", *SMALL, "--generations", "3", "--out", str(copy), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {copy / 'arena10/run1.h5'}: not run 1 of this experiment (it is "
                   "run 0; its reservoir is another); --resume cannot continue it"]  # fmt: skip
    assert snapshot(copy) == before


def test_summary_skips_an_unreadable_run_file(copy):
    bad = copy / "arena10" / "run1.h5"
    _truncate_to_half(bad)
    proc = cli("summary", str(copy), "--arch", ARCH, cwd=copy.parent)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert str(bad) in proc.stderr and "skipped" in proc.stderr
    summary = json.loads((copy / "summary.json").read_text())
    assert summary["arenas"]["10"]["runs"] == [0]


def test_summary_skips_a_run_file_with_a_corrupt_data_chunk(copy):
    bad = copy / "arena10" / "run1.h5"
    _corrupt_a_data_chunk(bad)
    proc = cli("summary", str(copy), "--arch", ARCH, cwd=copy.parent)
    assert "Traceback" not in proc.stderr
    assert proc.returncode in (0, 2), proc.stderr
    assert str(bad) in proc.stderr


def test_existing_output_is_refused_without_resume_or_overwrite(copy):
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, "--out", str(copy), cwd=copy.parent)
    assert_cli_error(proc, str(copy), "--resume", "--overwrite")
    assert snapshot(copy) == before


def test_resume_and_overwrite_together_are_refused(copy):
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, "--out", str(copy), "--resume", "--overwrite", cwd=copy.parent)
    assert_cli_error(proc, "--resume", "--overwrite")
    assert snapshot(copy) == before


def test_resume_of_nothing_is_refused(tmp_path):
    out = tmp_path / "empty"
    proc = cli("evolve", *SMALL, "--out", str(out), "--resume", cwd=tmp_path)
    assert_cli_error(proc, str(out))
    assert not out.exists() or not any(out.iterdir())


def test_resume_after_a_kill_during_start_up_says_to_start_it(tmp_path, capsys):
    """A SIGKILL while `evolve` started leaves at most its lock file: --resume says how to
    start the experiment, not only that there is none."""
    import socket

    gone = subprocess.Popen(["true"])
    gone.wait()  # its pid: a process that no longer runs, as a SIGKILLed evolve's
    out = tmp_path / "exp"
    out.mkdir()
    (out / "experiment.lock").write_text(
        json.dumps(
            {"pid": gone.pid, "host": socket.gethostname(), "command": "evolve", "since": "then"}
        )
    )
    assert cli_main(["evolve", *SMALL, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "taking over the stale lock" in err[0], err
    assert err[1] == (
        f"error: --resume: {out} holds no experiment to resume (no experiment.json: nothing of "
        "one was saved, e.g. it was killed while starting); run the same command without "
        "--resume to start it")  # fmt: skip


def test_overwrite_replaces_the_experiment(copy):
    old = runlog.read_run(copy / "arena10/run0.h5")
    # re-tests and a report of the old runs (in its manifest, as their commands list them)
    # must not survive beside the new ones
    rundir.record_written(copy, copy / "crossval.h5", copy / "report/report.md")
    (copy / "crossval.h5").write_bytes(b"old re-test")
    (copy / "report").mkdir()
    (copy / "report/report.md").write_text("old report")
    proc = cli("evolve", *SMALL, "--seed", "6", "--runs", "1", "--out", str(copy), "--overwrite",
               cwd=copy.parent)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(snapshot(copy)) == ["arena10/run0.h5", "experiment.json", "summary.json"]
    assert rundir.load_experiment(copy).seed == 6
    assert not (copy / "report").exists()
    new = runlog.read_run(copy / "arena10/run0.h5")
    assert new["attrs"]["experiment_seed"] == 6 and new["attrs"]["status"] == "complete"
    assert not np.array_equal(new["seeds"], old["seeds"])
    assert not np.array_equal(new["candidates"], old["candidates"])


def test_overwrite_removes_only_what_the_experiment_wrote(copy, capsys):
    """A foreign run file and a user's notes are named, and nothing is removed."""
    (copy / "arena10/run7.h5").write_bytes(b"someone else's run")
    (copy / "report").mkdir()
    (copy / "report/my_notes.txt").write_text("mine")
    before = snapshot(copy)
    assert cli_main(["evolve", *SMALL, "--out", str(copy), "--overwrite"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"error: --overwrite: {copy} holds files its experiment did not write: "
        "arena10/run7.h5, report/my_notes.txt; --overwrite removes only the files "
        "experiment.json lists: move these away, or choose another --out"
    ]
    assert snapshot(copy) == before


@pytest.mark.parametrize(
    "flags, setting",
    [(("--seed", "99"), "seed"), (("--population", "5"), "de.population"),
     (("--arena", "30"), "arenas"), (("--runs", "3"), "runs")],
)  # fmt: skip
def test_resume_with_changed_settings_is_refused(copy, flags, setting):
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, *flags, "--out", str(copy), "--resume", cwd=copy.parent)
    msg = assert_cli_error(proc, "--resume", setting)
    assert "generations" not in msg  # generations may change on resume
    assert snapshot(copy) == before


def test_resume_with_changed_duration_names_the_field(copy):
    before = snapshot(copy)
    proc = cli("evolve", *SMALL, "--duration", "6", "--out", str(copy), "--resume",
               cwd=copy.parent)  # fmt: skip
    assert snapshot(copy) == before
    assert_cli_error(proc, "--resume", "sim.duration")


def test_a_re_test_duration_past_the_limit_is_refused():
    from taichi_swarm.study.experiment import RetestConfig, check_scope

    with pytest.raises(ValueError, match="^crossval.duration: expected seconds > 0 and at most "
                       "86400 \\(MAX_DURATION"):  # fmt: skip
        RetestConfig.load("crossval", duration=1e12)
    assert check_scope("robustness", None, 86400, None) is None


def test_a_huge_list_is_echoed_short(tmp_path):
    """A 4-million-entry arenas list gave a 41.8 MB error line (here 40 000 entries)."""
    from taichi_swarm.config import shown

    assert shown(list(range(30))) == f"[{', '.join(map(str, range(20)))}, ... (30 entries)]"
    assert shown(list(range(20))) == repr(list(range(20)))
    assert shown("x" * 1000) == repr("x" * 200)[:200] + "... (1002 characters)"
    assert shown((1.0, 2.0)) == "(1.0, 2.0)"
    path = tmp_path / "many.toml"
    path.write_text("arenas = [" + ", ".join(["10.0"] * 40_000) + "]\n")
    proc = cli("evolve", "--config", str(path), "--out", str(tmp_path / "out"), "--quiet")
    line = assert_cli_error(proc, "arenas")
    assert line == ("error: arenas: expected at most MAX_ARENAS = 1000 arena sizes (each a "
                    "simulator of its own, held at once), got ("
                    + "10.0, " * 20 + "... (40000 entries))")  # fmt: skip
    with pytest.raises(ValueError) as info:
        ExperimentConfig.from_dict({f"key{i}": 1 for i in range(100_000)})
    assert len(str(info.value)) < 600 and "key0, key1, " in str(info.value)
    assert "and 99980 more" in str(info.value)
