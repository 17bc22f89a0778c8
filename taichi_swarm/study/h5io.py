"""Shared HDF5 plumbing: atomic files, provenance attributes, dimension scales.

Every HDF5 file the package writes (run logs, re-tests) goes through `atomic_file`: the file
is built (or edited) in memory and its bytes go through `fsio.write_atomic` (a temporary file
beside the target, fsynced, renamed over it), so a reader never sees a half-written file, a
crash never destroys the previous one, and a full disk or a read-only file system is one clean
error naming the file: HDF5 itself never writes to the disk, so it never meets a failed write
(on which it prints raw text, leaks handles and can crash the process).

Every dataset of every file carries CF-style `long_name` and `units` attributes (docs/runlog.md,
"Labels"): `label_datasets` writes them from the writer's own table (`runlog.VARIABLE_ATTRS`,
`rundir.RETEST_VARIABLES`, `behaviour.VARIABLES`, `robustness.VARIABLES`, `ratios.VARIABLES`,
`adaptive.VARIABLES`) and `SHARED_LABELS` (the dimension scales, the controller arrays and the
re-tests' fitness and seeds); `labels_of` reads them back, from the same tables for a file
written before them.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import gc
import io
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from . import fsio, interrupts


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
        "backend_fast_math": bool(backend.get("fast_math", False)),
        "backend_vector_width": int(backend.get("vector_width") or 0),  # 0: Taichi's own
        **git_info(),
    }


# CF-style (long_name, units) of what the file kinds share: the dimension scales (indices, the
# re-tests' axes), the controller arrays and the re-tests' fitness and seeds. units "1": a
# dimensionless number, a count or an index (CF's convention); "": none, for text (labels,
# JSON). A writer's own table comes first (the run files' and behaviour.h5's fitness and seeds).
SHARED_LABELS: dict[str, tuple[str, str]] = {
    "generation": ("generation", "1"),
    "candidate": ("candidate index in the population", "1"),
    "gene": ("gene index", "1"),
    "repetition": ("repetition (spawn) index", "1"),
    "measure": ("behaviour descriptor index", "1"),
    "cell": ("archive cell index (C order over the descriptor axes)", "1"),
    "segment": ("provenance segment index (the first run, then each resume)", "1"),
    "period": ("controller period index since the spawn (times control_period: time)", "1"),
    "robot": ("robot index", "1"),
    "xy": ("position component (0: x, 1: y)", "1"),
    "hidden": ("reservoir row (hidden neuron)", "1"),
    "input": ("reservoir column (controller input)", "1"),
    "layer": ("reservoir layer", "1"),
    "weight": ("starting weight index", "1"),
    "fixed": ("fixed-array index (the controller has none)", "1"),
    "group": ("robot group index (SimConfig.groups)", "1"),
    "controller_arena": ("arena side the controller was evolved in", "m"),
    "test_arena": ("arena side of the test", "m"),
    "n_robots": ("swarm size N", "1"),
    "distance": ("spawn distance fraction s (of the evolution's spawn distance)", "1"),
    "genome": ("genes of the controller (its evolved parameters)", "1"),
    "reservoir": ("the controller's fixed array (reservoir W_hidden, or starting weights)", "1"),
    "arena": ("arena side L", "m"),
    "run": ("run the controller came from (index k of run<k>.h5)", "1"),
    "fitness": ("fitness F on each held-out spawn (mean field value / G_max)", "1"),
    "seeds": ("held-out spawn seed (docs/model.md §6)", "1"),
}


def label_of(path: str, table: dict[str, tuple[str, str]]) -> tuple[str, str] | None:
    """(long_name, units) of the dataset at `path` (inside its file: "evolution/seeds"): the
    writer's `table` by path, then by name, then SHARED_LABELS (a fixed array's axis<k> too);
    None where none has it."""
    name = path.rsplit("/", 1)[-1]
    for key, where in ((path, table), (name, table), (name, SHARED_LABELS)):
        if key in where:
            return where[key]
    if re.fullmatch(r"axis\d+", name):
        return (f"fixed-array axis {name[4:]}", "1")
    return None


def label_datasets(root: h5py.Group, table: dict[str, tuple[str, str]]) -> None:
    """Give every dataset under `root` (a file or group) its CF-style long_name and units
    (`label_of`; no units attribute where the entry's units are "", text), leaving the ones
    already right alone. A dataset no table names is left unlabelled (the tests catch it)."""

    def visit(path: str, obj) -> None:
        entry = label_of(path, table) if isinstance(obj, h5py.Dataset) else None
        if entry is None:
            return
        long_name, units = entry
        if obj.attrs.get("long_name") != long_name:
            obj.attrs["long_name"] = long_name
        if units and obj.attrs.get("units") != units:
            obj.attrs["units"] = units

    root.visititems(visit)


def labels_of(group: h5py.Group, names, table: dict[str, tuple[str, str]]) -> dict[str, dict]:
    """{name: {"long_name": ..., "units": ...}} of `names` (datasets of `group`, or variables a
    reader derives, such as a loader's time): as the file has them, else from `table` and
    SHARED_LABELS (a file written before the labels); no "units" key for text."""
    out = {}
    for name in names:
        path = f"{group.name.strip('/')}/{name}".lstrip("/")
        entry = label_of(path, table) or ("", "")
        attrs = group[name].attrs if name in group else {}
        long_name, units = attrs.get("long_name", entry[0]), attrs.get("units", entry[1])
        out[name] = {"long_name": str(_text(long_name))}
        if units:
            out[name]["units"] = str(_text(units))
    return out


def _text(v):
    return v.decode() if isinstance(v, bytes) else v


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


IN_MEMORY_BYTES = 256 * 2**20  # files up to this size are built in memory (all but huge ones)


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w", size_hint: int = 0):
    """Write the HDF5 file at `path` atomically: yields an open file, new (mode "w") or the
    existing one to edit (mode "a"), and replaces `path` with it when the block succeeds; on
    failure `path` is untouched and no temporary file is left. Files are built in memory and
    written by `fsio.write_atomic`; a new file expected to pass IN_MEMORY_BYTES (`size_hint`,
    uncompressed bytes) is streamed to its temporary file instead, after a check that the disk
    has room for it. Errors of the file system are `fsio.FileSystemError`s naming `path`."""
    path = Path(path)
    if mode == "w" and size_hint > IN_MEMORY_BYTES:
        with _streamed(path, size_hint) as f:
            yield f
        return
    data = fsio.read_bytes(path) if mode == "a" else b""
    buf = io.BytesIO(data)
    try:
        f = h5py.File(buf, "r+" if mode == "a" else "w")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        yield f
    fsio.write_atomic(path, buf.getbuffer())


@contextlib.contextmanager
def _streamed(path: Path, size_hint: int):
    """atomic_file for a big new file: HDF5 writes its temporary file directly."""
    fsio.make_dirs(path.parent)
    free = fsio.free_bytes(path.parent)
    if free is not None and free < size_hint:
        need = f"it may need {size_hint / 2**20:.0f} MiB; {free / 2**20:.0f} MiB are free"
        raise fsio.FileSystemError(path, f"no space left on device ({need})")
    tmp = fsio.temporary(path)
    hook = sys.unraisablehook
    sys.unraisablehook = _quiet_h5py(hook)  # a failed HDF5 write also fails in its deallocators
    try:
        try:
            f = h5py.File(tmp, "w")
            try:
                yield f
            finally:
                with interrupts.deferred():
                    f.close()
            with interrupts.deferred():
                with open(tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
                fsio.fsync_dir(path.parent)
        except (OSError, RuntimeError) as exc:
            if isinstance(exc, RuntimeError) and fsio.probe(tmp) is None:
                raise  # not the file system's doing
            error = fsio.path_error(exc, path)
            raise error from None
        finally:
            fsio.discard(tmp)
            gc.collect()
    finally:
        sys.unraisablehook = hook


def _quiet_h5py(hook):
    def quiet(unraisable):
        if "h5py" not in repr(getattr(unraisable, "object", "")):
            hook(unraisable)

    return quiet


def fixed_dims(shape: tuple[int, ...], grouped: bool = False) -> tuple[str, ...]:
    """The dimension names of a controller's fixed array (`ControllerLayout.fixed_shape`; with
    `grouped`, a leading group axis): a reservoir's (hidden, input) or (layer, hidden, input),
    the Hebbian starting weights' (weight,), an empty array's (fixed,)."""
    body = tuple(shape[1:] if grouped else shape)
    if body[-2:] == (9, 9):
        tail = ("hidden", "input") if len(body) == 2 else ("layer", "hidden", "input")
    elif len(body) == 1:
        tail = ("weight",) if body[0] else ("fixed",)
    else:
        tail = tuple(f"axis{k}" for k in range(len(body)))
    return (("group",) if grouped else ()) + tail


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
