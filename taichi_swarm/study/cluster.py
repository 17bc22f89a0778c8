"""Experiments on a Dask cluster (docs/cluster.md): `evolve`, `crossval`, `scalability` and
`behaviour` fanned out over Dask distributed workers, with the files a local run writes.

Work units. Evolution: a group of runs of one arena with its whole evolution inside one task
(`evolve.evolve_unit`), so a generation's batch stays large on each worker; each arena's runs
are split into ceil(workers / arenas) contiguous groups (at most one run each, sizes differing by
at most one). Run k depends only on (experiment seed, k) and each swarm's rollout is independent
of its batch (docs/model.md §6–7), so the unit that evolves runs [a, b) of arena L writes the
files a local run writes, bit for bit (timings aside). Re-tests: one unit per test arena
(crossval), per controller (scalability) or per arena (behaviour); they return their results,
which the driver writes. A unit returns a small status (evolution) or its result arrays
(re-tests, at most a few MB); run files never travel through the scheduler.

Workers. One thread each, in processes started with `spawn` (never forked after `ti.init`);
Taichi starts once per worker process, in it, at its first unit (`_init_worker`), with
`cpu_threads` threads (local:N: the cores / N). On a GPU arch, local:N gives worker i the i-th
visible GPU through CUDA_VISIBLE_DEVICES before Taichi starts (a worker plugin, so a restarted
worker gets the same one); on Slurm request one GPU per job (`--gres=gpu:1`), which sets it.

Ownership. The driver holds the experiment's lock (`lock.experiment_lock`) for the whole
experiment, and passes its random `token` to every unit. A unit writes only its own run files,
and before each commit checks that the lock file still names that token (`_Guard`): units of a
driver that died, or was replaced by another, stop at their next commit, writing nothing. Each
unit also holds `arena<L>/run<k>.h5.lock` (flock) for each of its runs while it writes them, so
two copies of one unit (a worker that Dask took for dead but which still runs) never write the
same file at once; the copy that waits continues from what the other committed.

Faults. A worker killed mid-unit: Dask runs the unit again on a live worker (`retries`, and the
scheduler's `allowed-failures` for workers that die), and it continues from its runs' last
committed generation (the resume machinery, restricted to the unit's runs). A failure after
that ends the experiment with one line; `--resume` continues it (on a cluster or here).
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import socket
import subprocess
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import fail, is_int, shown_names
from . import fsio, interrupts, lock
from .experiment import ExperimentConfig
from .rundir import UNIT_LOCK_SUFFIX, record_written, run_paths, write_json_atomic

INSTALL = "pip install taichi-swarm[dask]"
CONNECT_TIMEOUT = 10  # seconds to reach a scheduler; a wrong address fails within 30 s
KEYS = ("cluster", "scheduler", "retries", "slurm")  # the [cluster] table of a TOML file


def _distributed():
    """The `distributed` module, or a one-line error saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise RuntimeError(f"--cluster: Dask is not installed; {INSTALL}") from None
    return distributed


@dataclass(frozen=True)
class ClusterSpec:
    """Where units run: a LocalCluster of `local` workers, a running `scheduler` (an address),
    or a Slurm cluster started here from `slurm` (dask_jobqueue.SLURMCluster keyword
    arguments, plus `jobs`: how many jobs to submit)."""

    local: int | None = None
    scheduler: str | None = None
    slurm: dict[str, Any] | None = None
    retries: int = 3
    cpu_threads: int | None = None
    options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, cluster: str | None = None, scheduler: str | None = None,
              table: dict | None = None, cpu_threads: int | None = None,
              where: str = "[cluster]") -> ClusterSpec | None:  # fmt: skip
        """The flags (`--cluster local:N`, `--scheduler ADDRESS`) over a TOML [cluster] table
        (keys KEYS); None where neither asks for a cluster."""
        table = dict(table or {})
        unknown = sorted(set(table) - set(KEYS))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {shown_names(unknown)}; accepted: "
                             f"{', '.join(KEYS)}")  # fmt: skip
        if cluster is not None or scheduler is not None:  # flags win over the whole table
            table = {k: v for k, v in table.items() if k == "retries"}
            table.update({k: v for k, v in (("cluster", cluster), ("scheduler", scheduler))
                          if v is not None})  # fmt: skip
        asked = [k for k in ("cluster", "scheduler", "slurm") if table.get(k) is not None]
        if not asked:
            return None
        if len(asked) > 1:
            raise ValueError(f"--cluster: give one of --cluster local:N, --scheduler ADDRESS "
                             f"or [cluster] slurm, not {' and '.join(asked)}")  # fmt: skip
        retries = table.get("retries", 3)
        if not (is_int(retries) and retries >= 0):
            fail("cluster.retries", "an integer >= 0", retries)
        if cpu_threads is not None and not (is_int(cpu_threads) and cpu_threads >= 1):
            fail("--cpu-threads", "a positive integer", cpu_threads)
        kind = asked[0]
        value = table[kind]
        if kind == "cluster":
            text = str(value)
            n = text.partition(":")[2]
            if not (text.startswith("local:") and n.isdigit() and int(n) >= 1):
                raise ValueError(f"--cluster: expected local:N (N >= 1 worker processes on this "
                                 f"machine), got {text!r}; for a running scheduler (SSH, Slurm) "
                                 "give --scheduler ADDRESS")  # fmt: skip
            return cls(local=int(n), retries=retries, cpu_threads=cpu_threads)
        if kind == "scheduler":
            if not isinstance(value, str) or not value.strip():
                fail("--scheduler", "a scheduler address such as tcp://host:8786", value)
            return cls(scheduler=value.strip(), retries=retries, cpu_threads=cpu_threads)
        if not isinstance(value, dict) or not is_int(value.get("jobs", 1)):
            fail("cluster.slurm", "a table of SLURMCluster settings and `jobs` (an integer)",
                 value)  # fmt: skip
        return cls(slurm=dict(value), retries=retries, cpu_threads=cpu_threads)

    def local_workers(self, units: int | None = None) -> tuple[int, str | None]:
        """The worker processes `local:N` starts: N, but at most one per usable core of this
        machine and one per work unit (`units`, where known): more only add start-up time
        (local:64 on 2 cores: 122 s against 26 s for local:2), and the results do not depend on
        the count. With the line that says so, where that is fewer than N (else None)."""
        cores = usable_cores()
        n = min(self.local, cores, units or self.local)
        if n == self.local:
            return n, None
        why = [f"{cores} usable core{'s' if cores > 1 else ''}"]
        if units is not None and units < min(self.local, cores):
            why.append(f"{units} work unit{'s' if units > 1 else ''}")
        return n, (f"--cluster: local:{self.local} on {' for '.join(why)}: starting {n} worker "
                   f"process{'es' if n > 1 else ''} (one per core and unit; more would only "
                   "add start-up time, and the results do not depend on it)")  # fmt: skip

    def describe(self, units: int | None = None) -> str:
        if self.local is not None:
            return f"a local cluster of {self.local_workers(units)[0]} worker processes"
        if self.scheduler is not None:
            return f"the Dask scheduler at {self.scheduler}"
        return f"a Slurm cluster of {self.slurm.get('jobs', 1)} jobs"


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask: a Slurm job's, a container's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _visible_gpus() -> list[str]:
    """The GPUs this machine shows (CUDA_VISIBLE_DEVICES if set, else `nvidia-smi -L`)."""
    given = os.environ.get("CUDA_VISIBLE_DEVICES")
    if given is not None:
        return [g for g in given.split(",") if g.strip()]
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return []
    return [str(i) for i, line in enumerate(out.stdout.splitlines()) if line.startswith("GPU")]


class _OneGPU:
    """Worker plugin: worker i sees only GPU i (mod the visible GPUs), set before Taichi starts."""

    name = "taichi-swarm-one-gpu"

    def __init__(self, gpus: list[str]):
        self.gpus = gpus

    def setup(self, worker) -> None:
        try:
            i = int(worker.name)
        except (TypeError, ValueError):
            i = abs(hash(worker.name))
        os.environ["CUDA_VISIBLE_DEVICES"] = self.gpus[i % len(self.gpus)]

    def teardown(self, worker) -> None:
        pass

    def transition(self, key, start, finish, **kwargs) -> None:
        pass


def _reachable(address: str) -> None:
    """Raise OSError at once if a tcp:// address refuses connections, or after CONNECT_TIMEOUT
    if it does not answer (other protocols are left to Dask)."""
    if not address.startswith("tcp://"):
        return
    host, _, port = address[len("tcp://") :].rpartition(":")
    if not port.isdigit():
        raise ValueError(f"no port in {address!r}")
    with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT):
        pass


class NotAScheduler(ValueError):
    """Something answers at the address, but not as a Dask scheduler does."""


def _handshake(address: str) -> None:
    """Raise NotAScheduler unless a Dask scheduler answers at `address` within CONNECT_TIMEOUT:
    distributed's connect waits for the handshake's reply for ever once a connection is open
    (a web server on that port never sends one), and Client(timeout=) does not bound that wait.
    The exchange runs in a thread of its own, with its own event loop."""
    import asyncio

    from distributed.comm import connect

    async def identity():
        comm = await connect(address, timeout=CONNECT_TIMEOUT)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    box: dict = {}

    def run() -> None:
        try:
            box["reply"] = asyncio.run(asyncio.wait_for(identity(), CONNECT_TIMEOUT))
        except BaseException as exc:  # noqa: BLE001 - reported below, in the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=run, name="dask-handshake", daemon=True)
    thread.start()
    thread.join(CONNECT_TIMEOUT + 2)
    error = box.get("error")
    if isinstance(error, OSError) and not isinstance(error, TimeoutError):
        raise error
    reply = box.get("reply")
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        what = f"a Dask {reply['type']}" if isinstance(reply, dict) and "type" in reply else (
            "something that accepts connections but sends no Dask handshake")  # fmt: skip
        raise NotAScheduler(f"what answers there is {what}, not a Dask scheduler")


class Units:
    """A connected cluster: `units(fn, jobs)` runs fn(*job) for every job as work units (each
    in a worker with Taichi started on `arch`, with fast-math as `fast_math`) and returns their
    results in order; `backend`
    is what a worker reports it ran on (for the files' provenance). Use it as a context."""

    def __init__(
        self, spec: ClusterSpec, arch: str, fast_math: bool = False, units: int | None = None
    ):
        self.spec, self.arch, self.fast_math = spec, arch, bool(fast_math)
        self.units = units  # how many work units, where known
        self.backend: dict | None = None
        self._stack = contextlib.ExitStack()
        self.client = None
        self.workers = 1
        self.cpu_threads = spec.cpu_threads

    def __enter__(self) -> Units:
        try:
            self._connect()
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        with interrupts.deferred():
            self._stack.close()

    def _connect(self) -> None:
        distributed = _distributed()
        import dask

        spec = self.spec
        self._stack.enter_context(dask.config.set({
            "distributed.worker.multiprocessing-method": "spawn",  # never fork Taichi
            "distributed.scheduler.allowed-failures": max(spec.retries, 1),
        }))  # fmt: skip
        if spec.scheduler is not None:
            address = spec.scheduler if "://" in spec.scheduler else f"tcp://{spec.scheduler}"
            try:
                _reachable(address)  # a closed port answers at once, not after Dask's retries
                _handshake(address)  # a server that is not Dask's: within the timeout too
                client = distributed.Client(address, timeout=CONNECT_TIMEOUT)
            except Exception as exc:  # noqa: BLE001 - whatever answered, it is no scheduler
                why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                if not isinstance(exc, OSError | TimeoutError | ValueError):
                    why = f"what answers there is not a Dask scheduler: {type(exc).__name__}"
                raise ValueError(
                    f"--scheduler: no Dask scheduler answers at {spec.scheduler} within "
                    f"{CONNECT_TIMEOUT} s ({why[:160]}); check the address, or start one "
                    "(docs/cluster.md)"
                ) from None
            self._stack.enter_context(client)
            workers = client.scheduler_info().get("workers", {})
            self.workers = max(1, len(workers))
            threads = sorted({w.get("nthreads", 1) for w in workers.values()} - {1})
            if threads:
                warnings.warn(f"{spec.scheduler}: workers with {threads[-1]} threads run one "
                              "unit at a time each (Taichi runs on one thread per process); "
                              "start them with --nthreads 1 and more --nworkers",
                              stacklevel=2)  # fmt: skip
        elif spec.local is not None:
            n, note = spec.local_workers(self.units)
            if note:
                warnings.warn(note, stacklevel=2)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "port 8787 in use" and the like
                cluster = distributed.LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True,
                    dashboard_address=None, silence_logs=50,  # one line per failure: ours
                )  # fmt: skip
            self._stack.enter_context(cluster)
            client = self._stack.enter_context(distributed.Client(cluster))
            self.workers = n
            if self.cpu_threads is None:
                self.cpu_threads = max(1, (os.cpu_count() or 1) // n)
        else:
            try:
                from dask_jobqueue import SLURMCluster
            except ImportError:
                raise RuntimeError(f"[cluster] slurm: dask-jobqueue is not installed; "
                                   f"{INSTALL}") from None  # fmt: skip
            options = dict(spec.slurm)
            jobs = int(options.pop("jobs", 1))
            cluster = self._stack.enter_context(SLURMCluster(**options))
            cluster.scale(jobs=jobs)
            client = self._stack.enter_context(distributed.Client(cluster))
            per_job = int(options.get("processes", 1) or 1)
            self.workers = jobs * per_job
            if self.cpu_threads is None and options.get("cores"):
                self.cpu_threads = max(1, int(options["cores"]) // per_job)
        self.client = client
        if self.arch in ("cuda", "gpu") and spec.local is not None:
            gpus = _visible_gpus()
            if gpus:
                client.register_plugin(_OneGPU(gpus))

    def submit(self, fn, *args, key: str):
        return self.client.submit(_in_worker, fn, self.arch, self.cpu_threads, self.fast_math,
                                  *args, key=key, retries=self.spec.retries,
                                  pure=False)  # fmt: skip

    def __call__(self, fn, jobs: list[tuple]) -> list:
        tag = os.urandom(4).hex()
        futures = [self.submit(fn, *job, key=f"{fn.__name__}-{i}-{tag}")
                   for i, job in enumerate(jobs)]  # fmt: skip
        return [r for r, _ in wait_all(self, futures, lambda: None)]


def wait_all(units: Units, futures: list, tick, period: float = 0.5) -> list:
    """The results of futures (in order), calling tick() every `period` s while they run; the
    first unit that fails (after Dask's retries) cancels the rest and raises one line."""
    distributed = _distributed()
    pending = set(futures)
    while pending:
        try:
            done, pending = distributed.wait(list(pending), timeout=period,
                                             return_when="FIRST_COMPLETED")  # fmt: skip
        except TimeoutError:
            done = set()
        for f in done:
            if f.status != "finished":
                try:
                    f.result()
                except Exception as exc:
                    for other in futures:
                        other.cancel()
                    name = type(exc).__name__
                    raise RuntimeError(f"cluster: work unit {f.key} failed ({name}: "
                                       f"{str(exc).splitlines()[0] if str(exc) else ''})"
                                       ) from None  # fmt: skip
        interrupts.check()
        tick()
    results = units.client.gather(futures)
    for _, info in results:
        units.backend = units.backend or info
    return results


_taichi_thread = None


def _in_worker(fn, arch: str, cpu_threads: int | None, fast_math: bool, *args):
    """fn(*args) in a worker process, Taichi started there first (once per process), on the
    process's one Taichi thread (Taichi must run in the thread that started it, whatever
    thread Dask runs the task in); returns (result, the backend that ran it)."""
    global _taichi_thread
    if _taichi_thread is None:
        from concurrent.futures import ThreadPoolExecutor

        _taichi_thread = ThreadPoolExecutor(1, thread_name_prefix="taichi")
    return _taichi_thread.submit(_in_taichi_thread, fn, arch, cpu_threads, fast_math,
                                 *args).result()  # fmt: skip


def _in_taichi_thread(fn, arch: str, cpu_threads: int | None, fast_math: bool, *args):
    from .. import backend

    if backend.arch() is None:
        backend.init(arch, cpu_threads=cpu_threads, fast_math=fast_math)
    else:
        backend.ensure_init(arch, fast_math=fast_math)
    return fn(*args), backend.backend_info()


# Evolution --------------------------------------------------------------------------------
class Superseded(RuntimeError):
    """The driver that started a unit no longer holds the experiment's lock."""


@dataclass(frozen=True)
class _Guard:
    """Raises Superseded unless out_dir's lock still names the driver's token."""

    out_dir: str
    token: str

    def __call__(self) -> None:
        now = lock.owner(self.out_dir)
        if now.get("token") != self.token:
            who = lock.describe(now) if now else "nobody"
            raise Superseded(f"{self.out_dir}: its lock is now held by {who}, not by the driver "
                             "that started this unit; it stops without writing")  # fmt: skip


@contextlib.contextmanager
def unit_locks(paths: list[Path], guard, poll: float = 0.2):
    """Hold `<run>.h5.lock` (flock) of every path, in order, waiting while another copy of
    the unit holds one (guard() is called meanwhile); the lock files are removed at the end."""
    held: list[tuple[int, Path]] = []
    try:
        for p in sorted(paths):
            path = p.with_name(p.name + UNIT_LOCK_SUFFIX)
            fsio.make_dirs(path.parent)
            while True:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    guard()
                    time.sleep(poll)
                    continue
                try:
                    same = os.stat(path).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if same:
                    break
                os.close(fd)  # its holder removed it meanwhile: lock the new one
            held.append((fd, path))
        yield
    finally:
        for fd, path in reversed(held):
            with contextlib.suppress(OSError):
                if os.stat(path).st_ino == os.fstat(fd).st_ino:
                    os.unlink(path)
            os.close(fd)


def evolve_unit(exp: ExperimentConfig, out_dir: str, arena: float, start: int, stop: int,
                token: str) -> dict:  # fmt: skip
    """The evolution work unit: runs [start, stop) of one arena (`evolve.evolve_unit`),
    holding their unit locks and guarded by the driver's token; returns a small status."""
    from .evolve import evolve_unit as evolve_runs

    guard = _Guard(str(out_dir), token)
    guard()
    paths = run_paths(Path(out_dir), exp, arena)[start:stop]
    with unit_locks(paths, guard):
        status = evolve_runs(exp, out_dir, arena, range(start, stop), guard=guard)
    return {**status, "pid": os.getpid(), "host": socket.gethostname()}


def split(exp: ExperimentConfig, workers: int) -> list[tuple[float, int, int]]:
    """The work units (arena, first run, stop) for `workers` workers: each arena's runs in
    ceil(workers / arenas) contiguous groups (at most `runs`), sizes differing by at most one."""
    groups = min(exp.runs, max(1, math.ceil(workers / len(exp.arenas))))
    units = []
    for arena in exp.arenas:
        bounds = [round(i * exp.runs / groups) for i in range(groups + 1)]
        units += [(arena, a, b) for a, b in zip(bounds, bounds[1:], strict=False) if b > a]
    return units


def _held(out_dir: Path, exp: ExperimentConfig, unit: tuple[float, int, int]) -> int:
    """Generations the unit's runs all hold now (attributes only, no HDF5 file locks)."""
    from .runlog import held_generations

    arena, a, b = unit
    return min(held_generations(p) for p in run_paths(out_dir, exp, arena)[a:b])


def evolve(exp: ExperimentConfig, out_dir: str | Path, spec: ClusterSpec, resume: bool = False,
           overwrite: bool = False, show_progress: bool = True, echo=print) -> dict:  # fmt: skip
    """`run_evolution` on a cluster: the same checks and files, one progress bar over all units,
    and the summary (computed by a worker, written here); returns the summary. Holds out_dir's
    lock throughout (re-entrant: the command line takes it first)."""
    from ..sim.limits import check_fits
    from .evolve import prepare_directory
    from .summary import summarize

    # the workers run elsewhere (another folder, another host): they get the absolute path
    out_dir = Path(os.path.abspath(out_dir))
    most = exp.total_runs  # work units: at most one run each
    with lock.experiment_lock(out_dir, "evolve"), Units(spec, exp.arch, exp.fast_math,
                                                         most) as units:  # fmt: skip
        units_ = split(exp, units.workers)
        sizes = {(arena, b - a) for arena, a, b in units_}
        check_fits([(exp.sim_config(arena), n * exp.population * exp.repetitions)
                    for arena, n in sizes],
                   extra=exp.optimiser_arrays(max(n for _, n in sizes)))  # fmt: skip
        prepare_directory(exp, out_dir, resume=resume, overwrite=overwrite)
        token = lock.held_token(out_dir)
        echo(f"cluster: {spec.describe(most)}, {len(units_)} work units "
             f"({', '.join(f'{L:g} m runs {a}-{b - 1}' for L, a, b in units_)})")  # fmt: skip
        futures = [units.submit(evolve_unit, exp, str(out_dir), arena, a, b, token,
                                key=f"evolve-{exp.name}-arena{arena:g}-runs{a}-{b}-{token[:8]}")
                   for arena, a, b in units_]  # fmt: skip
        bar = _bar(exp, len(units_), show_progress)
        done_before = [0.0]

        def tick() -> None:
            if bar is None:
                return
            held = sum(_held(out_dir, exp, u) * (u[2] - u[1]) for u in units_)
            n = held / exp.total_runs
            bar.update(n - done_before[0])
            done_before[0] = n
            finished = sum(f.status == "finished" for f in futures)
            bar.set_postfix_str(f"units done {finished}/{len(units_)}")

        try:
            wait_all(units, futures, tick)
            tick()
        finally:
            if bar is not None:
                bar.close()
        result, _ = units.submit(
            summarize, str(out_dir), False, key=f"summary-{token[:8]}"
        ).result()
        record_written(out_dir, out_dir / "summary.json")
        write_json_atomic(out_dir / "summary.json", result)
    return result


def _bar(exp: ExperimentConfig, n_units: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=exp.generations, desc=f"evolve {exp.name} ({n_units} units)",
                unit="gen", dynamic_ncols=True,
                bar_format="{l_bar}{bar}| {n:.1f}/{total} gen "
                "[{elapsed}<{remaining}{postfix}]")  # fmt: skip
