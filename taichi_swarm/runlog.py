"""HDF5 run logs: one file per evolution run, committed atomically per generation.

Schema (version 1) of `runs/<experiment>/arena<L>/run<k>.h5`; read it with h5py or with
`xarray.open_dataset(path, engine="h5netcdf", group="evolution")` (named dimensions):

- root attributes: schema_version, kind = "evolution_run", status ("running" / "complete"),
  generations_complete, arena_size, run, experiment_seed, seed_sequence_entropy,
  experiment_json (the whole experiment), sim_config_json (this arena's SimConfig),
  de_config_json, provenance (package, Python, Taichi, NumPy, h5py, HDF5 versions, git commit
  and dirty flag, backend arch and device) as `*_version`, `git_*`, `backend_*` attributes,
  start_time, end_time (ISO 8601, UTC).
- group `evolution`, dimensions generation (grows) x candidate x gene x repetition:
  candidates (generation, candidate, gene) genomes evaluated in the generation;
  candidate_fitness (generation, candidate, repetition) per spawn; seeds (same dims, uint64)
  the spawn seeds; population / population_fitness after selection; best_fitness (generation)
  and best_genome (generation, gene) best so far; rng_state (generation) the DE generator
  state after the generation as JSON; evaluation_seconds (generation) wall time.
- group `controller`: reservoir (hidden, input) for "original", (layer, hidden, input) "paper".
- group `checkpoint`: population, fitness, best_genome, best_fitness of the last generation,
  attributes generation (generations told) and rng_state (JSON): what `--resume` reads.

Every commit writes a temporary copy, fsyncs it and `os.replace`s it over the old file, so a
crash leaves either the previous generation's file or the new one, never a half-written file.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any

import h5py
import numpy as np

SCHEMA_VERSION = 1
KIND = "evolution_run"
ROW_DATASETS = {
    # name: (dims after generation, dtype)
    "candidates": (("candidate", "gene"), "f8"),
    "candidate_fitness": (("candidate", "repetition"), "f8"),
    "seeds": (("candidate", "repetition"), "u8"),
    "population": (("candidate", "gene"), "f8"),
    "population_fitness": (("candidate",), "f8"),
    "best_fitness": ((), "f8"),
    "best_genome": (("gene",), "f8"),
    "evaluation_seconds": ((), "f8"),
}


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def git_info() -> dict[str, Any]:
    """Commit and dirty flag of the package's checkout ("unknown" outside a git tree)."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
            timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        dirty = bool(
            subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=10,
                check=True,
            ).stdout.strip()  # fmt: skip
        )
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": "unknown", "git_dirty": False}
    return {"git_commit": commit, "git_dirty": dirty}


def provenance(backend: dict) -> dict[str, Any]:
    """Versions, git state and the backend that actually ran, as flat attributes."""
    import taichi

    from . import __version__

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


def _scale(group: h5py.Group, name: str, size: int | None) -> h5py.Dataset:
    if size is None:  # the growing generation dimension
        ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype="i8", chunks=(64,))
    else:
        ds = group.create_dataset(name, data=np.arange(size, dtype="i8"))
    ds.make_scale(name)
    return ds


def _attach(ds: h5py.Dataset, group: h5py.Group, dims: tuple[str, ...]) -> None:
    for axis, dim in enumerate(dims):
        ds.dims[axis].attach_scale(group[dim])


def _fsync_replace(tmp: Path, path: Path) -> None:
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


def create(
    path: Path, *, attrs: dict[str, Any], reservoir: np.ndarray, population: int,
    genes: int, repetitions: int,
) -> None:  # fmt: skip
    """Write a new run file with no generation yet (status "running")."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind=KIND, status="running")
        f.attrs.update(generations_complete=0, start_time=now(), end_time="")
        f.attrs.update(attrs)
        evo = f.create_group("evolution")
        _scale(evo, "generation", None)
        for name, size in (("candidate", population), ("gene", genes),
                           ("repetition", repetitions)):  # fmt: skip
            _scale(evo, name, size)
        sizes = {"candidate": population, "gene": genes, "repetition": repetitions}
        for name, (dims, dtype) in ROW_DATASETS.items():
            shape = tuple(sizes[d] for d in dims)
            ds = evo.create_dataset(
                name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                chunks=(16, *shape), compression="gzip",
            )  # fmt: skip
            _attach(ds, evo, ("generation", *dims))
        ds = evo.create_dataset(
            "rng_state", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype(), chunks=(16,)
        )
        _attach(ds, evo, ("generation",))
        ctl = f.create_group("controller")
        dims = ("hidden", "input") if reservoir.ndim == 2 else ("layer", "hidden", "input")
        for d, size in zip(dims, reservoir.shape, strict=True):
            _scale(ctl, d, size)
        ds = ctl.create_dataset("reservoir", data=reservoir)
        _attach(ds, ctl, dims)
        f.create_group("checkpoint").attrs.update(generation=0, rng_state="")
    _fsync_replace(tmp, path)


@contextlib.contextmanager
def _commit(path: Path):
    """Edit a copy of the file, then atomically put it in place (the old file is untouched
    if anything fails on the way)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    shutil.copyfile(path, tmp)
    try:
        with h5py.File(tmp, "a") as f:
            yield f
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_replace(tmp, path)


CHECKPOINT = {"population": "population", "fitness": "population_fitness",
              "best_genome": "best_genome", "best_fitness": "best_fitness"}  # fmt: skip


def _write_checkpoint(f: h5py.File, g: int) -> None:
    """Copy generation row g - 1 (the last one; none if g = 0) into the checkpoint group."""
    evo, ck = f["evolution"], f["checkpoint"]
    for name, src in CHECKPOINT.items():
        if name in ck:
            del ck[name]
        if g > 0:
            ck.create_dataset(name, data=evo[src][g - 1])
    ck.attrs.update(generation=g, rng_state=_str(evo["rng_state"][g - 1]) if g > 0 else "")
    f.attrs["generations_complete"] = g


def append_generation(path: Path, row: dict[str, Any], rng_state: dict, generation: int) -> None:
    """Commit one generation's row (arrays named as ROW_DATASETS) and the checkpoint."""
    with _commit(path) as f:
        evo = f["evolution"]
        g = evo["generation"].shape[0]
        if g != generation:
            raise RuntimeError(f"{path}: holds {g} generations, cannot append {generation}")
        for name in (*ROW_DATASETS, "rng_state", "generation"):
            evo[name].resize(g + 1, axis=0)
        evo["generation"][g] = g
        for name in ROW_DATASETS:
            evo[name][g] = row[name]
        evo["rng_state"][g] = json.dumps(rng_state)
        _write_checkpoint(f, g + 1)
        f.attrs.update(status="running", end_time="")


def truncate(path: Path, generations: int) -> None:
    """Drop generations beyond `generations` (resume brings all runs to the same generation)."""
    with _commit(path) as f:
        evo = f["evolution"]
        for name in (*ROW_DATASETS, "rng_state", "generation"):
            evo[name].resize(generations, axis=0)
        _write_checkpoint(f, generations)
        f.attrs.update(status="running", end_time="")


def mark_complete(path: Path) -> None:
    with _commit(path) as f:
        f.attrs.update(status="complete", end_time=now())


def open_run(path: Path) -> h5py.File:
    """Open a run file read-only, with a one-line error if it is not a readable v1 run log."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(
            f"{path}: not a readable HDF5 run log (corrupt or truncated: {exc})"
        ) from None
    kind, version = f.attrs.get("kind"), f.attrs.get("schema_version")
    if kind != KIND or version != SCHEMA_VERSION:
        f.close()
        raise ValueError(
            f"{path}: expected a run log of kind {KIND!r} schema_version {SCHEMA_VERSION}, "
            f"got kind {kind!r} schema_version {version!r}"
        )
    if "evolution" not in f or "checkpoint" not in f or "controller" not in f:
        f.close()
        raise ValueError(f"{path}: run log lacks its evolution/checkpoint/controller groups")
    return f


def read_run(path: Path) -> dict[str, Any]:
    """Everything of a run file as NumPy arrays and plain attributes."""
    with open_run(path) as f:
        out: dict[str, Any] = {"attrs": {k: _plain(v) for k, v in f.attrs.items()}}
        evo = f["evolution"]
        for name in ROW_DATASETS:
            out[name] = evo[name][()]
        out["rng_state"] = [json.loads(_str(s)) for s in evo["rng_state"][()]]
        out["reservoir"] = f["controller/reservoir"][()]
        out["generations"] = evo["generation"].shape[0]
    return out


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v
