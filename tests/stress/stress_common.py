"""What every group of the stress script shares: the tiny experiment, commands run with a
timeout in their own session, the outcome of a case, snapshots of what is written, the lock's
state and processes left behind (stress_reliability.py runs the groups)."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import secrets
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # this checkout: its package, in every subprocess
sys.path.insert(0, str(ROOT))

from taichi_swarm.study import runlog  # noqa: E402

FLAGS = ["--population", "4", "--duration", "2", "--runs", "2", "--arena", "10", "30",
         "--seed", "12", "--arch", "cpu", "--quiet"]  # fmt: skip
GENERATIONS = 8
RUN_FILES = [f"arena{a}/run{k}.h5" for a in (10, 30) for k in range(2)]
# The outcomes a case can have, the first two the expected ones; `orphan` is a process the
# command left running, `other` anything else that is wrong (exit 0 where a refusal is due,
# two lines, a replay of another calibration's log, ...).
OUTCOMES = ("ok", "refusal", "hang", "loss", "traceback", "orphan", "other")
TAG = "STRESS_TAG"  # in the environment of every process a case starts, inherited by theirs


def env(tag: str | None = None) -> dict:
    """The environment of a command: this checkout's package first, and the case's tag."""
    e = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}  # fmt: skip
    if tag is not None:
        e[TAG] = tag
    return e


def new_tag(what: str) -> str:
    return f"{what}-{secrets.token_hex(4)}"


def cli_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "taichi_swarm.cli", *args]


def evolve_argv(out: Path, *extra: str, generations: int = GENERATIONS) -> list[str]:
    return cli_argv("evolve", *FLAGS, "--generations", str(generations), "--out", str(out),
                    *extra)  # fmt: skip


@dataclass
class Ran:
    """A finished (or timed-out) command."""

    argv: list[str]
    rc: int | None
    out: str
    err: str
    seconds: float
    hung: bool = False

    def said(self) -> list[str]:
        """Its stderr's lines but Taichi's banner and warnings."""
        return [ln for ln in self.err.splitlines()
                if ln.strip() and not ln.startswith(("[Taichi]", "warning:"))]  # fmt: skip

    def warnings(self) -> list[str]:
        return [ln for ln in self.err.splitlines() if ln.startswith("warning:")]

    def traceback(self) -> str | None:
        if "Traceback" not in self.err:
            return None
        tail = [ln for ln in self.err.splitlines() if ln.strip()]
        return tail[-1][:200] if tail else "Traceback"


def start(argv: list[str], tag: str | None = None, cwd: Path | None = None,
          stdout=subprocess.DEVNULL) -> subprocess.Popen:  # fmt: skip
    """A command in a session of its own (so that a hang can be killed with its children)."""
    return subprocess.Popen(argv, stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=cwd,
                            env=env(tag), start_new_session=True)  # fmt: skip


def finish(proc: subprocess.Popen, argv: list[str], t0: float, timeout: float) -> Ran:
    """Wait for `proc`; past `timeout` it is a hang: its session is killed."""
    try:
        out, err = proc.communicate(timeout=max(0.1, timeout - (time.monotonic() - t0)))
        return Ran(argv, proc.returncode, out or "", err or "", time.monotonic() - t0)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        return Ran(argv, None, out or "", err or "", time.monotonic() - t0, hung=True)


def cli(*args: str, timeout: float = 300, tag: str | None = None, cwd: Path | None = None,
        argv: list[str] | None = None) -> Ran:  # fmt: skip
    """`taichi-swarm ARGS` (or `argv`), its output captured, killed as a hang past `timeout`."""
    argv = argv or cli_argv(*args)
    t0 = time.monotonic()
    return finish(start(argv, tag, cwd, stdout=subprocess.PIPE), argv, t0, timeout)


def one_line(ran: Ran, pattern: str | None = None) -> bool:
    """A clean refusal: exit 2, exactly one line (an `error:` one, matching `pattern`) besides
    warnings, no traceback."""
    said = ran.said()
    return (ran.rc == 2 and len(said) == 1 and said[0].startswith("error: ")
            and "Traceback" not in ran.err
            and (pattern is None or re.search(pattern, said[0]) is not None))  # fmt: skip


def judge_refusal(ran: Ran, pattern: str | None, changed: list[str],
                  wrote: list[str] = ()) -> tuple[str, str]:  # fmt: skip
    """The outcome of a case whose due answer is a refusal naming `pattern`."""
    if ran.hung:
        return "hang", f"no answer within {ran.seconds:.0f} s: {' '.join(ran.argv[3:])[:120]}"
    if ran.traceback():
        return "traceback", ran.traceback()
    if changed:
        return "loss", f"changed or gone: {', '.join(changed[:4])}"
    if not one_line(ran, pattern):
        return "other", f"exit {ran.rc}, said {ran.said()[:3]} (wanted one line ~ {pattern!r})"
    if wrote:
        return "other", f"refused but wrote {', '.join(wrote[:4])}"
    return "refusal", ran.said()[0][:160]


# Snapshots -------------------------------------------------------------------------------
def snapshot(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """What stands under `root`: relative path -> SHA-256 of a regular file's bytes, or its
    kind (fifo, dir, link -> target); lock files (written by every command that takes the
    lock, and checked apart) and the names in `skip` (a command's own outputs) left out."""
    out: dict[str, str] = {}
    if not root.exists():
        return out
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if name.endswith(".lock") or any(rel == s or rel.startswith(s + "/") for s in skip):
                continue
            if p.is_symlink():
                out[rel] = f"link -> {os.readlink(p)}"
            elif p.is_fifo():
                out[rel] = "fifo"
            elif p.is_dir():
                out[rel] = "dir"
            elif p.is_file():
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "other"
    return out


def changed(before: dict[str, str], after: dict[str, str]) -> list[str]:
    """Paths that were there and changed or vanished (a loss)."""
    return sorted(k for k, v in before.items() if after.get(k) != v)


def added(before: dict[str, str], after: dict[str, str]) -> list[str]:
    return sorted(set(after) - set(before))


def lock_state(directory: Path) -> str:
    """ "none", "held" (another process holds its flock) or "left" (a lock file, free)."""
    path = directory / "experiment.lock"
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return "none"
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return "held"
    finally:
        os.close(fd)
    return "left"


def temporaries(root: Path) -> int:
    return sum(1 for p in root.rglob("*") if p.name.endswith(".tmp")) if root.exists() else 0


# Processes left behind ---------------------------------------------------------------------
def tagged(tag: str) -> list[tuple[int, str]]:
    """The processes whose environment holds this case's tag (what it started, and theirs)."""
    want = f"{TAG}={tag}".encode()
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            if want not in (p / "environ").read_bytes().split(b"\0"):
                continue
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (p / "stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue
        if state != "Z":  # a zombie has ended; its parent has not yet collected it
            found.append((int(p.name), cmd.strip()[:100]))
    return found


def orphans(tag: str, grace: float = 20.0) -> list[str]:
    """Processes of the case still alive `grace` seconds after it ended (workers given time to
    see that their driver is gone), killed here; their command lines."""
    deadline = time.monotonic() + grace
    while (left := tagged(tag)) and time.monotonic() < deadline:
        time.sleep(0.25)
    for pid, _ in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return [cmd for _, cmd in left]


def children(pid: int) -> list[tuple[int, str]]:
    """The child processes of `pid` with their command lines."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            ppid = int((p / "stat").read_text().rpartition(")")[2].split()[1])
            if ppid == pid:
                cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                out.append((int(p.name), cmd))
        except (OSError, ValueError, IndexError):
            continue
    return out


# Results of the tiny experiment ----------------------------------------------------------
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
    try:
        for rel in RUN_FILES:
            a, b = data(out / rel), data(ref / rel)
            if sorted(a) != sorted(b) or any(not np.array_equal(a[k], b[k]) for k in b):
                return False
            if runlog.read_run(out / rel)["attrs"]["status"] != "complete":
                return False
        return all((out / n).read_bytes() == (ref / n).read_bytes()
                   for n in ("experiment.json", "summary.json"))  # fmt: skip
    except (OSError, ValueError, KeyError):
        return False


def valid_prefix(out: Path, ref: Path) -> bool:
    """Every run file there verifies and holds the uninterrupted run's first rows."""
    for rel in RUN_FILES:
        if not (out / rel).exists():
            continue
        try:
            d, r = runlog.read_run(out / rel), runlog.read_run(ref / rel)
        except (ValueError, OSError):
            return False
        g = d["generations"]
        if any(not np.array_equal(d[k], r[k][:g]) for k in runlog.CHECKSUMMED):
            return False
    return True


def held(out: Path) -> int:
    """Generations every run file holds (0 while one is missing or unreadable)."""
    fewest = GENERATIONS
    for rel in RUN_FILES:
        try:
            with h5py.File(out / rel, "r", locking=False) as f:
                fewest = min(fewest, int(f.attrs["generations_complete"]))
        except (OSError, KeyError):
            return 0
    return fewest


@dataclass
class Tally:
    """The cases of one group: each with its outcome (OUTCOMES) and a detail; and `notes`,
    counts of what was seen on the way (the earlier script's counters)."""

    group: str
    records: list[tuple[str, str, str]] = field(default_factory=list)
    notes: Counter = field(default_factory=Counter)

    def add(self, case: str, outcome: str, detail: str = "") -> str:
        assert outcome in OUTCOMES, outcome
        self.records.append((case, outcome, detail))
        if outcome not in ("ok", "refusal"):
            print(f"  ! {self.group} / {case}: {outcome}: {detail}", flush=True)
        return outcome

    def counts(self) -> dict[str, int]:
        c = Counter(o for _, o, _ in self.records)
        return {"cases": len(self.records), **{o: c[o] for o in OUTCOMES}}

    def to_dict(self) -> dict:
        return {**self.counts(), "notes": {k: int(v) for k, v in self.notes.items()},
                "failures": [{"case": c, "outcome": o, "detail": d}
                             for c, o, d in self.records if o not in ("ok", "refusal")],
                "refusals": sorted({d for _, o, d in self.records if o == "refusal"}),
                "cases_run": [f"{c}: {o}" for c, o, _ in self.records]}  # fmt: skip
