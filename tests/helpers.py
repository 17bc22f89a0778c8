"""Small helpers shared by the test files (the CLI as a subprocess, HDF5 attribute values)."""

from __future__ import annotations

import contextlib
import errno
import os
import platform
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import taichi as ti

import taichi_swarm as ts
from taichi_swarm.study.runlog import plain_value as plain  # noqa: F401  (re-exported for tests)


def cli(*args: str, cwd: Path | None = None, paths=()) -> subprocess.CompletedProcess:
    """`taichi-swarm ARGS` in a fresh process (its own ti.init), output captured as text;
    `paths` go first on its PYTHONPATH (plug-in modules outside the package)."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    if paths:
        env["PYTHONPATH"] = os.pathsep.join([*map(str, paths),
                                             *filter(None, [env.get("PYTHONPATH")])])  # fmt: skip
    return subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", *args],
        capture_output=True, text=True, timeout=300, cwd=cwd, env=env,
    )  # fmt: skip


# A writer that lets go of a reader stuck on a FIFO, in its own process (h5py blocks in open()
# holding the GIL, so no thread of the stuck process could).
_RELEASE = """
import os, sys, time
path, seconds = sys.argv[1], float(sys.argv[2])
time.sleep(seconds)
while True:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)  # ENXIO while nobody reads
    except OSError:
        time.sleep(0.05)
        continue
    os.close(fd)
    print("released", flush=True)
    time.sleep(seconds)
"""


@contextlib.contextmanager
def fifo(path: Path, seconds: float = 20.0):
    """A FIFO at `path` (whatever stood there removed) for the block. Opening it to read blocks
    until a writer comes, as h5py's open would: should a reader still wait after `seconds`, a
    writer process opens and closes it, so that the test fails instead of hanging; the yielded
    dict's "blocked" says (after the block) whether that happened."""
    path = Path(path)
    path.unlink(missing_ok=True)
    os.mkfifo(path)
    state = {"blocked": False}
    proc = subprocess.Popen([sys.executable, "-c", _RELEASE, str(path), str(seconds)],
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        yield state
    finally:
        proc.kill()
        state["blocked"] = "released" in proc.communicate()[0]


@contextlib.contextmanager
def started(script: str, arg):
    """`python -c script ARG` started in a fresh process (its own ti.init, on the CPU whatever
    TAICHI_SWARM_TEST_ARCH says, cwd the repository root) while the block runs; killed if the
    block raises. Read its output after the block with `marked_line`."""
    env = {k: v for k, v in os.environ.items() if k != "TAICHI_SWARM_TEST_ARCH"}
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(arg)],
        cwd=Path(__file__).resolve().parents[1],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        yield proc
    except BaseException:
        proc.kill()
        proc.communicate()
        raise


def marked_line(proc: subprocess.Popen, mark: str) -> str:
    """The one line of a started process's output that starts with `mark`, less the mark; the
    process must exit 0."""
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, f"{proc.args[-1]} failed:\n{err[-3000:]}"
    lines = [line for line in out.splitlines() if line.startswith(mark)]
    assert len(lines) == 1, out
    return lines[0][len(mark) :]


def marked_outputs(script: str, args: list, mark: str) -> list[str]:
    """Run `python -c script ARG` for every ARG, concurrently, each a fresh process (`started`);
    returns, per ARG, the one line of its output that starts with `mark`, less the mark."""
    with contextlib.ExitStack() as stack:
        procs = [stack.enter_context(started(script, a)) for a in args]
    return [marked_line(proc, mark) for proc in procs]


def is_text(dtype) -> bool:
    return dtype.kind in "OSU"


def assert_labelled(path: Path) -> set[str]:
    """Every dataset of the HDF5 file at `path` has a non-empty CF-style long_name, and a units
    attribute unless it holds text (labels, JSON: CF's units are for numbers); returns the
    datasets' paths. It iterates over the file, not over a table, so a dataset written without
    an entry fails here."""
    seen, missing = set(), []
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                seen.add(name)
                if not plain(obj.attrs.get("long_name", "")):
                    missing.append(f"{name}: no long_name")
                if not is_text(obj.dtype) and "units" not in obj.attrs:
                    missing.append(f"{name}: no units")

        f.visititems(visit)
    assert not missing, f"{path}: {missing}"
    return seen


def strip_labels(path: Path) -> None:
    """The file as it was written before the labels: no long_name or units on any dataset."""
    with h5py.File(path, "a") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                for key in ("long_name", "units"):
                    obj.attrs.pop(key, None)

        f.visititems(visit)


def assert_dataset_labelled(ds) -> None:
    """Every variable and coordinate of an xarray Dataset has a long_name, and units unless it
    holds text."""
    for name, var in ds.variables.items():
        assert var.attrs.get("long_name"), name
        if not is_text(var.dtype):
            assert "units" in var.attrs, name


def assert_versions(attrs) -> None:
    """The software versions a file's provenance attributes must record."""
    assert attrs["package_version"] == ts.__version__
    assert attrs["python_version"] == platform.python_version()
    assert attrs["taichi_version"] == ".".join(map(str, ti.__version__))
    assert attrs["numpy_version"] == np.__version__
    assert attrs["h5py_version"] == h5py.__version__
    assert attrs["hdf5_version"] == h5py.version.hdf5_version


class FullDisk:
    """os.write as on a disk with `budget` bytes left: a write past it writes what fits and
    raises ENOSPC (monkeypatched in; `written` counts the bytes that went through)."""

    def __init__(self, monkeypatch, budget: float = float("inf")):
        self.budget, self.written, self._write = budget, 0, os.write
        monkeypatch.setattr(os, "write", self)

    def __call__(self, fd, data) -> int:
        room = self.budget - self.written
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self._write(fd, bytes(data[: int(min(room, len(data)))]))
        self.written += n
        return n


def read_only(monkeypatch, root: Path) -> None:
    """Every change under `root` fails with EROFS, as on a read-only mount (chmod does not
    stop root): os.open for writing, mkdir, rename, replace, unlink, rmdir."""
    root = str(Path(root).resolve())

    def under(path) -> bool:
        return str(Path(os.fsdecode(path)).resolve()).startswith(root)

    def refuse(path):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))

    real_open = os.open
    writing = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC

    def fake_open(path, flags, *args, **kwargs):
        if flags & writing and under(path):
            refuse(path)
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", fake_open)
    for name in ("mkdir", "unlink", "rmdir", "remove"):
        real = getattr(os, name)
        monkeypatch.setattr(os, name, lambda p, *a, _real=real, **k: refuse(p) if under(p)
                            else _real(p, *a, **k))  # fmt: skip
    for name in ("replace", "rename"):
        real = getattr(os, name)
        monkeypatch.setattr(os, name, lambda s, d, *a, _real=real, **k: refuse(d) if under(d)
                            else _real(s, d, *a, **k))  # fmt: skip


# ---- a stand-in for `sim.evaluate.evaluate` with measures, for MAP-Elites tests without simulation


def me_objective(x: np.ndarray) -> np.ndarray:
    """A smooth fitness in (0, 1] of genomes (..., n), highest at x = 0.5."""
    return np.exp(-((x - 0.5) ** 2).sum(-1) / 8)


def me_descriptors(x: np.ndarray) -> np.ndarray:
    """Three descriptors in [0, 1] of genomes (..., n >= 3): (..., 3)."""
    return np.stack([1 / (1 + np.exp(-x[..., 0])), 1 / (1 + np.exp(-x[..., 1])),
                     np.abs(np.sin(x[..., 2]))], axis=-1)  # fmt: skip


def me_evaluate(cfg, genomes, w_hidden, seeds, reduce=None, measures=()):
    """`evaluate(..., reduce=None, measures=names)`'s contract: fitness (P, R) and measures
    {name: (P, R)}, here from the genomes and spawn seeds (no simulation)."""
    noise = (np.asarray(seeds) % 1000) / 1000.0  # (P, R) in [0, 1)
    fit = me_objective(genomes)[:, None] * (0.9 + 0.2 * noise)
    d = me_descriptors(genomes)
    out = {m: np.clip(d[:, i, None] + 0.05 * (noise - 0.5), 0, 1) for i, m in enumerate(measures)}
    return fit, out


def _tiny_map_elites():
    from taichi_swarm.study.experiment import ExperimentConfig
    from taichi_swarm.study.optimisers.map_elites import MAPElitesConfig

    return ExperimentConfig(
        name="tiny_me", seed=4, arenas=(10.0,), runs=2, repetitions=3, aggregate="median",
        sim={"duration": 1.0},
        optimiser=MAPElitesConfig(population=10, generations=4, cells=(4, 4, 4)),
    )  # fmt: skip


TINY_MAP_ELITES = _tiny_map_elites()  # 1 arena x 2 runs x 4 iterations x 10 candidates x 3
