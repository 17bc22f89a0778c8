"""interrupts: SIGINT and SIGTERM alike at every moment (start-up, a commit, a generation): one
true line, exit status 128 + the signal, no traceback, no temporary file, and what it says is
saved resumes."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from taichi_swarm import cli
from taichi_swarm.study import fsio, h5io, interrupts, runlog

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
TINY = ["--population", "4", "--generations", "4", "--duration", "2", "--runs", "2",
        "--arena", "10", "--seed", "4", "--arch", ARCH, "--quiet"]  # fmt: skip
RUN_FILES = ("arena10/run0.h5", "arena10/run1.h5")


def kill_self(sig: int) -> None:
    os.kill(os.getpid(), sig)
    time.sleep(0.01)  # the handler runs at the next bytecode


def held(out: Path) -> list[int]:
    out_held = []
    for rel in RUN_FILES:
        try:
            with h5py.File(out / rel, "r") as f:
                out_held.append(int(f.attrs["generations_complete"]))
        except OSError:
            out_held.append(0)
    return out_held


def check_message(line: str, out: Path) -> None:
    """The interrupt's line is true of what `out` holds."""
    assert re.fullmatch(r"interrupted \((SIGINT|SIGTERM)\)[ :;].*", line), line
    if "before anything was written" in line or "no file was left half-written" in line:
        assert not (out / "experiment.json").exists() or "no file was left" in line
    elif "before any generation was saved" in line:
        assert held(out) == [0, 0], (line, held(out))
    elif "before every run had saved a generation" in line:
        assert min(held(out)) == 0 < max(held(out)), (line, held(out))
    else:
        last = int(re.search(r"generations? (?:0–)?(\d+) (?:is|are) saved", line).group(1))
        assert min(held(out)) == last + 1, (line, held(out))
    assert not list(out.rglob("*.tmp")) if out.exists() else True


def test_a_deferred_section_holds_the_signal_until_it_ends():
    with interrupts.handling():
        with pytest.raises(interrupts.Interrupted) as exc:
            with interrupts.deferred():
                kill_self(signal.SIGTERM)
                done = True  # not cut short
        assert done and exc.value.signum == signal.SIGTERM and exc.value.exit_status == 143
        with pytest.raises(KeyboardInterrupt):  # SIGINT alike, and at once outside a section
            kill_self(signal.SIGINT)
        assert interrupts.received() == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the old handlers are back


def test_a_signal_swallowed_by_a_finaliser_is_raised_again_at_the_next_check(capsys):
    class Finalised:
        def __del__(self):
            kill_self(signal.SIGTERM)  # its Interrupted is "ignored" by Python, not raised

    with interrupts.handling():
        Finalised()
        assert "Exception ignored" not in capsys.readouterr().err  # and not printed either
        with pytest.raises(interrupts.Interrupted):
            interrupts.check()
        assert interrupts.caught() == signal.SIGTERM
        interrupts.check()  # caught: not again


def test_a_signal_mid_write_lets_the_write_finish(tmp_path, monkeypatch):
    path, h5 = tmp_path / "f.json", tmp_path / "g.h5"
    fsio.write_atomic(path, "old")
    with h5io.atomic_file(h5) as f:
        f["x"] = np.arange(2)
    real = os.replace

    def replace_after_a_signal(src, dst):
        assert Path(src).exists()  # the temporary file is written: mid-write
        kill_self(signal.SIGTERM)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace_after_a_signal)
    with interrupts.handling():
        with pytest.raises(interrupts.Interrupted):
            fsio.write_atomic(path, "new")
        with pytest.raises(interrupts.Interrupted):  # an HDF5 commit alike
            with h5io.atomic_file(h5, "a") as f:
                f["y"] = np.arange(3)
    monkeypatch.setattr(os, "replace", real)
    assert path.read_text() == "new"
    with h5py.File(h5) as f:
        assert list(f) == ["x", "y"]
    assert sorted(os.listdir(tmp_path)) == ["f.json", "g.h5"]


@pytest.mark.parametrize("sig, commit", [(signal.SIGINT, 3), (signal.SIGTERM, 6)])
def test_evolve_interrupted_in_a_commit_says_what_is_saved(tmp_path, monkeypatch, capsys, sig,
                                                           commit):  # fmt: skip
    out, ref = tmp_path / "exp", tmp_path / "ref"
    assert cli.main(["evolve", *TINY, "--out", str(ref)]) == 0
    real, count = os.replace, []

    def replace(src, dst):  # the signal arrives while the commit's temporary file exists
        if str(dst).endswith(".h5"):
            count.append(dst)
            if len(count) == commit:
                kill_self(sig)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    capsys.readouterr()
    assert cli.main(["evolve", *TINY, "--out", str(out)]) == 128 + sig
    monkeypatch.setattr(os, "replace", real)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    check_message(err[0], out)
    assert f"--resume --out {out}" in err[0]
    assert cli.main(["evolve", *TINY, "--out", str(out), "--resume"]) == 0
    for rel in RUN_FILES:
        a, b = runlog.read_run(out / rel), runlog.read_run(ref / rel)
        for name in ("candidates", "candidate_fitness", "population", "best_genome"):
            np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize("sig, delay", [(signal.SIGINT, 0.15), (signal.SIGTERM, 0.5),
                                        (signal.SIGINT, 1.6)])  # fmt: skip
def test_a_signal_at_start_up_or_later(tmp_path, sig, delay):
    """Through the imports, Taichi's start, the first files and the generations: one true
    line, never a traceback or 'ImportError: initialization failed'."""
    out = tmp_path / "exp"
    long = [*TINY, "--generations", "30"]
    argv = [sys.executable, "-m", "taichi_swarm.cli", "evolve", *long, "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    if delay > 1:  # "later": once it writes (a loaded machine may still be importing at 1.6 s)
        deadline = time.monotonic() + 60
        while not (out / "experiment.json").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    lines = [ln for ln in err.splitlines() if not ln.startswith("[Taichi]")]
    frames = [ln for ln in err.splitlines() if ln.strip().startswith("File ")]
    if err.startswith("Fatal Python error: init_") or (
        frames and all("<frozen " in ln for ln in frames)
    ):  # the signal landed while the interpreter itself started (runpy, or importlib compiling
        # the module's source on a clean clone without .pyc): none of our code had run yet
        assert not out.exists()
        return
    assert "Traceback" not in err and "Error" not in err, err
    if proc.returncode == 0:  # the run was that fast
        return
    assert proc.returncode in (128 + sig, -sig), (proc.returncode, err)
    if proc.returncode == -sig:  # before Python ran the command line: nothing written
        assert not out.exists()
        return
    assert len(lines) == 1, err
    check_message(lines[0], out)
    if (out / "experiment.json").exists():  # what it said can be continued
        assert cli.main(["evolve", *long, "--out", str(out), "--resume"]) == 0
