"""fsio: atomic writes, and every file-system error as one line naming the path (exit 2, no
traceback, no temporary file, nothing already written lost), for every command that writes.

A full disk is os.write running out of room at a chosen byte (`helpers.FullDisk`), a read-only
file system is EROFS from every call that would change it (`helpers.read_only`); a regular file
where a folder should be and a folder where a file should be are real. The commands run
in-process (`cli.main`) on a tiny experiment made once.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import FullDisk, read_only

from taichi_swarm import cli
from taichi_swarm.study import fsio, h5io, runlog

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
TINY = ["--population", "4", "--generations", "3", "--duration", "2", "--runs", "2",
        "--arena", "10", "--seed", "3", "--arch", ARCH, "--quiet"]  # fmt: skip
RETEST = ["--repetitions", "2", "--duration", "2", "--arch", ARCH]


def run(capsys, *argv: str) -> tuple[int, list[str]]:
    """cli.main(argv): exit status and the lines it wrote to stderr."""
    rc = cli.main(list(argv))
    return rc, capsys.readouterr().err.strip().splitlines()


def one_error(rc: int, err: list[str], path, words: str) -> str:
    """Exit 2 and one `error: <path>: <words>` line (besides warnings of skipped figures)."""
    assert rc == 2, (rc, err)
    err = [line for line in err if not line.startswith("warning: ")]
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert err[0].startswith(f"error: {path}: {words}"), err
    return err[0]


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}  # fmt: skip


def no_temporary_files(root: Path) -> None:
    left = [p for p in root.rglob("*") if p.name.endswith((".tmp", ".part.gif"))]
    assert not left, left


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A finished tiny experiment with a crossval and a behaviour re-test."""
    out = tmp_path_factory.mktemp("fsio") / "exp"
    assert cli.main(["evolve", *TINY, "--out", str(out)]) == 0
    assert cli.main(["crossval", str(out), *RETEST]) == 0
    assert cli.main(["behaviour", str(out), *RETEST]) == 0
    return out


@pytest.fixture
def exp(tiny, tmp_path) -> Path:
    out = tmp_path / "exp"
    shutil.copytree(tiny, out)
    return out


# The building blocks ------------------------------------------------------------------------
def test_write_atomic_on_a_full_disk_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "a.json"
    fsio.write_atomic(path, "old")
    disk = FullDisk(monkeypatch, budget=3)
    with pytest.raises(fsio.PathError) as exc:
        fsio.write_atomic(path, "a longer new text")
    assert str(exc.value) == f"{path}: no space left on device"
    assert disk.written == 3 and path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_write_atomic_over_a_directory_and_under_a_file(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(fsio.PathError, match=r"d: is a directory$"):
        fsio.write_atomic(tmp_path / "d", b"x")
    (tmp_path / "f").write_text("a file")
    with pytest.raises(fsio.PathError) as exc:
        fsio.write_atomic(tmp_path / "f" / "sub" / "x.json", b"x")
    assert (
        str(exc.value) == f"{tmp_path / 'f' / 'sub'}: {tmp_path / 'f'} is a file, not a directory"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]


def test_write_atomic_on_a_read_only_file_system(tmp_path, monkeypatch):
    read_only(monkeypatch, tmp_path)
    with pytest.raises(fsio.PathError, match=r"a.json: read-only file system$"):
        fsio.write_atomic(tmp_path / "a.json", "x")


def test_reasons_of_errors_without_an_errno(tmp_path, monkeypatch):
    hdf5 = RuntimeError("Can't decrement id ref count (file write failed: errno = 28, ...)")
    assert fsio.reason(hdf5) == "no space left on device"
    assert fsio.reason(OSError(errno.EROFS, "x")) == "read-only file system"
    assert fsio.reason(RuntimeError("Disable slist on flush dest failure failed")) == (
        "Disable slist on flush dest failure failed"
    )
    monkeypatch.setattr(fsio, "probe", lambda path: errno.ENOSPC)
    assert fsio.reason(RuntimeError("Disable slist on flush dest failure failed"), tmp_path) == (
        "no space left on device"
    )


def test_h5_files_are_built_in_memory_and_never_half_written(tmp_path, monkeypatch):
    path = tmp_path / "f.h5"
    with h5io.atomic_file(path) as f:
        f["x"] = np.arange(3)
    before = path.read_bytes()
    FullDisk(monkeypatch, budget=100)
    with pytest.raises(fsio.PathError, match="f.h5: no space left on device"):
        with h5io.atomic_file(path, "a") as f:
            f["y"] = np.zeros(1000)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["f.h5"]


def test_a_big_streamed_file_checks_the_free_space_first(tmp_path, monkeypatch):
    monkeypatch.setattr(fsio, "free_bytes", lambda path: 10 * 2**20)
    with pytest.raises(fsio.PathError, match=r"big.h5: no space left on device \(it may need "):
        with h5io.atomic_file(tmp_path / "big.h5", size_hint=h5io.IN_MEMORY_BYTES + 1):
            pass
    monkeypatch.setattr(fsio, "free_bytes", lambda path: None)
    with h5io.atomic_file(tmp_path / "big.h5", size_hint=h5io.IN_MEMORY_BYTES + 1) as f:
        f["x"] = np.arange(4)
    with h5py.File(tmp_path / "big.h5") as f:
        assert f["x"][-1] == 3
    assert sorted(os.listdir(tmp_path)) == ["big.h5"]


# Every command that writes -----------------------------------------------------------------
def test_evolve_on_a_full_disk_at_every_stage_then_resume(tmp_path, monkeypatch, capsys):
    """A disk that fills up at any byte of a run (writing experiment.json, creating the run
    files, in a generation, the summary): one line, no temporary file, and --resume completes
    the experiment to the same results as an uninterrupted one."""
    ref = tmp_path / "ref"
    with monkeypatch.context() as m:
        total = FullDisk(m)
        assert cli.main(["evolve", *TINY, "--out", str(ref)]) == 0
    capsys.readouterr()
    for k, fraction in enumerate((0.0, 0.02, 0.25, 0.6, 0.97)):
        out = tmp_path / f"full{k}"
        with monkeypatch.context() as m:
            FullDisk(m, budget=int(fraction * total.written))
            rc, err = run(capsys, "evolve", *TINY, "--out", str(out))
        assert rc == 2 and len(err) == 1 and "Traceback" not in err[0], err
        assert err[0].startswith(f"error: {out}") and "no space left on device (" in err[0], err
        if (out / "experiment.json").exists():  # and says what is saved, truly
            assert f"--resume --out {out}" in err[0], err
        else:
            assert err[0].endswith("(nothing was written)"), err
        no_temporary_files(out) if out.exists() else None
        resume = ["--resume"] if (out / "experiment.json").exists() else []
        assert cli.main(["evolve", *TINY, "--out", str(out), *resume]) == 0
        for name in ("arena10/run0.h5", "arena10/run1.h5"):
            got, want = runlog.read_run(out / name), runlog.read_run(ref / name)
            for key in ("candidates", "candidate_fitness", "population", "best_genome"):
                np.testing.assert_array_equal(got[key], want[key])
        capsys.readouterr()


@pytest.mark.parametrize("argv, target", [
    (["summary", "{exp}"], "{exp}/summary.json"),
    (["crossval", "{exp}", "--overwrite", *RETEST], "{exp}/crossval.h5"),
    (["behaviour", "{exp}", "--overwrite", *RETEST], "{exp}/behaviour.h5"),
    (["report", "{exp}", "--formats", "png"], "{exp}/experiment.json"),  # lists them first
])  # fmt: skip
@pytest.mark.parametrize("failure", ["full disk", "read-only"])
def test_commands_on_a_full_or_read_only_disk(exp, monkeypatch, capsys, argv, target, failure):
    argv = [a.format(exp=exp) for a in argv]
    target = target.format(exp=exp)
    before = files(exp)
    with monkeypatch.context() as m:
        if failure == "full disk":
            FullDisk(m, budget=0)
        else:
            read_only(m, exp)
        rc, err = run(capsys, *argv)
    words = "no space left on device" if failure == "full disk" else "read-only file system"
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {exp}") and err[0].endswith(words), err
    if failure == "full disk":
        assert err[0].startswith(f"error: {target}"), err
    assert files(exp) == before  # nothing already written is lost, nothing half written


def test_a_folder_where_a_file_should_be(exp, capsys):
    shutil.rmtree(exp / "report", ignore_errors=True)
    (exp / "summary.json").unlink()
    (exp / "summary.json").mkdir()
    one_error(*run(capsys, "summary", str(exp)), exp / "summary.json", "is a directory")
    (exp / "report" / "report.md").mkdir(parents=True)
    one_error(*run(capsys, "report", str(exp), "--formats", "png"), exp / "report/report.md",
              "is a directory")  # fmt: skip
    no_temporary_files(exp)


@pytest.mark.parametrize("command", ["evolve", "crossval", "behaviour", "report", "animate"])
def test_an_out_under_a_regular_file(exp, tmp_path, capsys, command):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "sub" / ("x.gif" if command == "animate" else "x")
    argv = {
        "evolve": ["evolve", *TINY, "--out", str(out)],
        "crossval": ["crossval", str(exp), *RETEST, "--out", str(out)],
        "behaviour": ["behaviour", str(exp), *RETEST, "--out", str(out)],
        "report": ["report", str(exp), "--out", str(out)],
        "animate": ["animate", str(exp / "behaviour.h5"), "--out", str(out), "--every", "10"],
    }[command]
    rc, err = run(capsys, *argv)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("error: ") and f"{blocker} is a file, not a directory" in err[0], err
    assert blocker.read_text() == "not a folder"


def test_animate_on_a_full_disk(exp, tmp_path, monkeypatch, capsys):
    from PIL import Image

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Image.Image, "save", full)
    out = tmp_path / "s.gif"
    one_error(*run(capsys, "animate", str(exp / "behaviour.h5"), "--out", str(out), "--every",
                   "10"), out, "no space left on device")  # fmt: skip
    assert sorted(os.listdir(tmp_path)) == ["exp"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_really_read_only_folder(exp, capsys):
    for path in [exp, *exp.rglob("*")]:
        if path.is_dir():
            path.chmod(0o555)
    try:
        rc, err = run(capsys, "summary", str(exp))
    finally:
        for path in [exp, *exp.rglob("*")]:
            if path.is_dir():
                path.chmod(0o755)
    assert rc == 2 and len(err) == 1 and "permission denied" in err[0], err
