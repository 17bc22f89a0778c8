"""The cluster group of the stress script (docs/cluster.md): the tiny experiment on `--cluster
local:2` and on an external scheduler with 2 workers (`dask scheduler`, `dask worker`, started
in a folder of their own, as a user on SSH machines would).

- driver SIGKILL: the driver killed at random moments (1-2 times per experiment, on local:2 or
  the external scheduler), then `--resume` on local:2, on the scheduler or in one process:
  after each kill every run file verifies and is a prefix of the uninterrupted run, no process
  of the case is left; the final resume is bit-identical to the uninterrupted run.
- worker SIGKILL: one of local:2's worker processes killed once every run holds 1-6
  generations: the experiment ends complete and bit-identical, or fails with one line and
  then resumes bit-identical.
- scheduler: a web server (`python -m http.server`) and a closed port as `--scheduler`, for a
  new experiment and for `--resume` of a finished one: one line within 15 s, exit 2, nothing
  written or changed, no lock left; a relative `--out` with the external workers in another
  folder ends bit-identical.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from stress_common import (
    GENERATIONS,
    Tally,
    added,
    changed,
    children,
    cli,
    env,
    evolve_argv,
    finish,
    held,
    judge_refusal,
    lock_state,
    new_tag,
    one_line,
    orphans,
    same_as,
    snapshot,
    start,
    temporaries,
    valid_prefix,
)  # fmt: skip

LOCAL = ("--cluster", "local:2")


class External:
    """A Dask scheduler and one `dask worker` process with 2 worker processes of one thread,
    started in `folder` (the driver runs elsewhere), as docs/cluster.md tells a user."""

    def __init__(self, folder: Path):
        folder.mkdir(parents=True)
        self.folder, self.tag = folder, new_tag("external")
        dask = Path(sys.executable).with_name("dask")
        scheduler = [str(dask), "scheduler"] if dask.exists() else [
            sys.executable, "-m", "distributed.cli.dask_scheduler"]  # fmt: skip
        worker = [str(dask), "worker"] if dask.exists() else [
            sys.executable, "-m", "distributed.cli.dask_worker"]  # fmt: skip
        self.procs = [self._start([*scheduler, "--host", "127.0.0.1", "--port", "0",
                                   "--no-dashboard", "--scheduler-file", "scheduler.json"],
                                  "scheduler.log")]  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, ValueError, KeyError):
                self.address = json.loads((folder / "scheduler.json").read_text())["address"]
                break
            time.sleep(0.2)
        else:
            raise RuntimeError(f"the external scheduler did not start: {self.log('scheduler')}")
        self.procs.append(self._start([*worker, self.address, "--nworkers", "2", "--nthreads",
                                       "1", "--no-dashboard"], "worker.log"))  # fmt: skip
        import distributed

        with distributed.Client(self.address, timeout=30) as client:
            client.wait_for_workers(2, timeout=120)

    def _start(self, argv: list[str], log: str) -> subprocess.Popen:
        # its log to a file: a pipe nobody reads would fill and stop it
        with open(self.folder / log, "wb") as fh:
            return subprocess.Popen(argv, cwd=self.folder, env=env(self.tag), stdout=fh,
                                    stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip

    def log(self, name: str) -> str:
        with contextlib.suppress(OSError):
            return (self.folder / f"{name}.log").read_text()[-500:]
        return ""

    def stop(self) -> None:
        for proc in reversed(self.procs):  # workers first, as a user would
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        orphans(self.tag, grace=10)  # ours, not the package's: not counted


def flags(mode: str, ext: External | None) -> tuple[str, ...]:
    return {"local:2": LOCAL, "scheduler": ("--scheduler", ext.address) if ext else LOCAL,
            "none": ()}[mode]  # fmt: skip


def judge_end(t: Tally, case: str, ran, out: Path, ref: Path, tag: str,
              again: tuple[str, ...] | None = None) -> str:  # fmt: skip
    """A cluster run that must end bit-identical to the uninterrupted run, leaving no process
    and no lock. Where it fails with one line, `again` (a flag set) resumes it once more, to
    tell a loss from a refusal."""
    left = orphans(tag)
    if ran.hung:
        return t.add(case, "hang", f"no end within {ran.seconds:.0f} s")
    if ran.traceback():
        return t.add(case, "traceback", ran.traceback())
    if left:
        return t.add(case, "orphan", f"{len(left)} left: {left[0]}")
    if ran.rc != 0:
        detail = f"exit {ran.rc}: {ran.said()[:2]}"
        if again is not None and one_line(ran):
            second = cli(argv=evolve_argv(out, *again, "--resume"), timeout=300, tag=tag)
            orphans(tag)
            t.notes["failed with one line, then resumed"] += 1
            if second.rc == 0 and same_as(out, ref):
                return t.add(case, "other", f"{detail}; a second resume ended bit-identical")
            return t.add(case, "loss", f"{detail}; a second resume: exit {second.rc}")
        return t.add(case, "other", detail)
    if not same_as(out, ref):
        return t.add(case, "loss", "not bit-identical to the uninterrupted run")
    if lock_state(out) != "none":
        return t.add(case, "other", f"experiment.lock {lock_state(out)} after the end")
    t.notes["unit lock files left (documented: a SIGKILLed unit's)"] += sum(
        1 for _ in out.rglob("*.h5.lock"))  # fmt: skip
    t.notes["temporary files left"] += temporaries(out)
    return t.add(case, "ok")


def driver_kills(n: int, ref: Path, work: Path, rng: random.Random, seconds: dict,
                 ext: External | None) -> Tally:  # fmt: skip
    t = Tally("cluster: driver SIGKILL + resume")
    for i in range(n):
        out = work / f"ckill{i}"
        for j in range(rng.randint(1, 2)):
            mode = rng.choice(["local:2", "local:2", "scheduler"])
            resume = ("--resume",) if (out / "experiment.json").exists() else ()
            tag = new_tag("ckill")
            proc = start(evolve_argv(out, *flags(mode, ext), *resume), tag)
            delay = rng.uniform(0.05, 0.7) * seconds[mode]  # 0.9: 6 of 33 came after the end
            time.sleep(delay)
            alive = proc.poll() is None
            proc.kill()
            _, err = proc.communicate()
            t.notes["kills that landed while the driver ran"] += alive
            case = f"experiment {i}, kill {j} ({mode}, at {delay:.1f} s)"
            left = orphans(tag)
            if "Traceback" in err:
                t.add(case, "traceback", err.strip().splitlines()[-1][:200])
            elif left:
                t.add(case, "orphan", f"{len(left)} alive 20 s after the driver's death: "
                      f"{left[0]}")  # fmt: skip
            elif not valid_prefix(out, ref):
                t.add(case, "loss", "a run file no longer verifies or is no prefix")
            elif lock_state(out) == "held":
                t.add(case, "other", "experiment.lock still held after its driver died")
            else:
                t.add(case, "ok")
        mode = rng.choice(["local:2", "none", "scheduler"])
        resume = ("--resume",) if (out / "experiment.json").exists() else ()
        if not resume:
            t.notes["killed before experiment.json: started again without --resume"] += 1
        tag = new_tag("cresume")
        ran = cli(argv=evolve_argv(out, *flags(mode, ext), *resume), timeout=300, tag=tag)
        judge_end(t, f"experiment {i}, final resume ({mode})", ran, out, ref, tag,
                  again=flags(mode, ext))  # fmt: skip
    return t


def worker_kills(n: int, ref: Path, work: Path, rng: random.Random) -> Tally:
    t = Tally("cluster: worker SIGKILL")
    for i in range(n):
        out, tag = work / f"wkill{i}", new_tag("wkill")
        argv = evolve_argv(out, *LOCAL)
        t0 = time.monotonic()
        proc = start(argv, tag)
        at, victim = rng.randint(1, GENERATIONS - 2), None
        while proc.poll() is None and time.monotonic() - t0 < 240:
            if held(out) >= at:
                workers = [pid for pid, cmd in children(proc.pid) if "spawn_main" in cmd]
                if workers:
                    victim = rng.choice(workers)
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(victim, signal.SIGKILL)
                    break
            time.sleep(0.05)
        ran = finish(proc, argv, t0, 300)
        if victim is None:
            t.notes["ended before a worker could be killed"] += 1
        else:
            t.notes["workers killed mid-run"] += 1
        case = f"run {i}, worker killed at {at} generations" if victim else f"run {i}"
        if ran.rc not in (0, None) and one_line(ran) and not ran.traceback():
            # one line is a due answer to a lost worker; the resume must then finish it
            t.notes["failed with one line, then resumed"] += 1
            orphans(tag)
            ran = cli(argv=evolve_argv(out, *LOCAL, "--resume"), timeout=300, tag=tag)
            case += ", then resumed"
        judge_end(t, case, ran, out, ref, tag)
    return t


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def web_server(folder: Path, tag: str) -> tuple[subprocess.Popen, int]:
    folder.mkdir(parents=True, exist_ok=True)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind",
                             "127.0.0.1"], cwd=folder, env=env(tag), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
            return proc, port
        time.sleep(0.1)
    raise RuntimeError("python -m http.server did not start")


def servers(n: int, ref: Path, work: Path, ext: External | None) -> Tally:
    t = Tally("cluster: scheduler")
    www_tag = new_tag("www")
    www, port = web_server(work / "www", www_tag)
    try:
        for i in range(n):
            for what, address in (("a web server", f"tcp://127.0.0.1:{port}"),
                                  ("a closed port", f"tcp://127.0.0.1:{free_port()}")):  # fmt: skip
                for kind in ("new", "resume"):
                    out, tag = work / f"server{i}-{kind}-{what[2:6]}", new_tag("server")
                    if kind == "resume":
                        shutil.copytree(ref, out)
                    before = snapshot(out)
                    extra = ("--resume",) if kind == "resume" else ()
                    ran = cli(argv=evolve_argv(out, "--scheduler", address, *extra),
                              timeout=60, tag=tag)  # fmt: skip
                    after = snapshot(out)
                    case = f"{what} as --scheduler, {kind} experiment ({ran.seconds:.1f} s)"
                    outcome, detail = judge_refusal(
                        ran,
                        rf"^error: --scheduler: no Dask scheduler answers at "
                        rf"{address} within 10 s",
                        changed(before, after),
                        added(before, after),
                    )
                    t.notes[f"longest refusal, {what} (s)"] = max(
                        t.notes[f"longest refusal, {what} (s)"], round(ran.seconds))  # fmt: skip
                    if outcome == "refusal" and ran.seconds > 15:
                        outcome, detail = "other", f"refused after {ran.seconds:.1f} s"
                    elif outcome == "refusal" and lock_state(out) != "none":
                        outcome, detail = "other", f"experiment.lock {lock_state(out)} after"
                    elif outcome == "refusal" and kind == "new" and out.exists():
                        outcome, detail = "other", f"{out} made"
                    left = orphans(tag, grace=5)
                    if left and outcome in ("refusal", "ok"):
                        outcome, detail = "orphan", left[0]
                    t.add(case, outcome, detail)
            if ext is not None:
                driver = work / f"driver{i}"  # not where the workers started
                driver.mkdir()
                tag = new_tag("relative")
                ran = cli(argv=evolve_argv(Path("exp"), "--scheduler", ext.address),
                          timeout=300, tag=tag, cwd=driver)  # fmt: skip
                judge_end(t, f"relative --out, workers started in another folder "
                          f"({ran.seconds:.1f} s)", ran, driver / "exp", ref, tag)  # fmt: skip
    finally:
        www.terminate()
        www.wait()
        orphans(www_tag, grace=5)
    return t


def run(args, ref: Path, work: Path, rng: random.Random) -> list[Tally]:
    first = Tally("cluster: uninterrupted")
    seconds = {}
    out, tag = work / "cluster-local", new_tag("cref")
    ran = cli(argv=evolve_argv(out, *LOCAL), timeout=300, tag=tag)
    judge_end(first, "local:2", ran, out, ref, tag)
    seconds["local:2"] = ran.seconds
    ext = None
    try:
        ext = External(work / "elsewhere")
        out, tag = work / "cluster-external", new_tag("cref")
        ran = cli(argv=evolve_argv(out, "--scheduler", ext.address), timeout=300, tag=tag)
        judge_end(first, "external scheduler", ran, out, ref, tag)
        seconds["scheduler"] = ran.seconds
    except Exception as exc:  # noqa: BLE001 - said, and its cases skipped
        print(f"  no external scheduler ({exc}); its cases run on local:2", flush=True)
        first.notes["no external scheduler: its cases ran on local:2"] += 1
        seconds["scheduler"] = seconds["local:2"]
    print(f"  uninterrupted: local:2 {seconds['local:2']:.1f} s, external scheduler "
          f"{seconds['scheduler']:.1f} s", flush=True)  # fmt: skip
    try:
        tallies = [first, driver_kills(args.cluster_kills, ref, work, rng, seconds, ext),
                   worker_kills(args.worker_kills, ref, work, rng),
                   servers(args.cluster_servers, ref, work, ext)]  # fmt: skip
    finally:
        if ext is not None:
            ext.stop()
    return tallies
