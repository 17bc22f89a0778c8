"""The calibrate group of the stress script: `taichi-swarm calibrate` on the study slice of
tests/fixtures (10 m, runs 14-19, generations 0 and 99 of the study's Isaac Gym logs) with the
smallest settings that still fit: 2 fit runs, 1 held out, 1 spawn of 10 s per genome, a budget
of 6 evaluations (`--evaluations`); one parameter (a line search) or two (CMA-ES).

- SIGKILL then rerun: killed at a random moment, the log holds a prefix of the uninterrupted
  calibration's and every file already there is the uninterrupted one's; the rerun replays the
  log and ends equal to an uninterrupted calibration bit for bit (calibration.json,
  residuals.md, the figures, the log).
- logs: a foreign HDF5, a log without loss_worst, bytes that are no HDF5, a log of no key, a
  directory, a FIFO or /dev/zero as `calibration.h5`; an `--out` of another calibration (other
  fit runs, duration, fixed model, parameters, seed, generations, repetitions, study file):
  one line, exit 2, the log untouched. A larger budget, other held-out runs or another start
  value replay the log legitimately (the loss at a point is the same): the result must be the
  fresh calibration's, and the log keeps its rows.
- not finite: a NaN or an infinity in the study's fitness or genomes, or in the log's values:
  one line, exit 2, nothing written.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from pathlib import Path

import h5py
import numpy as np
from stress_common import (
    ROOT,
    Tally,
    added,
    changed,
    cli,
    cli_argv,
    judge_refusal,
    new_tag,
    orphans,
    snapshot,
    start,
    temporaries,
)  # fmt: skip

STUDY = ROOT / "tests" / "fixtures" / "study_slice.h5"
ONE = {"fit": {"wheel_efficiency": 0.6},
       "sim": {"body_wheel_base": 0.095, "contact_friction": 0.8, "duration": 10.0},
       "fit_runs": [14, 15], "holdout_runs": [16], "generations": [0, 99], "repetitions": 1,
       "seed": 3, "evaluations": 6}  # fmt: skip
TWO = {**ONE, "fit": {"wheel_efficiency": 0.6, "heading_noise": 0.2}, "popsize": 3}
OUTPUTS = ("calibration.json", "residuals.md", "calibration.png", "calibration.pdf")


def toml(table: dict) -> str:
    """A [calibrate] table in TOML (numbers, lists and inline tables are all it holds)."""

    def value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    return "[calibrate]\n" + "".join(f"{k} = {value(v)}\n" for k, v in table.items())


class Calibrations:
    """Config files and the uninterrupted calibrations of the group, under `root`."""

    def __init__(self, root: Path):
        self.root = root
        root.mkdir()
        self.n = 0

    def config(self, table: dict) -> Path:
        self.n += 1
        path = self.root / f"config{self.n}.toml"
        path.write_text(toml(table))
        return path

    def argv(self, out: Path, config: Path, *extra: str, study: Path = STUDY) -> list[str]:
        return cli_argv("calibrate", str(study), "--config", str(config), "--out", str(out),
                        "--quiet", *extra)  # fmt: skip

    def fresh(self, name: str, config: Path, *extra: str) -> tuple[Path, float]:
        out = self.root / name
        ran = cli(argv=self.argv(out, config, *extra), timeout=300)
        assert ran.rc == 0, ran.err[-2000:]
        return out, ran.seconds


def log(out: Path) -> dict:
    with h5py.File(out / "calibration.h5", "r") as f:
        return {"x": f["x"][()], "loss_worst": f["loss_worst"][()],
                "attrs": {k: str(v) for k, v in f.attrs.items()}}  # fmt: skip


def same_files(out: Path, ref: Path, names=OUTPUTS) -> list[str]:
    """The outputs of `out` that differ from `ref`'s (bit for bit)."""
    return [n for n in names if not (out / n).is_file()
            or (out / n).read_bytes() != (ref / n).read_bytes()]  # fmt: skip


def prefix_of(out: Path, ref: Path) -> bool:
    """What a killed calibration left agrees with the uninterrupted one: its log's rows are the
    first rows of that log, and each finished output is that output."""
    if (out / "calibration.h5").exists():
        try:
            a, b = log(out), log(ref)
        except (OSError, KeyError):
            return False
        n = len(a["x"])
        if not (
            np.array_equal(a["x"], b["x"][:n])
            and np.array_equal(a["loss_worst"], b["loss_worst"][:n])
        ):
            return False
    return not same_files(out, ref, [n for n in OUTPUTS if (out / n).exists()])


def kills(n: int, cal: Calibrations, refs: dict, rng: random.Random) -> Tally:
    t = Tally("calibrate: SIGKILL + rerun")
    for i in range(n):
        kind = "one" if i % 2 == 0 else "two"
        config, ref, seconds = refs[kind]
        out, tag = cal.root / f"kill{i}", new_tag("ckill")
        delay = rng.uniform(0.1, 1.0) * seconds
        proc = start(cal.argv(out, config), tag)
        time.sleep(delay)
        alive = proc.poll() is None
        proc.kill()
        _, err = proc.communicate()
        orphans(tag, grace=5)
        t.notes["kills that landed while it ran"] += alive
        t.notes["temporary files left by a kill (SIGKILL cannot be caught)"] += temporaries(out)
        if (out / "calibration.h5").exists():
            with h5py.File(out / "calibration.h5", "r") as f:
                t.notes["evaluations logged at the kill"] += len(f["x"])
        case = f"{kind} parameter{'s' if kind == 'two' else ''}, kill at {delay:.1f} s"
        if "Traceback" in err:
            t.add(case, "traceback", err.strip().splitlines()[-1][:200])
            continue
        if not prefix_of(out, ref):
            t.add(case, "loss", "what the kill left is not a prefix of the calibration")
            continue
        ran = cli(argv=cal.argv(out, config), timeout=300, tag=tag)
        t.notes["temporary files left after the rerun"] += temporaries(out)
        differ = same_files(out, ref)
        if ran.hung:
            t.add(case, "hang", f"the rerun did not end in {ran.seconds:.0f} s")
        elif ran.traceback():
            t.add(case, "traceback", ran.traceback())
        elif ran.rc != 0:
            t.add(case, "other", f"the rerun: exit {ran.rc}, {ran.said()[:2]}")
        elif (
            differ
            or not all(np.array_equal(v, log(ref)[k]) for k, v in log(out).items() if k != "attrs")
            or log(out)["attrs"] != log(ref)["attrs"]
        ):
            t.add(case, "loss", f"the rerun differs from the uninterrupted one: {differ}")
        else:
            t.add(case, "ok")
    return t


def refusal(t: Tally, case: str, argv: list[str], out: Path, pattern: str,
            also: Path | None = None) -> None:  # fmt: skip
    """A case whose due answer is one line: nothing in `out` (or `also`) changed or added."""
    tag = new_tag("crefuse")
    before, before_also = snapshot(out), snapshot(also) if also else {}
    ran = cli(argv=argv, timeout=120, tag=tag)
    after, after_also = snapshot(out), snapshot(also) if also else {}
    outcome, detail = judge_refusal(ran, pattern, changed(before, after) + changed(
        before_also, after_also), added(before, after))  # fmt: skip
    if orphans(tag, grace=5) and outcome == "refusal":
        outcome, detail = "orphan", "a process left"
    t.add(case, outcome, detail)


def logs(repeats: int, cal: Calibrations, refs: dict) -> Tally:
    t = Tally("calibrate: logs")
    config, ref, _ = refs["one"]
    work = cal.root / "logs"

    def foreign(path: Path) -> None:
        with h5py.File(path, "w") as f:
            f["data"] = np.arange(3)

    def lacks(path: Path) -> None:
        with h5py.File(path, "w") as f:
            f.attrs["parameters"] = json.dumps(["wheel_efficiency"])
            f["x"] = np.zeros((1, 1))

    def unkeyed(path: Path) -> None:
        shutil.copy(ref / "calibration.h5", path)
        with h5py.File(path, "a") as f:
            del f.attrs["key_json"]

    cases = {
        "a foreign HDF5 file": foreign,
        "a log without loss_worst": lacks,
        "bytes that are no HDF5": lambda p: p.write_bytes(b"not HDF5\n" * 100),
        "a log of no key (an earlier version)": unkeyed,
        "a directory": lambda p: p.mkdir(),
        "a FIFO": lambda p: os.mkfifo(p),
        "/dev/zero (a symlink)": lambda p: p.symlink_to("/dev/zero"),
    }
    for r in range(repeats):
        for name, make in cases.items():
            out = work / f"{r}-{len(t.records)}"
            out.mkdir(parents=True)
            make(out / "calibration.h5")
            refusal(t, f"{name} as calibration.h5", cal.argv(out, config), out,
                    r"calibration\.h5")  # fmt: skip
    # an --out of another calibration: its log must not be replayed
    study = cal.root / "other-study.h5"
    shutil.copy(STUDY, study)
    with h5py.File(study, "a") as f:  # one logged fitness moved by a hair: another study file
        f["arena10/genome_fitness"][0, 0, 0] += 1e-9
    other = {
        "other fit runs": ("fit_runs", (config, "--fit-runs", "14", "17")),
        "another duration": ("sim", (cal.config({**ONE, "sim": {**ONE["sim"],
                                                                "duration": 8.0}}),)),
        "another fixed model": ("sim", (cal.config({**ONE, "sim": {**ONE["sim"],
                                                                   "contact_friction": 0.7}}),)),
        "other parameters": ("parameters", (refs["two"][0],)),
        "another seed": ("seed", (config, "--seed", "4")),
        "other generations": ("generations", (config, "--generations", "0")),
        "other repetitions": ("repetitions", (config, "--repetitions", "2")),
        "another study file": ("the study file", (config,)),
    }  # fmt: skip
    for r in range(repeats):
        for name, (what, (cfg, *extra)) in other.items():
            out = work / f"{r}-{len(t.records)}"
            shutil.copytree(ref, out)
            argv = cal.argv(out, cfg, *extra, study=study if what == "the study file" else STUDY)
            refusal(
                t,
                f"an --out of {name}",
                argv,
                out,
                rf"logs the evaluations of another calibration \(.*{what}.*differ",
            )
    # what the key leaves out changes which points are asked, not the loss at a point
    replays = {"a larger budget": ("--evaluations", "10"), "other held-out runs":
               ("--holdout-runs", "17"), "another start value": ()}  # fmt: skip
    start_at = cal.config({**ONE, "fit": {"wheel_efficiency": 0.8}})
    for name, extra in replays.items():
        cfg = start_at if name == "another start value" else config
        fresh, _ = cal.fresh(f"fresh-{len(t.records)}", cfg, *extra)
        for r in range(repeats):
            out, tag = work / f"{r}-{len(t.records)}", new_tag("creplay")
            shutil.copytree(ref, out)
            ran = cli(argv=cal.argv(out, cfg, *extra), timeout=300, tag=tag)
            orphans(tag, grace=5)
            case = f"an --out of {name} (replayed)"
            kept = log(ref)
            now = log(out) if (out / "calibration.h5").is_file() else None
            if ran.hung or ran.traceback() or ran.rc != 0:
                outcome, detail = judge_refusal(ran, None, [])
                t.add(case, outcome if outcome != "refusal" else "other", detail)
            elif now is None or not np.array_equal(now["x"][: len(kept["x"])], kept["x"]):
                t.add(case, "loss", "the log lost rows it held")
            elif differ := same_files(out, fresh):
                t.add(case, "other", f"differs from a fresh calibration: {differ} "
                      f"({diff_json(out, fresh)})")  # fmt: skip
            else:
                t.add(case, "ok")
    return t


def diff_json(a: Path, b: Path) -> str:
    try:
        x, y = (json.loads((p / "calibration.json").read_text()) for p in (a, b))
    except (OSError, ValueError):
        return "?"
    keys = sorted(k for k in set(x) | set(y) if x.get(k) != y.get(k))
    return ", ".join(f"{k}: {str(x.get(k))[:40]} vs {str(y.get(k))[:40]}" for k in keys)


def not_finite(repeats: int, cal: Calibrations, refs: dict) -> Tally:
    t = Tally("calibrate: not finite")
    config, ref, _ = refs["one"]
    work = cal.root / "finite"
    work.mkdir()

    def study_with(name: str, dataset: str, value: float) -> Path:
        path = work / f"{name}.h5"
        shutil.copy(STUDY, path)
        with h5py.File(path, "a") as f:
            f[f"arena10/{dataset}"][1, 0, 3] = value  # run 15, generation 0, candidate 3
        return path

    def log_with(out: Path, dataset: str, value: float) -> None:
        with h5py.File(out / "calibration.h5", "a") as f:
            f[dataset][2, 0] = value

    nan_fitness = study_with("nan-fitness", "genome_fitness", np.nan)
    inf_genome = study_with("inf-genome", "genomes", np.inf)
    for r in range(repeats):
        for name, study in (("a NaN in the study's genome_fitness", nan_fitness),
                            ("an infinity in the study's genomes", inf_genome)):  # fmt: skip
            out = work / f"{r}-{len(t.records)}"
            refusal(t, name, cal.argv(out, config, study=study), out,
                    r"^error: STUDY_H5: .* not finite numbers", also=work)  # fmt: skip
            if out.exists():
                t.add(f"{name}: --out", "other", f"{out} made by a refused calibration")
        for name, dataset, value in (("a NaN in the log's loss_worst", "loss_worst", np.nan),
                                     ("an infinity in the log's x", "x", np.inf)):  # fmt: skip
            out = work / f"{r}-{len(t.records)}"
            shutil.copytree(ref, out)
            log_with(out, dataset, value)
            refusal(t, name, cal.argv(out, config), out, r"calibration\.h5.* not finite")
    return t


def run(args, work: Path, rng: random.Random) -> list[Tally]:
    cal = Calibrations(work / "calibrate")
    refs = {}
    for kind, table in (("one", ONE), ("two", TWO)):
        config = cal.config(table)
        out, seconds = cal.fresh(f"reference-{kind}", config)
        refs[kind] = (config, out, seconds)
    print(f"  uninterrupted calibrations: one parameter {refs['one'][2]:.1f} s, two "
          f"{refs['two'][2]:.1f} s", flush=True)  # fmt: skip
    return [kills(args.calibrate_kills, cal, refs, rng),
            logs(args.calibrate_repeats, cal, refs),
            not_finite(args.calibrate_repeats, cal, refs)]  # fmt: skip
