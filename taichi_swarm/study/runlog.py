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
  row_sha256 (generation) the SHA-256 of each generation's row (every dataset above but the
  timing, and rng_state), checked by every reader: resume trusts no row that fails it.
- run files of CMA-ES and MAP-Elites (`optimiser_layout`; the root attribute row_datasets_json
  lists their rows in checksum order, optimiser_config_json replaces de_config_json): no
  population / population_fitness; fitness (generation, candidate) the aggregate over
  repetitions that the optimiser was told; rng_state the optimiser's progress (iteration,
  restarts, sigma, ...) as JSON, which resume does not need (it replays the candidates and
  fitness); MAP-Elites adds descriptors (generation, candidate, measure), qd_score, coverage
  (generation) and archive_objective (generation, cell), the archive's best per cell, NaN empty.
- dataset `provenance` (segment): one JSON record per segment of the run (the first, then one
  per resume): first_generation, start_time and the provenance attributes of the process that
  computed generations first_generation.. (the root attributes are the first segment's).
- group `controller`: reservoir (hidden, input) for "original", (layer, hidden, input) "paper".
- group `checkpoint`: population, fitness, best_genome, best_fitness of the last generation,
  attributes generation (generations told) and rng_state (JSON), a copy of the last row.
  `--resume` rebuilds the DE state from the rows: the last one, and the population row before
  it (the population before the last selection, which DE "original" builds trials from).

Every dataset, dimension scales included, carries CF-style long_name and units attributes
(VARIABLE_ATTRS, then `h5io.SHARED_LABELS`; docs/runlog.md "Labels"), set by every writer here.

Every commit builds the new file in memory, writes it to a temporary file, fsyncs it and
`os.replace`s it over the old file (`h5io.atomic_file`), so a crash leaves either the previous
generation's file or the new one, never a half-written file.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .fsio import PathError, check_regular
from .h5io import atomic_file, attach, fixed_dims, label_datasets, now, scale, write_array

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
# The rows of the other optimisers (CMA-ES, MAP-Elites): no population; `fitness` the aggregate
# over repetitions that the optimiser was told; then the optimiser's own datasets (`extra`).
OPTIMISER_DATASETS = {
    "candidates": (("candidate", "gene"), "f8"),
    "candidate_fitness": (("candidate", "repetition"), "f8"),
    "seeds": (("candidate", "repetition"), "u8"),
    "fitness": (("candidate",), "f8"),
    "best_fitness": ((), "f8"),
    "best_genome": (("gene",), "f8"),
    "evaluation_seconds": ((), "f8"),
}
LAYOUT_ATTR = "row_datasets_json"  # absent: a DE file (ROW_DATASETS)
# CF-style labels (long_name, units) of every dataset of a run file (units "1": a dimensionless
# number; "": text, no units attribute), by name or by path inside the file; the dimension scales
# and the reservoir are h5io.SHARED_LABELS'. xarray labels its plots with them
# (`best_fitness.plot()`: "best fitness so far [1]"); attributes are not part of a row's
# checksum, and files written before them gain them at their next commit
VARIABLE_ATTRS = {
    "candidates": ("genes of each candidate evaluated", "1"),
    "candidate_fitness": ("fitness on each spawn (mean field under the robots / G_max)", "1"),
    "seeds": ("spawn seed of each repetition", "1"),
    "population": ("DE population after selection", "1"),
    "population_fitness": ("fitness of the population after selection", "1"),
    "fitness": ("fitness the optimiser was told (aggregate of the repetitions)", "1"),
    "best_fitness": ("best fitness so far", "1"),
    "best_genome": ("best genome so far", "1"),
    "evaluation_seconds": ("wall time of the generation's batched evaluation", "s"),
    "descriptors": ("behaviour descriptors of each candidate", "1"),
    "qd_score": ("QD score of the archive", "1"),
    "coverage": ("share of the archive's cells filled", "1"),
    "archive_objective": ("objective of the elite in each cell (NaN: empty)", "1"),
    "rng_state": ("the optimiser's state after the generation (JSON)", ""),
    "row_sha256": ("SHA-256 of the generation's row", ""),
    "provenance": ("provenance of each segment of the run (JSON)", ""),
    "checkpoint/population": ("DE population after the last generation's selection", "1"),
    "checkpoint/fitness": ("fitness of the population after the last generation", "1"),
    "checkpoint/best_genome": ("best genome after the last generation", "1"),
    "checkpoint/best_fitness": ("best fitness after the last generation", "1"),
}


def label(f: h5py.File) -> None:
    """Give every dataset of a run file its long_name and units (VARIABLE_ATTRS, then
    h5io.SHARED_LABELS): called by every writer of the file, so an older file gains them."""
    label_datasets(f, VARIABLE_ATTRS)


def _checksummed(layout) -> tuple[str, ...]:
    return tuple(name for name in layout if name != "evaluation_seconds")


# What a row's checksum covers: every dataset of the row but the timing, then rng_state.
CHECKSUMMED = _checksummed(ROW_DATASETS)


def optimiser_layout(extra: dict | None = None) -> dict[str, tuple[tuple[str, ...], str]]:
    """The row datasets of a CMA-ES / MAP-Elites run file: OPTIMISER_DATASETS, then `extra`."""
    return {**OPTIMISER_DATASETS, **(extra or {})}


def layout_of(f: h5py.File) -> dict[str, tuple[tuple[str, ...], str]]:
    """The row datasets (name -> (dims, dtype)) of an open run file, in checksum order."""
    text = f.attrs.get(LAYOUT_ATTR)
    if text is None:
        return ROW_DATASETS
    return {name: (tuple(dims), dtype) for name, dims, dtype in json.loads(plain_value(text))}


def _growing(layout) -> tuple[str, ...]:
    return (*layout, "rng_state", "row_sha256", "generation")  # one entry per generation


GROWING = _growing(ROW_DATASETS)


def row_checksum(row: dict[str, Any], rng_state_json: str, layout=ROW_DATASETS) -> str:
    """SHA-256 (hex) of one generation's row as stored: each dataset of the layout but the
    timing (CHECKSUMMED for DE) in its stored dtype, C order, with its name and shape, then the
    rng_state JSON."""
    h = hashlib.sha256()
    for name in _checksummed(layout):
        a = np.ascontiguousarray(row[name], dtype=layout[name][1])
        h.update(f"{name}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(rng_state_json.encode())
    return h.hexdigest()


def _segment(first_generation: int, record: dict[str, Any]) -> str:
    return json.dumps({"first_generation": int(first_generation), "start_time": now(),
                       **record}, sort_keys=True)  # fmt: skip


def create(
    path: Path, *, attrs: dict[str, Any], reservoir: np.ndarray, population: int,
    genes: int, repetitions: int, segment: dict[str, Any] | None = None,
    layout: dict | None = None, sizes: dict[str, int] | None = None,
) -> None:  # fmt: skip
    """Write a new run file with no generation yet (status "running"); `segment` is the
    provenance record of its first segment (default: none); `layout` the row datasets of an
    optimiser other than DE (`optimiser_layout`, recorded as attribute row_datasets_json) with
    the `sizes` of its extra dimensions."""
    with atomic_file(path) as f:
        f.attrs.update(schema_version=SCHEMA_VERSION, kind=KIND, status="running")
        f.attrs.update(generations_complete=0, start_time=now(), end_time="")
        f.attrs.update(attrs)
        if layout is not None:
            f.attrs[LAYOUT_ATTR] = json.dumps([[n, list(d), t] for n, (d, t) in layout.items()])
        layout = layout or ROW_DATASETS
        evo = f.create_group("evolution")
        scale(evo, "generation", None)
        sizes = {"candidate": population, "gene": genes, "repetition": repetitions,
                 **(sizes or {})}  # fmt: skip
        for name, size in sizes.items():
            scale(evo, name, size)
        for name, (dims, dtype) in layout.items():
            shape = tuple(sizes[d] for d in dims)
            ds = evo.create_dataset(
                name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                chunks=(16, *shape), compression="gzip",
            )  # fmt: skip
            attach(ds, evo, ("generation", *dims))
        for name in ("rng_state", "row_sha256"):
            ds = evo.create_dataset(
                name, shape=(0,), maxshape=(None,), dtype=h5py.string_dtype(), chunks=(16,)
            )
            attach(ds, evo, ("generation",))
        _set_segments(f, [] if segment is None else [_segment(0, segment)])
        write_array(f.create_group("controller"), "reservoir", reservoir,
                    fixed_dims(reservoir.shape))  # fmt: skip
        f.create_group("checkpoint").attrs.update(generation=0, rng_state="")
        label(f)


CHECKPOINT = {"population": "population", "fitness": "population_fitness",
              "best_genome": "best_genome", "best_fitness": "best_fitness"}  # fmt: skip


def _write_checkpoint(f: h5py.File, g: int) -> None:
    """Copy generation row g - 1 (the last one; none if g = 0) into the checkpoint group (the
    CHECKPOINT datasets the file's rows have)."""
    evo, ck = f["evolution"], f["checkpoint"]
    layout = layout_of(f)
    for name, src in CHECKPOINT.items():
        if src not in layout:
            continue
        if name in ck:
            del ck[name]
        if g > 0:
            ck.create_dataset(name, data=evo[src][g - 1])
    ck.attrs.update(generation=g, rng_state=_str(evo["rng_state"][g - 1]) if g > 0 else "")
    f.attrs["generations_complete"] = g
    label(f)  # the new checkpoint datasets; a file from before the labels gains them


def append_generation(path: Path, row: dict[str, Any], rng_state: dict, generation: int) -> None:
    """Commit one generation's row (arrays named as the file's row datasets: ROW_DATASETS for
    DE), its checksum and the checkpoint."""
    with atomic_file(path, "a") as f:
        evo = f["evolution"]
        layout = layout_of(f)
        g = evo["generation"].shape[0]
        if g != generation:
            raise RuntimeError(f"{path}: holds {g} generations, cannot append {generation}")
        _add_checksums(evo, g, layout)
        state = json.dumps(rng_state)
        for name in _growing(layout):
            evo[name].resize(g + 1, axis=0)
        evo["generation"][g] = g
        for name in layout:
            evo[name][g] = row[name]
        evo["rng_state"][g] = state
        evo["row_sha256"][g] = row_checksum(row, state, layout)
        _write_checkpoint(f, g + 1)
        f.attrs.update(status="running", end_time="")


def _add_checksums(evo: h5py.Group, g: int, layout=ROW_DATASETS) -> None:
    """Give a file written before row checksums existed its row_sha256 (of the rows as they
    are: its readers checked their lengths)."""
    if "row_sha256" in evo:
        return
    ds = evo.create_dataset("row_sha256", shape=(g,), maxshape=(None,), chunks=(16,),
                            dtype=h5py.string_dtype())  # fmt: skip
    attach(ds, evo, ("generation",))
    for k in range(g):
        row = {name: evo[name][k] for name in _checksummed(layout)}
        ds[k] = row_checksum(row, _str(evo["rng_state"][k]), layout)


def truncate(path: Path, generations: int) -> None:
    """Drop generations beyond `generations` (resume brings all runs to the same generation)."""
    with atomic_file(path, "a") as f:
        evo, layout = f["evolution"], layout_of(f)
        _add_checksums(evo, evo["generation"].shape[0], layout)
        for name in _growing(layout):
            evo[name].resize(generations, axis=0)
        _write_checkpoint(f, generations)
        f.attrs.update(status="running", end_time="")


def reseal(path: Path) -> None:
    """Recompute every row's checksum and the checkpoint of a run file whose rows were changed
    on purpose (by a tool or a test); after it, readers take the changed rows as written."""
    with atomic_file(path, "a") as f:
        evo = f["evolution"]
        g = evo["generation"].shape[0]
        if "row_sha256" in evo:
            del evo["row_sha256"]
        _add_checksums(evo, g, layout_of(f))
        _write_checkpoint(f, g)


def begin_segment(path: Path, first_generation: int, record: dict[str, Any],
                  **attrs: Any) -> None:  # fmt: skip
    """Record the provenance of a new segment (a resume from `first_generation`) and set root
    attributes `attrs`. Segments that start at or after first_generation computed nothing that
    is kept (their generations were dropped, or they made none) and are replaced."""
    with atomic_file(path, "a") as f:
        if "provenance" in f:
            kept = [s for s in (_str(v) for v in f["provenance"][()])
                    if json.loads(s)["first_generation"] < first_generation]  # fmt: skip
        else:  # a file from before segments: its first segment is the one of its root
            first = {k: plain_value(v) for k, v in f.attrs.items() if k in record}
            start = plain_value(f.attrs.get("start_time", ""))
            kept = [json.dumps({"first_generation": 0, "start_time": start, **first},
                               sort_keys=True)] if first_generation > 0 else []  # fmt: skip
        _set_segments(f, [*kept, _segment(first_generation, record)])
        f.attrs.update(attrs)
        label(f)


def _set_segments(f: h5py.File, records: list[str]) -> None:
    """The root dataset `provenance` (dimension `segment`): one JSON record per segment."""
    for name in ("provenance", "segment"):
        if name in f:
            del f[name]
    scale(f, "segment", len(records))
    ds = f.create_dataset("provenance", data=np.array(records, dtype=object),
                          dtype=h5py.string_dtype(), shape=(len(records),))  # fmt: skip
    attach(ds, f, ("segment",))


def mark_complete(path: Path) -> None:
    with atomic_file(path, "a") as f:
        f.attrs.update(status="complete", end_time=now())


def open_run(path: Path) -> h5py.File:
    """Open a run file read-only, with a one-line error if it is not a readable v1 run log."""
    path = check_regular(path)  # a FIFO or a device: h5py's open would block, or never end
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        why = f"not a readable HDF5 run log (corrupt or truncated: {exc})"
        raise PathError(path, why) from None
    kind, version = f.attrs.get("kind"), f.attrs.get("schema_version")
    if kind != KIND or version != SCHEMA_VERSION:
        f.close()
        got = f"got kind {kind!r} schema_version {version!r}"
        raise PathError(
            path, f"expected a run log of kind {KIND!r} schema_version {SCHEMA_VERSION}, {got}"
        )
    if "evolution" not in f or "checkpoint" not in f or "controller" not in f:
        f.close()
        raise PathError(path, "run log lacks its evolution/checkpoint/controller groups")
    return f


def held_generations(path: Path) -> int:
    """The generations a run file says it holds (`generations_complete`), 0 where it is missing,
    not a regular file or unreadable: attributes only, without HDF5 file locks, so it is quick
    and safe after an interrupt and while another process writes the file."""
    try:
        check_regular(path)
        with h5py.File(path, "r", locking=False) as f:
            return int(f.attrs.get("generations_complete", 0))
    except (OSError, ValueError, TypeError):
        return 0


def read_run(path: Path) -> dict[str, Any]:
    """Everything of a run file as NumPy arrays and plain attributes, checked (`verify`); a
    PathError (a ValueError) naming the file and what is wrong if any part of it is not right."""
    try:
        return _read_run(path)
    except (OSError, KeyError, json.JSONDecodeError) as exc:
        raise PathError(path, f"run log is damaged and cannot be read ({exc})") from None


def _read_run(path: Path) -> dict[str, Any]:
    with open_run(path) as f:
        verify(f, path)
        out: dict[str, Any] = {"attrs": {k: plain_value(v) for k, v in f.attrs.items()}}
        evo = f["evolution"]
        out["row_datasets"] = layout_of(f)
        for name in out["row_datasets"]:
            out[name] = evo[name][()]
        out["rng_state"] = [json.loads(_str(s)) for s in evo["rng_state"][()]]
        out["reservoir"] = f["controller/reservoir"][()]
        out["generations"] = evo["generation"].shape[0]
        out["provenance"] = [json.loads(_str(s)) for s in f["provenance"][()]] if (
            "provenance" in f) else []  # fmt: skip
    return out


def verify(f: h5py.File, path: Path) -> None:
    """Check that an open run file is whole: every dataset holds one entry per generation
    (generations_complete, evolution/generation, the checkpoint), of the right shape, and every
    row matches its checksum (files from before checksums: the lengths only). Raises a
    PathError "<path>: damaged run log: <what>"."""

    def damaged(what: str):
        raise PathError(path, f"damaged run log: {what}")

    evo = f["evolution"]
    g = evo["generation"].shape[0]
    recorded = plain_value(f.attrs.get("generations_complete"))
    if recorded != g:
        damaged(f"generations_complete = {recorded!r} but evolution/generation holds {g}")
    if not np.array_equal(evo["generation"][()], np.arange(g)):
        damaged(f"evolution/generation is not 0..{g - 1}")
    layout = layout_of(f)
    dims_used = {d for dims, _ in layout.values() for d in dims}
    sizes = {d: evo[d].shape[0] for d in dims_used if d in evo}
    rows = {**{n: dims for n, (dims, _) in layout.items()}, "rng_state": ()}
    if "row_sha256" in evo:
        rows["row_sha256"] = ()
    for name, dims in rows.items():
        if name not in evo:
            damaged(f"evolution/{name} is missing")
        shape, want = evo[name].shape, (g, *(sizes.get(d) for d in dims))
        if shape[:1] != want[:1]:
            held = f"{shape[0]} generation{'' if shape[0] == 1 else 's'}"
            damaged(f"evolution/{name} holds {held}, the file {g}")
        if shape != want:
            damaged(f"evolution/{name} has shape {shape}, expected {want}")
    ck = f["checkpoint"]
    if plain_value(ck.attrs.get("generation")) != g:
        damaged(f"checkpoint generation = {plain_value(ck.attrs.get('generation'))!r}, not {g}")
    if "row_sha256" not in evo:
        return
    data = {name: evo[name][()] for name in _checksummed(layout)}
    states, sums = evo["rng_state"][()], evo["row_sha256"][()]
    for k in range(g):
        row = {name: data[name][k] for name in _checksummed(layout)}
        if row_checksum(row, _str(states[k]), layout) != _str(sums[k]):
            damaged(f"generation {k} does not match its checksum (evolution/row_sha256): its "
                    "data changed after it was written")  # fmt: skip
    for name, src in CHECKPOINT.items():
        if g and src in layout and not np.array_equal(ck[name][()], data[src][g - 1]):
            damaged(f"checkpoint/{name} is not generation {g - 1}'s {src}")


def content_hash(data: dict[str, Any]) -> str:
    """SHA-256 (hex) of what a run file holds for its readers (`read_run`'s data): its status,
    run, seed, model and reservoir, and every generation's row; not its timings or provenance,
    so a file that is only re-marked complete keeps its hash."""
    h = hashlib.sha256()
    attrs = data["attrs"]
    for key in ("status", "run", "experiment_seed", "sim_config_json"):
        h.update(f"{key}={attrs.get(key)!r};".encode())
    h.update(np.ascontiguousarray(data["reservoir"], dtype="f8").tobytes())
    layout = data.get("row_datasets", ROW_DATASETS)
    for g in range(data["generations"]):
        row = {name: data[name][g] for name in _checksummed(layout)}
        h.update(row_checksum(row, json.dumps(data["rng_state"][g]), layout).encode())
    return h.hexdigest()


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def plain_value(v):
    """An HDF5 attribute or string element as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v
