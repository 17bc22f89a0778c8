"""Hostile cases against a tiny experiment, repeated; prints the counts (README, "Reliability").

Not part of `make test` (pytest collects only test_*.py): run it by hand, a few minutes on
2 cores:

    python tests/stress/stress_reliability.py [--kills 25] [--races 10] [--signals 10]
                                              [--disk-levels 13] [--seed 1]

1. SIGKILL at random moments, then --resume (every few kills a fresh experiment): after each
   kill every run file must verify and hold a prefix of the uninterrupted run; the final
   resume must equal the uninterrupted run bit for bit.
2. Racing pairs: two `evolve` started together on one new directory; one must run to the end
   (equal to the uninterrupted run) and the other be refused at once, naming it.
3. SIGTERM or SIGINT at random moments: one line that is true of what is saved, exit 128 + the
   signal, no traceback, no temporary file; then --resume to the end.
4. A full disk at many levels (a tmpfs, only where one can be mounted, as root): one line
   naming the file, no traceback, no raw HDF5 text, no temporary file; after space is freed,
   --resume to the end.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np

from taichi_swarm.study import runlog

FLAGS = ["--population", "4", "--duration", "2", "--runs", "2", "--arena", "10", "30",
         "--seed", "12", "--arch", "cpu", "--quiet"]  # fmt: skip
GENERATIONS = 8
RUN_FILES = [f"arena{a}/run{k}.h5" for a in (10, 30) for k in range(2)]


def evolve_argv(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "taichi_swarm.cli", "evolve", *FLAGS, "--generations",
            str(GENERATIONS), "--out", str(out), *extra]  # fmt: skip


def run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(evolve_argv(out, *extra), capture_output=True, text=True, timeout=600)


def lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]


def data(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda n, o: (
                out.__setitem__(n, o[()])
                if isinstance(o, h5py.Dataset)
                and "seconds" not in n
                and n not in ("provenance", "segment")
                else None
            )
        )
    return out


def same_as(out: Path, ref: Path) -> bool:
    """Every result of `out` equals the uninterrupted run's, bit for bit."""
    for rel in RUN_FILES:
        a, b = data(out / rel), data(ref / rel)
        if sorted(a) != sorted(b) or any(not np.array_equal(a[k], b[k]) for k in b):
            return False
        if runlog.read_run(out / rel)["attrs"]["status"] != "complete":
            return False
    return all((out / n).read_bytes() == (ref / n).read_bytes()
               for n in ("experiment.json", "summary.json"))  # fmt: skip


def valid_prefix(out: Path, ref: Path) -> bool:
    """Every run file there verifies and holds the uninterrupted run's first rows."""
    for rel in RUN_FILES:
        if not (out / rel).exists():
            continue
        try:
            d, r = runlog.read_run(out / rel), runlog.read_run(ref / rel)
        except ValueError:
            return False
        g = d["generations"]
        if any(not np.array_equal(d[k], r[k][:g]) for k in runlog.CHECKSUMMED):
            return False
    return True


def held(out: Path) -> int:
    fewest = GENERATIONS
    for rel in RUN_FILES:
        try:
            with h5py.File(out / rel, "r", locking=False) as f:
                fewest = min(fewest, int(f.attrs["generations_complete"]))
        except (OSError, KeyError):
            return 0
    return fewest


def temporaries(root: Path) -> int:
    return sum(1 for p in root.rglob("*") if p.name.endswith(".tmp"))


def start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(evolve_argv(out, *extra), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def kills(n: int, ref: Path, work: Path, rng: random.Random, seconds: float) -> Counter:
    c = Counter()
    out, kills_here = None, 0
    for i in range(n):
        if out is None or kills_here == 5:
            if out is not None:  # finish the previous experiment
                c["final resumes"] += 1
                c["final resume equal to the uninterrupted run"] += run(
                    out, "--resume"
                ).returncode == 0 and same_as(out, ref)
            out, kills_here = work / f"kill{i}", 0
        extra = ("--resume",) if (out / "experiment.json").exists() else ()
        proc = start(out, *extra)
        time.sleep(rng.uniform(0.15, 0.7) * seconds)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        c["SIGKILLs"] += 1
        c["landed while running"] += alive
        c["temporary files left by a kill (SIGKILL cannot be caught)"] += temporaries(out)
        c["states valid after the kill"] += valid_prefix(out, ref)
        kills_here += 1
    if out is not None:
        c["final resumes"] += 1
        c["final resume equal to the uninterrupted run"] += run(
            out, "--resume"
        ).returncode == 0 and same_as(out, ref)
    c["temporary files left after the final resumes"] = sum(
        temporaries(p) for p in work.glob("kill*"))  # fmt: skip
    return c


def races(n: int, ref: Path, work: Path) -> Counter:
    c = Counter()
    for i in range(n):
        out = work / f"race{i}"
        procs = [start(out), start(out)]
        results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
        codes = sorted(rc for rc, _ in results)
        c["racing pairs"] += 1
        c["one ran, one refused at once naming it"] += codes == [0, 2] and all(
            re.fullmatch(r"error: .*: in use by pid \d+ on this host since .*", "".join(
                lines(e)[:1])) for rc, e in results if rc == 2)  # fmt: skip
        c["both ran"] += codes == [0, 0]
        c["both failed"] += all(rc != 0 for rc in codes)
        c["tracebacks"] += sum("Traceback" in e for _, e in results)
        c["winner equal to the uninterrupted run"] += 0 in codes and same_as(out, ref)
    return c


def signals(n: int, ref: Path, work: Path, rng: random.Random, seconds: float) -> Counter:
    c = Counter()
    for i in range(n):
        out = work / f"signal{i}"
        sig = rng.choice([signal.SIGTERM, signal.SIGINT])
        proc = start(out)
        time.sleep(rng.uniform(0.05, 1.0) * seconds)
        proc.send_signal(sig)
        _, err = proc.communicate()
        said = lines(err)
        c["signals"] += 1
        if proc.returncode == 0:
            c["finished before the signal"] += 1
            continue
        c["tracebacks"] += "Traceback" in err
        c["temporary files left"] += temporaries(out) if out.exists() else 0
        clean = proc.returncode == 128 + sig and len(said) == 1 and said[0].startswith(
            f"interrupted ({sig.name})")  # fmt: skip
        c["one line, exit 128 + signal"] += clean
        early = proc.returncode == -sig and not (out / "experiment.json").exists()
        late = proc.returncode == -sig and held(out) == GENERATIONS and not said
        c["died before Python ran the command (nothing written)"] += early
        c["died in Python's last milliseconds, the work saved"] += late
        if not (clean or early or late):
            c["anything else"] += 1
            print(f"  signal case {i}: {sig.name}, exit {proc.returncode}, said {said}")
        if clean:
            c["message true of what is saved"] += true_of(said[0], out)
        if (out / "experiment.json").exists():
            c["resumed to the end"] += (run(out, "--resume").returncode == 0
                                        and same_as(out, ref))  # fmt: skip
    return c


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


def disk_full(levels: int, ref: Path, work: Path) -> Counter:
    c = Counter()
    mnt = work / "tmpfs"
    if not mountable(mnt):
        c["skipped: no tmpfs could be mounted (needs root)"] += 1
        return c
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
            proc = run(out)
            said = lines(proc.stderr)
            c["disk-full levels"] += 1
            if proc.returncode == 0:
                c["enough room: finished"] += 1
            else:
                c["one line naming the file, exit 2"] += proc.returncode == 2 and len(said) == 1 \
                    and "no space left on device" in said[0]  # fmt: skip
                c["tracebacks"] += "Traceback" in proc.stderr
                c["raw HDF5 text"] += "HDF5" in proc.stderr or "slist" in proc.stderr
                c["temporary files left"] += temporaries(mnt)
            filler.unlink()
            extra = ("--resume",) if (out / "experiment.json").exists() else ()
            c["after freeing space, finished equal to the uninterrupted run"] += run(
                out, *extra
            ).returncode == 0 and same_as(out, ref)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
    return c


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=25)
    parser.add_argument("--races", type=int, default=10)
    parser.add_argument("--signals", type=int, default=10)
    parser.add_argument("--disk-levels", type=int, default=13)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="stress-"))
    try:
        ref = work / "reference"
        t = time.perf_counter()
        proc = run(ref)
        seconds = time.perf_counter() - t
        assert proc.returncode == 0, proc.stderr
        print(f"reference: {GENERATIONS} generations in {seconds:.1f} s ({' '.join(FLAGS)})")
        report = {
            "SIGKILL + resume": kills(args.kills, ref, work, rng, seconds),
            "racing pairs": races(args.races, ref, work),
            "SIGTERM / SIGINT": signals(args.signals, ref, work, rng, seconds),
            "disk full": disk_full(args.disk_levels, ref, work),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for name, counts in report.items():
        print(f"{name}:")
        for key, value in counts.items():
            print(f"  {key}: {int(value)}")
    print(json.dumps({k: {kk: int(v) for kk, v in c.items()} for k, c in report.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
