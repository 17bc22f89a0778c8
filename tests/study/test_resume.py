"""`taichi-swarm evolve --resume` (evolve.py, runlog.py): bit-identical continuation, crash safety.

An uninterrupted 6-generation experiment (2 arenas x 2 runs x 8 candidates x 2 repetitions of
60 s) is the reference; interrupted, SIGKILLed and hand-truncated experiments must resume to it
bit for bit in every dataset except timings (names with "time" or "seconds", docs/model.md §10).
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
from helpers import plain

from taichi_swarm.study import runlog

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
GENERATIONS = 6
FLAGS = (
    "--population", "8", "--duration", "60", "--runs", "2", "--arena", "10", "30",
    "--seed", "31", "--arch", ARCH, "--quiet",
)  # fmt: skip
RUN_FILES = ("arena10/run0.h5", "arena10/run1.h5", "arena30/run0.h5", "arena30/run1.h5")
TIMING_ATTRS = ("start_time", "end_time")


def cli_args(out: Path, generations: int, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "taichi_swarm.cli", "evolve", *FLAGS,
        "--generations", str(generations), "--out", str(out), *extra,
    ]  # fmt: skip


def evolve(out: Path, generations: int, *extra: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        cli_args(out, generations, *extra), capture_output=True, text=True, timeout=300,
        cwd=out.parent,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc


def timing(name: str) -> bool:
    return "time" in name or "seconds" in name


def contents(path: Path) -> dict:
    """Every non-timing dataset and the checkpoint attributes of a run file; `provenance` (one
    record per segment, on dimension `segment`: a resumed run has more) is who computed the
    results, not a result."""
    out = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            who = name in ("provenance", "segment")
            if isinstance(obj, h5py.Dataset) and not timing(name) and not who:
                out[name] = obj[()]

        f.visititems(visit)
        out["checkpoint.attrs"] = {k: plain(v) for k, v in f["checkpoint"].attrs.items()}
    return out


def root_attrs(path: Path, drop=TIMING_ATTRS) -> dict:
    with h5py.File(path, "r") as f:
        return {k: plain(v) for k, v in f.attrs.items() if k not in drop}


def assert_same_datasets(path: Path, ref: Path) -> None:
    a, b = contents(path), contents(ref)
    assert sorted(a) == sorted(b), path
    assert "evolution/candidate_fitness" in a and "checkpoint/population" in a
    for name in b:
        if name == "checkpoint.attrs":
            assert a[name] == b[name], (path, name)
        else:
            assert a[name].dtype == b[name].dtype, (path, name)
            assert np.array_equal(a[name], b[name]), (path, name)


def assert_same_experiment(out: Path, ref: Path) -> None:
    for rel in RUN_FILES:
        assert_same_datasets(out / rel, ref / rel)
        assert root_attrs(out / rel)["status"] == "complete"
    assert (out / "experiment.json").read_bytes() == (ref / "experiment.json").read_bytes()
    assert (out / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()
    assert not list(out.rglob("*.tmp")), "temporary files left behind"


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> SimpleNamespace:
    """The uninterrupted reference, and the wall time its evolution took."""
    out = tmp_path_factory.mktemp("straight") / "exp"
    proc = evolve(out, GENERATIONS)
    seconds = float(re.search(r"evolution finished in ([0-9.]+) s", proc.stdout).group(1))
    return SimpleNamespace(out=out, seconds=seconds)


@pytest.fixture(scope="module")
def resumed(tmp_path_factory) -> Path:
    """3 generations, then --resume to 6."""
    out = tmp_path_factory.mktemp("resumed") / "exp"
    evolve(out, 3)
    for rel in RUN_FILES:
        a = root_attrs(out / rel)
        assert a["generations_complete"] == 3 and a["status"] == "complete"
    evolve(out, GENERATIONS, "--resume")
    return out


def test_reference_is_complete(straight):
    # the default DE, the study's in-loop order: trials built from the previous population too
    assert json.loads((straight.out / "experiment.json").read_text())["de"]["variant"] == "original"
    for rel in RUN_FILES:
        d = runlog.read_run(straight.out / rel)
        assert d["generations"] == GENERATIONS
        assert d["attrs"]["status"] == "complete"
        assert d["attrs"]["generations_complete"] == GENERATIONS


def test_resume_equals_straight_datasets(resumed, straight):
    assert_same_experiment(resumed, straight.out)


def test_resume_equals_straight_root_attributes_but_configs(resumed, straight):
    drop = (*TIMING_ATTRS, "experiment_json", "de_config_json")
    for rel in RUN_FILES:
        assert root_attrs(resumed / rel, drop) == root_attrs(straight.out / rel, drop), rel


def test_resume_equals_straight_root_attributes(resumed, straight):
    for rel in RUN_FILES:
        assert root_attrs(resumed / rel) == root_attrs(straight.out / rel), rel


def check_valid_prefix(out: Path, ref: Path) -> dict[str, int]:
    """Every run file present is a readable run log whose rows are the reference's first rows;
    returns the generations each holds."""
    held = {}
    for path in sorted(out.rglob("*.h5")):
        rel = str(path.relative_to(out))
        assert rel in RUN_FILES, rel
        d = runlog.read_run(path)  # raises on a half-written file
        g = d["generations"]
        assert d["attrs"]["generations_complete"] == g, rel
        ref_d = runlog.read_run(ref / rel)
        for name in runlog.ROW_DATASETS:
            assert d[name].shape[0] == g, (rel, name)
            if not timing(name):
                assert np.array_equal(d[name], ref_d[name][:g]), (rel, name)
        assert d["rng_state"] == ref_d["rng_state"][:g], rel
        assert np.array_equal(d["reservoir"], ref_d["reservoir"]), rel
        with h5py.File(path, "r") as f:
            assert f["checkpoint"].attrs["generation"] == g
            if g:
                np.testing.assert_array_equal(
                    f["checkpoint/population"][()], d["population"][g - 1]
                )
        held[rel] = g
    return held


def generations_held(out: Path) -> int:
    """The fewest generations any run file holds (0 for a missing or unreadable one); reads
    without HDF5 file locks so the writer is never disturbed."""
    fewest = GENERATIONS
    for rel in RUN_FILES:
        try:
            with h5py.File(out / rel, "r", locking=False) as f:
                fewest = min(fewest, f["evolution/generation"].shape[0])
        except (OSError, KeyError):
            return 0
    return fewest


def start_and_kill(
    out: Path, extra: tuple[str, ...], target: int, delay: float, in_commit: bool
) -> int:
    """Start evolve; once Taichi is up (its first line of output) and every run holds `target`
    generations, SIGKILL it `delay` seconds later, or (in_commit) as soon as a commit's
    temporary file appears within `delay` seconds. Returns the exit status (-9: killed)."""
    proc = subprocess.Popen(
        cli_args(out, GENERATIONS, *extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=out.parent, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    watchdog = threading.Timer(240, proc.kill)
    watchdog.start()
    tmp_files = [out / f"{rel}.tmp" for rel in RUN_FILES]
    try:
        while True:
            line = proc.stdout.readline()
            if not line or line.startswith("experiment "):
                break
        while proc.poll() is None and generations_held(out) < target:
            time.sleep(0.01)
        deadline = time.monotonic() + delay
        while time.monotonic() < deadline:
            if in_commit and any(p.exists() for p in tmp_files):
                break
            time.sleep(0.001 if in_commit else 0.01)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate()
    finally:
        watchdog.cancel()
    assert proc.returncode in (0, -signal.SIGKILL), err
    return proc.returncode


def test_sigkill_at_random_moments_then_resume(tmp_path, straight):
    out = tmp_path / "exp"
    rng = random.Random(20220)
    per_generation = straight.seconds / GENERATIONS
    held: dict[str, int] = {}
    mid_run = 0
    for attempt in range(5):
        extra = ("--resume",) if attempt else ()
        # a random moment of the next one or two generations of the work left; every other
        # kill aims at the inside of a commit (while its temporary copy exists)
        target = min(min(held.values(), default=0) + rng.randint(0, 1), GENERATIONS)
        delay = rng.uniform(0.0, 1.0) * per_generation
        in_commit = attempt % 2 == 1
        status = start_and_kill(out, extra, target, delay, in_commit)
        assert (out / "experiment.json").is_file()
        held = check_valid_prefix(out, straight.out)
        tmp = sorted(str(p.relative_to(out)) for p in out.rglob("*.tmp"))
        print(f"kill {attempt}: gen {target} + {delay:.2f} s (in commit: {in_commit}), "
              f"status {status}, {held}, left {tmp}")  # fmt: skip
        if status == -signal.SIGKILL and min(held.values(), default=0) < GENERATIONS:
            mid_run += 1
    assert mid_run >= 2, "the kills did not land mid-run; the test proved nothing"
    evolve(out, GENERATIONS, "--resume")
    assert check_valid_prefix(out, straight.out) == dict.fromkeys(RUN_FILES, GENERATIONS)
    assert_same_experiment(out, straight.out)


def test_resume_with_runs_at_different_generations(tmp_path, straight):
    out = tmp_path / "exp"
    shutil.copytree(straight.out, out)
    runlog.truncate(out / "arena10/run1.h5", 2)
    runlog.truncate(out / "arena30/run0.h5", 4)
    (out / "summary.json").unlink()
    held = check_valid_prefix(out, straight.out)
    assert held == {**dict.fromkeys(RUN_FILES, 6), "arena10/run1.h5": 2, "arena30/run0.h5": 4}
    assert root_attrs(out / "arena10/run1.h5")["status"] == "running"
    evolve(out, GENERATIONS, "--resume")
    assert_same_experiment(out, straight.out)


def test_resume_of_a_complete_experiment_changes_no_result(tmp_path, straight):
    out = tmp_path / "exp"
    shutil.copytree(straight.out, out)
    evolve(out, GENERATIONS, "--resume")
    assert_same_experiment(out, straight.out)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["arenas"]) == {"10", "30"}


def test_resume_refuses_the_other_fast_math_setting(tmp_path, straight):
    """A run computed with fast-math on (as every file from before the setting was recorded)
    resumes only with fast-math on: the default (off) is refused with one line naming the
    file and the setting, and nothing is touched; `--fast-math on` continues it."""
    out = tmp_path / "exp"
    shutil.copytree(straight.out, out)
    for rel in RUN_FILES:
        assert root_attrs(out / rel)["backend_fast_math"] is False  # the default, recorded
        with h5py.File(out / rel, "a") as f:
            del f.attrs["backend_fast_math"]  # as written before the attribute existed
    before = {rel: (out / rel).read_bytes() for rel in RUN_FILES}
    proc = subprocess.run(cli_args(out, GENERATIONS + 1, "--resume"), capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    [line] = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert "fast_math = true" in line and "--fast-math on" in line and "run0.h5" in line
    assert "Traceback" not in proc.stderr
    assert {rel: (out / rel).read_bytes() for rel in RUN_FILES} == before
    evolve(out, GENERATIONS + 1, "--resume", "--fast-math", "on")
    for rel in RUN_FILES:
        d = runlog.read_run(out / rel)
        assert d["generations"] == GENERATIONS + 1
        assert [s["backend_fast_math"] for s in d["provenance"]][-1] is True


def test_a_fifo_in_place_of_a_run_file_is_refused_at_once(tmp_path, straight):
    """--resume hung on a FIFO in place of a run file (and ignored the first SIGTERM while it
    did): it names the file at once, and changes nothing."""
    from helpers import fifo

    from taichi_swarm.study.evolve import run_evolution
    from taichi_swarm.study.rundir import load_experiment

    out = tmp_path / "exp"
    shutil.copytree(straight.out, out)
    runlog.truncate(out / "arena10/run0.h5", 3)
    pipe = out / "arena30/run1.h5"
    with fifo(pipe) as state:
        before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
        t = time.monotonic()
        with pytest.raises(ValueError, match=f"^{pipe}: not a regular file \\(a FIFO\\); "
                           "`resume` trusts none of it"):  # fmt: skip
            run_evolution(load_experiment(out), out, resume=True, show_progress=False)
        assert time.monotonic() - t < 10
        assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert not state["blocked"]
