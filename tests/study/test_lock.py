"""lock: one writer per experiment directory. A second writer (evolve, its resume and overwrite,
summary, the re-tests, the report) is refused at once naming the first; a lock left by a dead
process is taken over with a warning; one written on another host is refused and named."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from taichi_swarm import cli
from taichi_swarm.study import fsio, lock, runlog

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
TINY = ["--population", "4", "--generations", "3", "--duration", "2", "--runs", "2",
        "--arena", "10", "--seed", "8", "--arch", ARCH, "--quiet"]  # fmt: skip
HOLDER = textwrap.dedent("""
    import sys, time
    from taichi_swarm.study.lock import experiment_lock
    with experiment_lock(sys.argv[1], "evolve"):
        print("locked", flush=True)
        time.sleep(60)
""")


@pytest.fixture
def holder(tmp_path):
    """Another process that holds the lock of tmp_path / "exp" (plain Python, no Taichi)."""
    procs = []

    def start(directory: Path) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(directory)],
                                stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert proc.stdout.readline().strip() == "locked"
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lock") / "exp"
    assert cli.main(["evolve", *TINY, "--out", str(out)]) == 0
    return out


def test_a_second_writer_is_refused_naming_the_first(tmp_path, holder):
    exp = tmp_path / "exp"
    proc = holder(exp)
    with pytest.raises(fsio.PathError) as exc:
        with lock.experiment_lock(exp, "summary"):
            pass
    msg = str(exc.value)
    assert msg.startswith(f"{exp}: in use by pid {proc.pid} on this host since "), msg
    assert "(taichi-swarm evolve)" in msg
    proc.kill()
    proc.wait()  # SIGKILL: the lock file stays, naming a process that is gone
    assert json.loads((exp / lock.LOCK_FILE).read_text())["pid"] == proc.pid
    with pytest.warns(UserWarning, match=rf"taking over the stale lock of pid {proc.pid} "):
        with lock.experiment_lock(exp, "summary"):
            assert lock.holds(exp)
            with lock.experiment_lock(exp, "summary"):  # re-entrant
                pass
            assert json.loads((exp / lock.LOCK_FILE).read_text())["pid"] == os.getpid()
    assert not (exp / lock.LOCK_FILE).exists() and not lock.holds(exp)


def test_a_lock_of_another_host_is_named_not_taken(tmp_path):
    exp = tmp_path / "exp"
    exp.mkdir()
    owner = {"pid": 77, "host": "node-17", "since": "2025-01-01T00:00:00+00:00",
             "command": "evolve"}  # fmt: skip
    (exp / lock.LOCK_FILE).write_text(json.dumps(owner))
    with pytest.raises(fsio.PathError) as exc:
        with lock.experiment_lock(exp, "evolve"):
            pass
    assert "locked by pid 77 on host node-17 since 2025-01-01T00:00:00+00:00" in str(exc.value)
    assert f"remove {exp / lock.LOCK_FILE}" in str(exc.value)
    assert json.loads((exp / lock.LOCK_FILE).read_text()) == owner


def test_the_lock_leaves_no_trace(tmp_path):
    new = tmp_path / "new"
    with lock.experiment_lock(new, "evolve"):
        assert (new / lock.LOCK_FILE).is_file()
    assert not new.exists()  # it made the folder, and nothing came of it


@pytest.mark.parametrize("argv", [
    ["evolve", *TINY, "--out", "{exp}", "--resume"],
    ["evolve", *TINY, "--out", "{exp}", "--overwrite"],
    ["summary", "{exp}"],
    ["crossval", "{exp}", "--repetitions", "2", "--duration", "2"],
    ["behaviour", "{exp}", "--repetitions", "2", "--duration", "2"],
    ["report", "{exp}"],
])  # fmt: skip
def test_every_writer_is_refused_while_another_holds_the_experiment(tiny, tmp_path, holder,
                                                                    capsys, argv):  # fmt: skip
    exp = tmp_path / "exp"
    shutil.copytree(tiny, exp)
    proc = holder(exp)
    before = sorted(p.name for p in exp.rglob("*"))
    assert cli.main([a.format(exp=exp) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {exp}: in use by pid {proc.pid} " + err[0].split(f"{proc.pid} ")[1]]
    assert "wait for it to finish or stop it" in err[0]
    assert sorted(p.name for p in exp.rglob("*")) == before


def test_two_evolves_racing_on_one_directory(tmp_path):
    """Started together: one runs to the end, the other is refused at once."""
    out = tmp_path / "exp"
    argv = [sys.executable, "-m", "taichi_swarm.cli", "evolve", *TINY, "--out", str(out)]
    procs = [subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]  # fmt: skip
    results = [(p.wait(timeout=240), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 2], results
    refused = next(err for rc, err in results if rc == 2)
    winner = next(p for p, (rc, _) in zip(procs, results, strict=True) if rc == 0)
    lines = [ln for ln in refused.splitlines() if not ln.startswith("[Taichi]")]
    assert lines == [f"error: {out}: in use by pid {winner.pid} " + lines[0].split(
        f"{winner.pid} ")[1]], refused  # fmt: skip
    for k in range(2):
        d = runlog.read_run(out / f"arena10/run{k}.h5")
        assert d["generations"] == 3 and d["attrs"]["status"] == "complete"
    assert not (out / lock.LOCK_FILE).exists()


def test_a_killed_writer_leaves_a_stale_lock_that_resume_takes_over(tiny, tmp_path, capsys):
    exp = tmp_path / "exp"
    shutil.copytree(tiny, exp)
    dead = subprocess.Popen([sys.executable, "-c", HOLDER, str(exp)], stdout=subprocess.PIPE)
    assert dead.stdout.readline().strip() == b"locked"
    dead.send_signal(signal.SIGKILL)
    dead.wait()
    assert cli.main(["evolve", *TINY, "--out", str(exp), "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"warning: {exp}: taking over the stale lock of pid {dead.pid} on this host" in err


def test_a_report_elsewhere_reads_a_locked_experiment(tiny, tmp_path, holder, capsys):
    exp = tmp_path / "exp"
    shutil.copytree(tiny, exp)
    holder(exp)
    peek = tmp_path / "peek"
    assert cli.main(["report", str(exp), "--out", str(peek), "--formats", "png"]) == 0
    assert (peek / "report.md").is_file() and not (exp / "report").exists()
