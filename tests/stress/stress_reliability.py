"""Hostile cases against a tiny experiment, repeated; prints the counts (docs/reliability.md).

Not part of `make test` (pytest collects only test_*.py): run it by hand, about 20 minutes on
2 cores with the default counts (`--quick`: each case once, a few minutes):

    python tests/stress/stress_reliability.py [--quick] [--groups kills races ...]
        [--kills 40] [--races 10] [--signals 20] [--disk-levels 13]
        [--cluster-kills 24] [--worker-kills 16] [--cluster-servers 4]
        [--calibrate-kills 24] [--calibrate-repeats 2] [--hostile-repeats 2]
        [--seed 1] [--json PATH]

Every case ends in one outcome: ok (what is due), refusal (exit 2, exactly one `error:` line,
no traceback, nothing already written changed), hang (no answer within its timeout), loss (a
file already written changed or vanished, or a resume not bit-identical to the uninterrupted
run), traceback, orphan (a process of the case still alive after it) or other (anything else
wrong). The groups (docs/reliability.md says what each case checks):

1. kills: SIGKILL at random moments, then --resume (every few kills a fresh experiment): after
   each kill every run file must verify and hold a prefix of the uninterrupted run; the final
   resume must equal the uninterrupted run bit for bit.
2. races: two `evolve` started together on one new directory; one must run to the end (equal
   to the uninterrupted run) and the other be refused at once, naming it.
3. signals: SIGTERM or SIGINT at random moments: one line that is true of what is saved, exit
   128 + the signal, no traceback, no temporary file; then --resume to the end.
4. disk: a full disk at many levels (a tmpfs, only where one can be mounted, as root): one line
   naming the file, no traceback, no raw HDF5 text, no temporary file; after space is freed,
   --resume to the end.
5. cluster (stress_cluster.py): `--cluster local:2` and an external `dask scheduler`: the
   driver SIGKILLed then resumed, a worker SIGKILLed, a web server as --scheduler, a relative
   --out with workers in another folder.
6. calibrate (stress_calibrate.py): SIGKILL then rerun, foreign and other calibrations' logs,
   values that are not finite.
7. hostile (stress_hostile.py): the cases of issue 20 (FIFOs, devices and directories in place
   of files, limits, a foreign run file symlinked in).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from stress_common import (  # noqa: E402
    FLAGS,
    GENERATIONS,
    OUTCOMES,
    ROOT,
    RUN_FILES,
    Tally,
    cli,
    evolve_argv,
    finish,
    held,
    same_as,
    start,
    temporaries,
    valid_prefix,
)  # fmt: skip


def evolve(out: Path, *extra: str, timeout: float = 300):
    return cli(argv=evolve_argv(out, *extra), timeout=timeout)


def judge_resume(t: Tally, case: str, ran, out: Path, ref: Path) -> str:
    """A resume (or run) that must end equal to the uninterrupted run."""
    if ran.hung:
        return t.add(case, "hang", f"no end within {ran.seconds:.0f} s")
    if ran.traceback():
        return t.add(case, "traceback", ran.traceback())
    if ran.rc != 0:
        return t.add(case, "other", f"exit {ran.rc}: {ran.said()[:2]}")
    if not same_as(out, ref):
        return t.add(case, "loss", "not bit-identical to the uninterrupted run")
    return t.add(case, "ok")


def kills(n: int, ref: Path, work: Path, rng: random.Random, seconds: float) -> Tally:
    t = Tally("kills")
    out, kills_here = None, 0

    def final(out: Path) -> None:
        judge_resume(t, f"final resume of {out.name}", evolve(out, "--resume"), out, ref)

    for i in range(n):
        if out is None or kills_here == 5:
            if out is not None:  # finish the previous experiment
                final(out)
            out, kills_here = work / f"kill{i}", 0
        extra = ("--resume",) if (out / "experiment.json").exists() else ()
        proc = start(evolve_argv(out, *extra))
        time.sleep(rng.uniform(0.15, 0.7) * seconds)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate()
        t.notes["landed while running"] += alive
        t.notes["temporary files left by a kill (SIGKILL cannot be caught)"] += temporaries(out)
        if "Traceback" in err:
            t.add(f"kill {i}", "traceback", err.strip().splitlines()[-1])
        elif valid_prefix(out, ref):
            t.add(f"kill {i}", "ok")
        else:
            t.add(f"kill {i}", "loss", "a run file no longer verifies or is no prefix")
        kills_here += 1
    if out is not None:
        final(out)
    t.notes["temporary files left after the final resumes"] = sum(
        temporaries(p) for p in work.glob("kill*"))  # fmt: skip
    return t


def races(n: int, ref: Path, work: Path) -> Tally:
    t = Tally("races")
    for i in range(n):
        out = work / f"race{i}"
        t0 = time.monotonic()
        procs = [start(evolve_argv(out)), start(evolve_argv(out))]
        results = [finish(p, evolve_argv(out), t0, 300) for p in procs]
        codes = sorted(r.rc if r.rc is not None else -999 for r in results)
        refused = [r for r in results if r.rc == 2]
        t.notes["both ran"] += codes == [0, 0]
        t.notes["both failed"] += all(c != 0 for c in codes)
        case = f"pair {i}"
        if any(r.hung for r in results):
            t.add(case, "hang", "a racer did not end")
        elif any(r.traceback() for r in results):
            t.add(case, "traceback", next(r.traceback() for r in results if r.traceback()))
        elif codes != [0, 2] or not re.fullmatch(
                r"error: .*: in use by pid \d+ on this host since .*",
                " | ".join(refused[0].said())):  # fmt: skip
            t.add(case, "other", f"exit statuses {codes}, said {[r.said()[:2] for r in results]}")
        elif not same_as(out, ref):
            t.add(case, "loss", "the winner is not the uninterrupted run")
        else:
            t.add(case, "ok")
    return t


def signals(n: int, ref: Path, work: Path, rng: random.Random, seconds: float) -> Tally:
    t = Tally("signals")
    for i in range(n):
        out = work / f"signal{i}"
        sig = rng.choice([signal.SIGTERM, signal.SIGINT])
        # a moment of start-up, or the one a random number of generations is saved (all of
        # them: the summary), whatever the load on the cores makes of a run's length
        target = rng.randint(0, GENERATIONS)
        t0 = time.monotonic()
        proc = start(evolve_argv(out))
        if target == 0:
            time.sleep(rng.uniform(0.05, 0.3) * seconds)
        while target and held(out) < target and proc.poll() is None:
            time.sleep(0.01)
        alive = proc.poll() is None
        proc.send_signal(sig)
        ran = finish(proc, evolve_argv(out), t0, 120)
        said = ran.said()
        case = f"{sig.name} {i}, " + (f"after {target} generations" if target else "start-up")
        if ran.hung:
            t.add(case, "hang", "no exit after the signal")
            continue
        if ran.rc == 0 and alive and held(out) < GENERATIONS:
            t.add(case, "other", f"ran on to the end after {sig.name} (ignored?)")
            continue
        if ran.rc == 0:
            t.notes["finished before the signal"] += 1
            judge_resume(t, case, ran, out, ref)
            continue
        if ran.traceback():
            t.add(case, "traceback", ran.traceback())
            continue
        t.notes["temporary files left"] += temporaries(out)
        clean = ran.rc == 128 + sig and len(said) == 1 and said[0].startswith(
            f"interrupted ({sig.name})")  # fmt: skip
        early = ran.rc == -sig and not (out / "experiment.json").exists()
        late = ran.rc == -sig and held(out) == GENERATIONS and not said
        t.notes["one line, exit 128 + signal"] += clean
        t.notes["died before Python ran the command (nothing written)"] += early
        t.notes["died in Python's last milliseconds, the work saved"] += late
        if not (clean or early or late):
            t.add(case, "other", f"exit {ran.rc}, said {said}")
            continue
        if clean and not true_of(said[0], out):
            t.add(case, "other", f"untrue of what is saved: {said[0]}")
            continue
        if (out / "experiment.json").exists():
            judge_resume(t, case, evolve(out, "--resume"), out, ref)
        else:
            t.add(case, "ok")
    return t


def true_of(line: str, out: Path) -> bool:
    """Whether an interrupt's line says truly what `out` holds."""
    if "no file was left half-written" in line or "before anything was written" in line:
        return held(out) == 0
    if "before any generation was saved" in line or "before every run had saved" in line:
        return held(out) == 0
    everything = re.search(r"all (\d+) generations are saved", line)
    if everything:
        return held(out) == int(everything.group(1))
    found = re.search(r"generations? (?:0–)?(\d+) (?:is|are) saved", line)
    return bool(found) and int(found.group(1)) + 1 == held(out)


def mountable(mnt: Path) -> bool:
    mnt.mkdir(parents=True, exist_ok=True)
    ok = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True
    ).returncode == 0  # fmt: skip
    return ok


def disk_full(levels: int, ref: Path, work: Path) -> Tally:
    t = Tally("disk")
    mnt = work / "tmpfs"
    if not mountable(mnt):
        t.notes["skipped: no tmpfs could be mounted (needs root)"] += 1
        return t
    try:
        total = sum((ref / r).stat().st_size for r in RUN_FILES) * 1.2  # its files, and a copy
        for left in np.linspace(0, total, levels).astype(int):
            for p in mnt.iterdir():
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            st = os.statvfs(mnt)
            filler = mnt / "filler"
            with open(filler, "wb") as fh:
                fh.write(b"\0" * max(0, st.f_bavail * st.f_frsize - int(left)))
            out = mnt / "exp"
            ran = evolve(out)
            case = f"{left} bytes free"
            if ran.rc == 0:
                t.notes["enough room: finished"] += 1
                judge_resume(t, case, ran, out, ref)
            elif ran.hung or ran.traceback():
                judge_resume(t, case, ran, out, ref)
            else:
                said = ran.said()
                t.notes["raw HDF5 text"] += "HDF5" in ran.err or "slist" in ran.err
                t.notes["temporary files left"] += temporaries(mnt)
                if ran.rc == 2 and len(said) == 1 and "no space left on device" in said[0] \
                        and "HDF5" not in ran.err and not temporaries(mnt):  # fmt: skip
                    t.add(case, "refusal", re.sub(r"/\S+/", ".../", said[0])[:160])
                else:
                    t.add(case, "other", f"exit {ran.rc}, said {said[:2]}")
            filler.unlink()
            extra = ("--resume",) if (out / "experiment.json").exists() else ()
            judge_resume(t, f"{case}, then space freed", evolve(out, *extra), out, ref)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
    return t


GROUPS = ("kills", "races", "signals", "disk", "cluster", "calibrate", "hostile")


def machine() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
        model = re.search(r"model name\s*:\s*(.*)", info).group(1).strip()
        flags = re.search(r"flags\s*:\s*(.*)", info).group(1).split()
        avx = ", ".join(n for n, f in (("AVX2", "avx2"), ("AVX-512", "avx512f")) if f in flags)
    except (OSError, AttributeError):
        model, avx = platform.processor() or "unknown CPU", "?"
    return f"{len(os.sched_getaffinity(0))} cores of {model} ({avx}), {platform.system()}"


def commit() -> str:
    def git(*a):
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout

    dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    return git("rev-parse", "--short", "HEAD").strip() + (" (with changes)" if dirty else "")


def table(tallies: list[Tally]) -> str:
    head = ["group", "cases", *OUTCOMES]
    rows = [[t.group, *map(str, t.counts().values())] for t in tallies]
    total = [sum(t.counts()[k] for t in tallies) for k in ("cases", *OUTCOMES)]
    rows.append(["all", *map(str, total)])
    width = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)  # noqa: E731
                              for i, (c, w) in enumerate(zip(r, width, strict=True)))  # fmt: skip
    return "\n".join([fmt(head), *map(fmt, rows)])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS))
    parser.add_argument("--quick", action="store_true", help="each case once")
    parser.add_argument("--kills", type=int, default=40)
    parser.add_argument("--races", type=int, default=10)
    parser.add_argument("--signals", type=int, default=20)
    parser.add_argument("--disk-levels", type=int, default=13)
    parser.add_argument(
        "--cluster-kills",
        type=int,
        default=24,
        help="experiments whose cluster driver is SIGKILLed 1-2 times",
    )
    parser.add_argument("--worker-kills", type=int, default=16)
    parser.add_argument(
        "--cluster-servers",
        type=int,
        default=4,
        help="repeats of the web-server and external-scheduler cases",
    )
    parser.add_argument("--calibrate-kills", type=int, default=24)
    parser.add_argument(
        "--calibrate-repeats", type=int, default=2, help="repeats of each refusal case of calibrate"
    )
    parser.add_argument("--hostile-repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path, help="write the counts there")
    parser.add_argument("--keep", action="store_true", help="keep the work directory")
    args = parser.parse_args()
    # Started in the background (nohup ... &), this process has SIGINT ignored, and so would
    # every command it starts: the package keeps a signal ignored at start ignored, so the
    # signals group would find its SIGINTs ignored (13 of 20 such runs "finished before the
    # signal"). A user's Ctrl-C reaches a command run in a terminal: so here too.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.quick:
        for name in ("kills", "races", "signals", "disk_levels", "cluster_kills",
                     "worker_kills", "cluster_servers", "calibrate_kills",
                     "calibrate_repeats", "hostile_repeats"):  # fmt: skip
            setattr(args, name, 1)
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="stress-"))
    wall = time.monotonic()
    tallies: list[Tally] = []
    print(f"stress: {machine()}; commit {commit()}; work {work}", flush=True)
    try:
        ref = work / "reference"
        ran = evolve(ref)
        assert ran.rc == 0, ran.err
        seconds = ran.seconds
        print(f"reference: {GENERATIONS} generations in {seconds:.1f} s ({' '.join(FLAGS)})",
              flush=True)  # fmt: skip
        for group in args.groups:
            t0 = time.monotonic()
            print(f"{group} ...", flush=True)
            if group == "kills":
                tallies.append(kills(args.kills, ref, work, rng, seconds))
            elif group == "races":
                tallies.append(races(args.races, ref, work))
            elif group == "signals":
                tallies.append(signals(args.signals, ref, work, rng, seconds))
            elif group == "disk":
                tallies.append(disk_full(args.disk_levels, ref, work))
            elif group == "cluster":
                import stress_cluster

                tallies += stress_cluster.run(args, ref, work, rng)
            elif group == "calibrate":
                import stress_calibrate

                tallies += stress_calibrate.run(args, work, rng)
            elif group == "hostile":
                import stress_hostile

                tallies += stress_hostile.run(args, ref, work)
            print(f"{group}: {time.monotonic() - t0:.0f} s", flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    wall = time.monotonic() - wall
    for t in tallies:
        if t.notes:
            print(f"{t.group}:")
            for key, value in t.notes.items():
                print(f"  {key}: {int(value)}")
    print(f"\n{table(tallies)}\n\nwall time {wall / 60:.1f} min")
    report = {"machine": machine(), "commit": commit(), "wall_seconds": round(wall, 1),
              "reference_seconds": round(seconds, 2), "arguments": vars(args) | {
                  "json": str(args.json), "groups": args.groups},
              "groups": {t.group: t.to_dict() for t in tallies}}  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    bad = sum(t.counts()[o] for t in tallies for o in OUTCOMES[2:])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
