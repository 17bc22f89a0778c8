"""The runs directory of an experiment (docs/model.md §8 and docs/api.md; docs/runlog.md): where
each file lives, which runs are complete, each arena's best controller, and reading re-test files.

    runs/<name>/experiment.json           the experiment (`ExperimentConfig.to_dict`)
    runs/<name>/arena<L>/run<k>.h5        one evolution run (`runlog`)
    runs/<name>/summary.json              `summary.summarize`
    runs/<name>/{crossval,scalability,behaviour}.h5, report/   re-tests and the report

Every reader of these paths goes through this module; an arena's folder name is derived from
`ExperimentConfig.arena_folder`, never parsed back.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..config import SimConfig
from . import fsio, runlog
from .experiment import ExperimentConfig
from .h5io import labels_of
from .lock import LOCK_FILE, experiment_lock, inside

EXPERIMENT_FILE = "experiment.json"
SUMMARY_FILE = "summary.json"
RETEST_FILES = ("crossval.h5", "scalability.h5", "behaviour.h5")
RETEST_AXIS = {"crossval": "test_arena", "scalability": "n_robots"}  # the second axis of a table
# CF-style (long_name, units) of the datasets of crossval.h5 and scalability.h5 beyond
# h5io.SHARED_LABELS (their axes and controller arrays): written by `retests.write`, read back
# by `read_retest` (from here for a file written before them)
RETEST_VARIABLES = {
    "final_positions": ("robot positions at the end of the run (NaN beyond the N tested)", "m"),
    "evolution_fitness": ("the controller's final best-so-far fitness during evolution", "1"),
}


def run_paths(out_dir: Path, exp: ExperimentConfig, arena: float) -> list[Path]:
    """runs/<name>/arena<L>/run<k>.h5 for k = 0 .. runs - 1."""
    return [Path(out_dir) / exp.arena_folder(arena) / f"run{k}.h5" for k in range(exp.runs)]


def existing_outputs(out_dir: Path) -> list[Path]:
    """Files that make out_dir an experiment directory."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return []
    names = (EXPERIMENT_FILE, SUMMARY_FILE, *RETEST_FILES)
    found = [out_dir / n for n in names if (out_dir / n).exists()]
    return found + sorted(out_dir.glob("arena*/run*.h5"))


# The manifest: experiment.json lists every file the experiment wrote into its directory, as
# paths relative to it, and only those are removed by `evolve --overwrite`. A writer records a
# file before it writes it (a crash in between leaves a listed file that is not there, never an
# unlisted one), under the experiment's lock; experiment.json is replaced atomically each time.
MANIFEST_KEY = "written_files"
REPORT_SUFFIXES = (".png", ".pdf", ".svg")
# A cluster's work unit holds `arena<L>/run<k>.h5.lock` while it writes that run (study.cluster);
# a killed worker can leave one behind, which belongs to the experiment like a `.tmp` file.
UNIT_LOCK_SUFFIX = ".lock"


def _read_json(out_dir: Path) -> dict:
    path = Path(out_dir) / EXPERIMENT_FILE
    if not path.exists():  # something else than a file there: `read_bytes` names it
        raise ValueError(f"{out_dir}: not an experiment directory (no {EXPERIMENT_FILE})")
    try:
        data = json.loads(fsio.read_bytes(path))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a table of settings")
    return data


def manifest(out_dir: str | Path) -> list[str]:
    """The files (relative paths) the experiment in out_dir wrote there, experiment.json
    included. An experiment.json from before the manifest names none: then its files are
    taken to be those the package writes (its runs, summary, re-tests and report figures)."""
    out_dir = Path(out_dir)
    data = _read_json(out_dir)
    if MANIFEST_KEY in data:
        return sorted({EXPERIMENT_FILE, *data[MANIFEST_KEY]})
    exp = ExperimentConfig.from_dict({k: v for k, v in data.items() if k != MANIFEST_KEY},
                                     where=str(out_dir / EXPERIMENT_FILE))  # fmt: skip
    names = {EXPERIMENT_FILE, SUMMARY_FILE, *RETEST_FILES}
    names |= {str(p.relative_to(out_dir)) for a in exp.arenas for p in run_paths(out_dir, exp, a)}
    report = out_dir / "report"
    if report.is_dir():
        names |= {f"report/{p.name}" for p in report.iterdir()
                  if p.suffix in REPORT_SUFFIXES or p.name == "report.md"}  # fmt: skip
    return sorted(n for n in names if (out_dir / n).exists())


def write_experiment(out_dir: Path, exp: ExperimentConfig, written: list[str] = ()) -> None:
    """experiment.json: the experiment's settings and its manifest (kept, plus `written`)."""
    out_dir = Path(out_dir)
    kept = manifest(out_dir) if (out_dir / EXPERIMENT_FILE).is_file() else []
    names = sorted({*kept, *written} - {EXPERIMENT_FILE})
    write_json_atomic(out_dir / EXPERIMENT_FILE, {**exp.to_dict(), MANIFEST_KEY: names})


def record_written(out_dir: str | Path, *paths: str | Path) -> None:
    """Add the paths that lie inside out_dir to its manifest, before they are written."""
    out_dir = Path(out_dir)
    mine = [os.path.relpath(os.path.realpath(p), os.path.realpath(out_dir)) for p in paths
            if inside(p, out_dir)]  # fmt: skip
    if not mine:
        return
    data = _read_json(out_dir)
    names = set(manifest(out_dir)) - {EXPERIMENT_FILE}
    new = names | {Path(m).as_posix() for m in mine}
    if new != names or MANIFEST_KEY not in data:
        write_json_atomic(out_dir / EXPERIMENT_FILE, {**data, MANIFEST_KEY: sorted(new)})


def foreign_files(out_dir: str | Path) -> list[str]:
    """Files in out_dir that its experiment did not write (not in its manifest, not the
    temporary file or a cluster unit's lock file of one, not the lock): what `evolve
    --overwrite` refuses to remove."""
    out_dir = Path(out_dir)
    owned = set(manifest(out_dir)) | {LOCK_FILE}
    owned |= {f"{n}{suffix}" for n in owned for suffix in (".tmp", UNIT_LOCK_SUFFIX)}
    found = (str(p.relative_to(out_dir)) for p in out_dir.rglob("*") if not p.is_dir())
    return sorted(n for n in found if Path(n).as_posix() not in owned)


def discard_temporaries(out_dir: str | Path, also: list[Path] = ()) -> None:
    """Remove what a SIGKILL mid-commit leaves: the `.tmp` files of the experiment's files (its
    manifest, and `also`); the committed file beside each is intact."""
    out_dir = Path(out_dir)
    names = manifest(out_dir) if (out_dir / EXPERIMENT_FILE).is_file() else [EXPERIMENT_FILE]
    for path in [*(out_dir / n for n in names), *also]:
        fsio.discard(fsio.temporary(Path(path)))


def remove_owned(out_dir: str | Path) -> None:
    """Remove the files of the experiment's manifest (and their temporary and unit lock
    files), then the folders that became empty; experiment.json goes last."""
    out_dir = Path(out_dir)
    names = manifest(out_dir)
    for name in sorted(names, key=lambda n: n == EXPERIMENT_FILE):
        lock = out_dir / f"{name}{UNIT_LOCK_SUFFIX}"
        for path in (out_dir / name, fsio.temporary(out_dir / name), lock):
            try:
                path.unlink(missing_ok=True)
            except OSError as exc:
                raise fsio.path_error(exc, path) from None
    for folder in sorted({(out_dir / n).parent for n in names}, key=lambda p: -len(p.parts)):
        if folder != out_dir:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if empty


def writer_lock(runs_dir: str | Path, command: str, *paths: str | Path):
    """The lock of the experiment in runs_dir (`lock.experiment_lock`) for a command that
    writes `paths`, when one of them lies inside it (a no-op context otherwise)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"RUNS_DIR: no such directory {str(runs_dir)!r}")
    if any(inside(p, runs_dir) for p in paths):
        return experiment_lock(runs_dir, command)
    return contextlib.nullcontext()


def write_json_atomic(path: Path, data: dict) -> None:
    fsio.write_atomic(path, json.dumps(data, indent=1, sort_keys=True))


def load_experiment(out_dir: Path) -> ExperimentConfig:
    """The experiment of out_dir/experiment.json (its manifest aside)."""
    data = _read_json(Path(out_dir))
    data.pop(MANIFEST_KEY, None)
    return ExperimentConfig.from_dict(data, where=str(Path(out_dir) / EXPERIMENT_FILE))


def not_this_run(data: dict, exp: ExperimentConfig, arena: float, k: int,
                 reservoir: np.ndarray | None = None) -> list[str]:  # fmt: skip
    """What makes a run file's data (`runlog.read_run`) other than run k of arena `arena` of
    experiment `exp`: its run index, seed, model, reservoir (`reservoir`, else drawn from the
    experiment seed) or sizes; [] for that run. The one check of that fact: `evolve --resume`
    refuses such a file, and summary and the re-tests skip it (a file copied or symlinked in
    from another experiment)."""
    from ..sim.seeds import run_fixed

    attrs, wrong = data["attrs"], []
    if attrs.get("run") != k:
        wrong.append(f"it is run {attrs.get('run')!r}")
    if attrs.get("experiment_seed") != exp.seed:
        wrong.append(f"its seed is {attrs.get('experiment_seed')!r}, not {exp.seed}")
    cfg = exp.sim_config(arena)
    try:
        same_model = stored_sim_config(attrs) == cfg
    except (KeyError, ValueError):
        same_model = False
    if not same_model:
        wrong.append("its model (sim_config_json) is another")
    want = run_fixed(cfg, exp.seed, k) if reservoir is None else reservoir
    if not np.array_equal(data["reservoir"], want):
        wrong.append("its reservoir is another")
    sizes = (data["candidates"].shape[1:], data["candidate_fitness"].shape[2:])
    if sizes != ((exp.population, exp.n_genes), (exp.repetitions,)):
        wrong.append(f"its population x genes, repetitions are {sizes}")
    return wrong


def foreign_run(data: dict, exp: ExperimentConfig, arena: float, k: int, path: Path) -> str:
    """Why the run file at `path` (its data) is not run k of the experiment in its directory,
    in one line naming it: `not_this_run`, or more generations than the experiment plans
    (what a file of a longer experiment holds); "" where it is that run. What the readers of
    finished runs (summary, the re-tests, the report) skip."""
    wrong = not_this_run(data, exp, arena, k)
    if data["generations"] > exp.generations:
        wrong.append(f"it holds {data['generations']} generations, the experiment plans "
                     f"{exp.generations}")  # fmt: skip
    return f"{path}: not run {k} of this experiment ({'; '.join(wrong)})" if wrong else ""


def complete_runs(out_dir: Path, exp: ExperimentConfig, arena: float) -> list[tuple[int, dict]]:
    """(run index, run data) of the complete, readable runs of an arena that are this
    experiment's (`not_this_run`, and no more generations than it plans); others warned about."""
    out = []
    for k, path in enumerate(run_paths(out_dir, exp, arena)):
        if not path.exists():
            warnings.warn(f"{path}: missing, skipped", stacklevel=2)
            continue
        try:
            data = runlog.read_run(path)
        except ValueError as exc:
            warnings.warn(f"{exc}; skipped", stacklevel=2)
            continue
        why = foreign_run(data, exp, arena, k, path)
        if why:
            warnings.warn(f"{why}; skipped", stacklevel=2)
            continue
        if data["attrs"].get("status") != "complete":
            warnings.warn(f"{path}: incomplete run (status {data['attrs'].get('status')}), skipped",
                          stacklevel=2)  # fmt: skip
            continue
        out.append((k, data))
    return out


def run_sources(runs_dir: str | Path, exp: ExperimentConfig) -> dict[str, str]:
    """What each run file of the experiment holds now, for a re-test to record: relative path
    -> `runlog.content_hash` of its data, or "missing", or "damaged: <why>"."""
    runs_dir = Path(runs_dir)
    out = {}
    for arena in exp.arenas:
        for path in run_paths(runs_dir, exp, arena):
            key = path.relative_to(runs_dir).as_posix()
            if not path.exists():
                out[key] = "missing"
                continue
            try:
                out[key] = runlog.content_hash(runlog.read_run(path))
            except ValueError as exc:
                out[key] = f"damaged: {getattr(exc, 'message', exc)}"
    return out


def changed_sources(runs_dir: str | Path, stored: dict[str, str] | None, what: str) -> list[str]:
    """One-line warnings for a re-test file `what` whose run files changed since it was
    computed (`stored`: the `run_sources` it recorded; None: it recorded none)."""
    runs_dir = Path(runs_dir)
    if stored is None:
        return [f"{what}: records no hashes of the run files it came from (an earlier "
                "version wrote it), so whether they changed since is unknown"]  # fmt: skip
    now = run_sources(runs_dir, load_experiment(runs_dir))
    lines = []
    for name in sorted(set(stored) | set(now)):
        before, after = stored.get(name, "missing"), now.get(name, "missing")
        if before != after:
            now_is = "changed" if len(after) == 64 else f"is {after}"  # a hash, or what is wrong
            lines.append(f"{what}: {runs_dir / name} {now_is} since {what} was computed; "
                         "--overwrite recomputes it")  # fmt: skip
    return lines


@dataclass
class Controller:
    """An arena's best controller: genome (cfg.genome_size,), its fixed array (the run's
    reservoir, or the candidate's own starting weights), and where it came from."""

    arena: float
    run: int
    fitness: float  # its final best-so-far fitness during evolution
    genome: np.ndarray
    reservoir: np.ndarray
    # (run, generation, candidate) whose key drew the fixed array (`seeds.start_weights`),
    # for a controller that draws it per candidate (the Hebbian one); None otherwise
    start_key: tuple[int, int, int] | None = None


def best_fixed(exp: ExperimentConfig, arena: float, k: int, data: dict,
               row: int = -1) -> tuple[np.ndarray, tuple[int, int, int] | None]:  # fmt: skip
    """The fixed array that run k's best-so-far genome at log row `row` was evaluated with, and
    its start key: the run's reservoir (key None), or, for a controller that draws one per
    candidate, the starting weights of the candidate's key (run, generation, candidate)."""
    cfg = exp.sim_config(arena)
    if cfg.layout.fixed_per != "candidate":
        return data["reservoir"], None
    from ..sim.seeds import start_weights

    key = (k, *best_origin(data, data["best_genome"][row]))
    return start_weights(cfg, exp.seed, *key), key


def best_origin(data: dict, genome: np.ndarray) -> tuple[int, int]:
    """(generation, candidate) of the first logged candidate equal to `genome` (a best-so-far
    genome is one that was evaluated), from a run file's `candidates` (gen, P, genes)."""
    hits = np.argwhere(np.all(data["candidates"] == genome, axis=-1))
    if not len(hits):
        raise ValueError("run file: its best genome is none of its logged candidates")
    return int(hits[0][0]), int(hits[0][1])


def best_controllers(runs_dir: str | Path) -> tuple[ExperimentConfig, dict[float, Controller]]:
    """The experiment and each arena's best controller over its complete runs (docs/model.md §8)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"RUNS_DIR: no such directory {str(runs_dir)!r}")
    exp = load_experiment(runs_dir)
    best = {}
    for arena in exp.arenas:
        runs = complete_runs(runs_dir, exp, arena)
        if not runs:
            warnings.warn(f"{runs_dir}: arena {arena:g} m has no complete run, skipped",
                          stacklevel=2)  # fmt: skip
            continue
        k, d = max(runs, key=lambda kd: kd[1]["best_fitness"][-1])
        fixed, key = best_fixed(exp, arena, k, d)
        best[arena] = Controller(arena, k, float(d["best_fitness"][-1]), d["best_genome"][-1],
                                 fixed, key)  # fmt: skip
    if not best:
        raise ValueError(f"{runs_dir}: no complete evolution run to re-test")
    return exp, best


def stored_sim_config(attrs) -> SimConfig:
    """The SimConfig a run file or a behaviour group was made with: its `sim_config_json`
    attribute, the one record of the arena size, control period and every other model number."""
    return SimConfig.from_dict(json.loads(runlog.plain_value(attrs["sim_config_json"])),
                               where="sim_config_json")  # fmt: skip


def read_retest(path: Path, kind: str) -> dict:
    """A complete crossval.h5 / scalability.h5 as plain arrays: fitness (controller_arena,
    axis, repetition), controller_arena (m), the axis (test_arena m or n_robots), run,
    final_positions (scalability only), the JSON attributes statistics, retest and
    experiment, and labels ({name: {"long_name", "units"}} of those arrays and of repetition,
    `h5io.labels_of`). Raises ValueError naming the file when it is not such a file."""
    axis = RETEST_AXIS[kind]
    try:
        with h5py.File(fsio.check_regular(path), "r") as f:
            if f.attrs.get("kind") != kind or f.attrs.get("status") != "complete":
                raise ValueError(f"{kind}: {path} is not a complete {kind} re-test file")
            out = {k: f[k][()] for k in ("fitness", "controller_arena", axis, "run")}
            if "final_positions" in f:
                out["final_positions"] = f["final_positions"][()]
            for key in ("statistics", "retest", "experiment"):
                out[key] = json.loads(f.attrs[f"{key}_json"])
            sources = f.attrs.get("sources_json")
            out["sources"] = None if sources is None else json.loads(sources)
            names = [k for k in (*out, "repetition") if k in f and isinstance(f[k], h5py.Dataset)]
            out["labels"] = labels_of(f, names, RETEST_VARIABLES)
    except OSError as exc:
        raise ValueError(f"{kind}: {path} is unreadable ({exc})") from None
    return out
