"""HDF5 run logs: one file per evolution run, committed atomically per generation.

Schema (version 1) of `runs/<experiment>/arena<L>/run<k>.h5`; read it with h5py or with
`xarray.open_dataset(path, engine="h5netcdf", group="evolution")` (named dimensions):

- root attributes: schema_version, kind = "evolution_run", status ("running" / "complete"),
  generations_complete, run, experiment_seed, seed_sequence_entropy,
  experiment_json (the whole experiment), sim_config_json (this arena's SimConfig: the one
  record of the arena size),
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

Every commit builds the new file in memory, writes it to a temporary file, fsyncs it and
`os.replace`s it over the old file (`h5io.atomic_file`), so a crash leaves either the previous
generation's file or the new one, never a half-written file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .h5io import atomic_file, attach, now, scale, write_array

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


def create(
    path: Path, *, attrs: dict[str, Any], reservoir: np.ndarray, population: int,
    genes: int, repetitions: int,
) -> None:  # fmt: skip
    """Write a new run file with no generation yet (status "running")."""
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind=KIND, status="running")
        f.attrs.update(generations_complete=0, start_time=now(), end_time="")
        f.attrs.update(attrs)
        evo = f.create_group("evolution")
        scale(evo, "generation", None)
        for name, size in (("candidate", population), ("gene", genes),
                           ("repetition", repetitions)):  # fmt: skip
            scale(evo, name, size)
        sizes = {"candidate": population, "gene": genes, "repetition": repetitions}
        for name, (dims, dtype) in ROW_DATASETS.items():
            shape = tuple(sizes[d] for d in dims)
            ds = evo.create_dataset(
                name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                chunks=(16, *shape), compression="gzip",
            )  # fmt: skip
            attach(ds, evo, ("generation", *dims))
        ds = evo.create_dataset(
            "rng_state", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype(), chunks=(16,)
        )
        attach(ds, evo, ("generation",))
        dims = ("hidden", "input") if reservoir.ndim == 2 else ("layer", "hidden", "input")
        write_array(f.create_group("controller"), "reservoir", reservoir, dims)
        f.create_group("checkpoint").attrs.update(generation=0, rng_state="")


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
    with atomic_file(path, "a") as f:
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
    with atomic_file(path, "a") as f:
        evo = f["evolution"]
        for name in (*ROW_DATASETS, "rng_state", "generation"):
            evo[name].resize(generations, axis=0)
        _write_checkpoint(f, generations)
        f.attrs.update(status="running", end_time="")


def update_attrs(path: Path, **attrs: Any) -> None:
    """Set root attributes (e.g. the experiment settings after a resume that extends it)."""
    with atomic_file(path, "a") as f:
        f.attrs.update(attrs)


def mark_complete(path: Path) -> None:
    with atomic_file(path, "a") as f:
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
    """Everything of a run file as NumPy arrays and plain attributes (ValueError if any part
    of it cannot be read)."""
    try:
        return _read_run(path)
    except (OSError, KeyError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: run log is damaged and cannot be read ({exc})") from None


def _read_run(path: Path) -> dict[str, Any]:
    with open_run(path) as f:
        out: dict[str, Any] = {"attrs": {k: plain_value(v) for k, v in f.attrs.items()}}
        evo = f["evolution"]
        for name in ROW_DATASETS:
            out[name] = evo[name][()]
        out["rng_state"] = [json.loads(_str(s)) for s in evo["rng_state"][()]]
        out["reservoir"] = f["controller/reservoir"][()]
        out["generations"] = evo["generation"].shape[0]
    return out


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def plain_value(v):
    """An HDF5 attribute or string element as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v
