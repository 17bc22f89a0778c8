"""Shared HDF5 plumbing: atomic file replacement, provenance attributes, dimension scales.

Every file the package writes (run logs, re-tests) goes through `atomic_replace`: the data is
written to a temporary file beside the target, fsynced, and renamed over it, so a reader never
sees a half-written file and a crash never destroys the previous one.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any

import h5py
import numpy as np


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def git_info() -> dict[str, Any]:
    """Commit (40 hex digits) and dirty flag (uncommitted changes to tracked files) of the
    package's checkout. TAICHI_SWARM_COMMIT, where set, names the commit instead (a copied tree
    without .git, as on a GPU machine); "unknown" where neither is there. The one lookup of the
    commit: run logs, re-tests and benchmarks all record this."""
    if os.environ.get("TAICHI_SWARM_COMMIT"):
        return {"git_commit": os.environ["TAICHI_SWARM_COMMIT"], "git_dirty": False}
    root = Path(__file__).resolve().parents[2]
    git = dict(capture_output=True, text=True, timeout=10, check=True)
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], **git)
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                 "--untracked-files=no"], **git)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": "unknown", "git_dirty": False}
    return {"git_commit": commit.stdout.strip(), "git_dirty": bool(status.stdout.strip())}


def short_commit() -> str:
    """`git_info` as benchmarks print it: 7 digits, "-dirty" with uncommitted changes."""
    info = git_info()
    sha = info["git_commit"]
    if len(sha) == 40 and all(c in "0123456789abcdef" for c in sha):
        sha = sha[:7]
    return sha + ("-dirty" if info["git_dirty"] else "")


def provenance(backend: dict) -> dict[str, Any]:
    """Versions, git state and the backend that actually ran, as flat attributes."""
    import taichi

    from .. import __version__

    return {
        "package_version": __version__,
        "python_version": platform.python_version(),
        "taichi_version": ".".join(map(str, taichi.__version__)),
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
        "platform": platform.platform(),
        "backend_arch": str(backend.get("arch")),
        "backend_device": str(backend.get("device")),
        "backend_cpu_threads": int(backend.get("cpu_threads") or 0),
        **git_info(),
    }


def scale(group: h5py.Group, name: str, size: int | None) -> h5py.Dataset:
    if size is None:  # the growing generation dimension
        ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype="i8", chunks=(64,))
    else:
        ds = group.create_dataset(name, data=np.arange(size, dtype="i8"))
    ds.make_scale(name)
    return ds


def attach(ds: h5py.Dataset, group: h5py.Group, dims: tuple[str, ...]) -> None:
    for axis, dim in enumerate(dims):
        ds.dims[axis].attach_scale(group[dim])


def atomic_replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # some filesystems cannot fsync a directory
        pass


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w"):
    """Write the HDF5 file at `path` atomically: yields an open temporary file, new (mode "w")
    or a copy of the existing one to edit (mode "a"), and renames it over `path` on success;
    on failure the temporary file is removed and `path` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if mode == "a":
        shutil.copyfile(path, tmp)
    try:
        with h5py.File(tmp, mode) as f:
            yield f
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    atomic_replace(tmp, path)


def write_array(group: h5py.Group, name: str, data, dims: tuple[str, ...], **kw) -> h5py.Dataset:
    """A dataset with its axes attached to the dimension scales `dims` (created on demand as
    0..n-1 unless the group already has them)."""
    data = np.asarray(data)
    for d, n in zip(dims, data.shape, strict=True):
        if d not in group:
            scale(group, d, n)
    ds = group.create_dataset(name, data=data, **kw)
    attach(ds, group, dims)
    return ds
