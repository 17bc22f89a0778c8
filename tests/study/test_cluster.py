"""Experiments on a Dask cluster (study/cluster.py, docs/cluster.md): a cluster's files equal a
local run's bit for bit (timings and provenance aside), a worker killed mid-unit changes nothing,
a wrong scheduler address fails fast and writes nothing, a unit of another driver writes nothing.

The reference is the same tiny experiment run here (`run_evolution`, Taichi of this process); the
cluster is a LocalCluster of 2 worker processes x 1 thread (spawned, Taichi started in each).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import plain

from taichi_swarm.config import load_toml
from taichi_swarm.study import cluster
from taichi_swarm.study.evolve import prepare_directory, run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.lock import experiment_lock
from taichi_swarm.study.retests import run_retest

distributed = pytest.importorskip("distributed")

EXP = ExperimentConfig().with_overrides(arenas=(10.0, 30.0), runs=3, population=4, duration=5.0,
                                        generations=5, seed=7)  # what FLAGS make  # fmt: skip
FLAGS = ("--arena", "10", "30", "--runs", "3", "--population", "4", "--duration", "5",
         "--generations", "5", "--seed", "7")  # fmt: skip
RUN_FILES = [f"arena{a}/run{k}.h5" for a in (10, 30) for k in range(3)]


def contents(path: Path) -> dict:
    """Every dataset and attribute of a run file but timings ("time", "seconds") and the
    provenance of who computed it (its segments)."""
    out = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and "time" not in name and "seconds" not in name:
                if name not in ("provenance", "segment"):
                    out[name] = obj[()]

        f.visititems(visit)
        out["checkpoint.attrs"] = {k: plain(v) for k, v in f["checkpoint"].attrs.items()}
        keep = ("status", "run", "experiment_seed", "sim_config_json", "experiment_json",
                "generations_complete")  # fmt: skip
        out["attrs"] = {k: plain(f.attrs[k]) for k in keep}
    return out


def assert_same_experiment(out: Path, ref: Path) -> None:
    for rel in RUN_FILES:
        a, b = contents(out / rel), contents(ref / rel)
        assert sorted(a) == sorted(b), rel
        assert a["attrs"]["status"] == "complete", rel
        for name in b:
            if isinstance(b[name], np.ndarray):
                assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name
            else:
                assert a[name] == b[name], (rel, name)
    for name in ("experiment.json", "summary.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    left = sorted(p.name for p in out.rglob("*") if p.suffix in (".tmp", ".lock"))
    assert not left, left


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The tiny experiment run here, in one process, and its summary."""
    from taichi_swarm.study.summary import summarize

    out = tmp_path_factory.mktemp("local") / "exp"
    run_evolution(EXP, out, show_progress=False)
    summarize(out)
    return out


@pytest.fixture(scope="module")
def address():
    """The scheduler of `--cluster local:2` (a LocalCluster of 2 worker processes x 1 thread,
    spawned), which the tests' drivers reach as `--scheduler ADDRESS`."""
    with cluster.Units(cluster.ClusterSpec.parse("local:2"), "cpu") as units:
        assert units.cpu_threads == max(1, os.cpu_count() // 2)
        yield units.client.scheduler.address


def test_a_local_cluster_from_the_command_line_equals_a_local_run(tmp_path, reference, address):
    """Also with a relative --out while the workers run in another folder (this test's): the
    units were told the relative path and stopped ("its lock is now held by nobody")."""
    out = tmp_path / "exp"
    assert Path.cwd() != tmp_path  # where the workers were started
    proc = subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", "evolve", *FLAGS, "--out", "exp",
         "--scheduler", address],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "2 work units (10 m runs 0-2, 30 m runs 0-2)" in proc.stdout
    assert "Evolution summary of 'default'" in proc.stdout
    assert "5.0/5 gen" in proc.stderr  # one progress bar over all units
    assert_same_experiment(out, reference)


def test_worker_killed_mid_unit_resumes_the_unit_from_its_last_generation(tmp_path, reference,
                                                                         address):  # fmt: skip
    """Kill (SIGKILL, by pid) a worker while its unit runs, once the unit's runs hold a
    generation: Dask runs the unit again, it continues from the committed generations (a second
    provenance segment), and the data equal the uninterrupted local run's."""
    out = tmp_path / "exp"
    spec = cluster.ClusterSpec(scheduler=address)
    units = cluster.split(EXP, 2)
    killed: dict = {}

    def killer():
        with distributed.Client(address, timeout=10) as client:
            pids = client.run(os.getpid)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not killed:
                for addr, keys in client.processing().items():
                    for key in keys:
                        unit = next((u for u in units if f"arena{u[0]:g}-runs{u[1]}-" in key),
                                    None)  # fmt: skip
                        if unit and 1 <= cluster._held(out, EXP, unit) < 4:
                            os.kill(pids[addr], signal.SIGKILL)
                            killed.update(unit=unit, pid=pids[addr])
                            return
                time.sleep(0.01)

    thread = threading.Thread(target=killer)
    thread.start()
    cluster.evolve(EXP, out, spec, show_progress=False, echo=lambda s: None)
    thread.join()
    assert killed, "no worker was killed mid-unit"
    arena, a, b = killed["unit"]
    for k in range(a, b):
        with h5py.File(out / f"arena{arena:g}/run{k}.h5", "r") as f:
            starts = [int(plain(s).split('"first_generation": ')[1].split(",")[0])
                      for s in f["provenance"][()]]  # fmt: skip
        assert len(starts) == 2 and starts[0] == 0 and 1 <= starts[1] < 4, starts
    assert_same_experiment(out, reference)


def test_an_experiment_left_part_done_resumes_on_a_cluster(tmp_path, reference, address):
    """What workers that all died leave (some generations of every run) `--resume` finishes on
    a cluster, equal to the uninterrupted run; resuming a finished one changes nothing."""
    out = tmp_path / "exp"
    run_evolution(EXP.with_overrides(generations=2), out, show_progress=False)
    spec = cluster.ClusterSpec(scheduler=address)
    cluster.evolve(EXP, out, spec, resume=True, show_progress=False, echo=lambda s: None)
    assert_same_experiment(out, reference)


def test_retests_on_a_cluster_equal_local_ones(tmp_path, reference, address):
    import shutil

    out = tmp_path / "exp"
    shutil.copytree(reference, out)
    for name in ("crossval.h5", "scalability.h5", "behaviour.h5"):
        (out / name).unlink(missing_ok=True)
    spec = cluster.ClusterSpec(scheduler=address)
    quiet = lambda s: None  # noqa: E731
    for kind in ("crossval", "scalability", "behaviour"):
        rc = RetestConfig.load(kind, repetitions=2, sizes=(14,))  # the kernels evolution built
        here, there = tmp_path / f"{kind}-here.h5", tmp_path / f"{kind}-there.h5"
        with cluster.Units(spec, "cpu") as units:
            if kind == "behaviour":
                from taichi_swarm.study.behaviour import record_behaviour

                record_behaviour(out, rc, out=here, echo=quiet)
                record_behaviour(out, rc, out=there, echo=quiet, units=units)
            else:
                run_retest(kind, out, rc, out=here, echo=quiet)
                run_retest(kind, out, rc, out=there, echo=quiet, units=units)
        assert units.backend["arch"] == "x64"
        seen = []
        with h5py.File(here, "r") as f, h5py.File(there, "r") as g:

            def visit(name, obj, g=g, seen=seen):
                if isinstance(obj, h5py.Dataset):
                    seen.append(name)
                    assert np.array_equal(obj[()], g[name][()], equal_nan=obj.dtype.kind == "f")

            f.visititems(visit)
            assert sorted(f.attrs["sources_json"]) == sorted(g.attrs["sources_json"])
        assert any("fitness" in s for s in seen), seen


PLUGINS = Path(__file__).resolve().parents[2] / "examples" / "plugins"
TASK_TOML = """
name = "plugin_task"
[sim.task]
field = 1.0
"my_tasks:spread" = 0.5
"""


def test_a_plugin_task_runs_on_the_workers_as_it_does_locally(tmp_path):
    """The workers import a plug-in term by its name, as the driver does (docs/cluster.md:
    `local:N` workers inherit the driver's PYTHONPATH): the files equal a local run's bit for
    bit, and record the plug-in's source hash."""
    config = tmp_path / "task.toml"
    config.write_text(TASK_TOML)
    path = [str(PLUGINS), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    outs = {}
    for where, extra in (("local", ()), ("cluster", ("--cluster", "local:2"))):
        outs[where] = tmp_path / where
        proc = subprocess.run(
            [sys.executable, "-m", "taichi_swarm.cli", "evolve", "--config", str(config),
             *FLAGS, "--out", str(outs[where]), "--quiet", *extra],
            capture_output=True, text=True, timeout=180, env=env,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert_same_experiment(outs["cluster"], outs["local"])
    with h5py.File(outs["cluster"] / RUN_FILES[0], "r") as f:
        assert '"spec": "my_tasks:spread"' in f.attrs["plugins_json"]


def evolve_on(scheduler: str, out: Path) -> tuple[subprocess.CompletedProcess, float]:
    """`evolve` of the tiny experiment into out with --scheduler: the process, its seconds."""
    t = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", "evolve", *FLAGS, "--out", str(out),
         "--scheduler", scheduler, "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return proc, time.monotonic() - t


def test_wrong_scheduler_fails_fast_with_one_line_and_writes_nothing(tmp_path):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "exp"
    proc, seconds = evolve_on(f"tcp://127.0.0.1:{port}", out)
    assert seconds < 30
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    want = f"error: --scheduler: no Dask scheduler answers at tcp://127.0.0.1:{port} within 10 s"
    assert len(lines) == 1 and lines[0].startswith(want), lines
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_server_that_is_not_dask_fails_fast_with_one_line_and_keeps_no_lock(tmp_path):
    """A web server as --scheduler: distributed's handshake waited for ever (200 s and more,
    experiment.lock held); now one line within the timeout, and nothing left behind."""
    import http.server

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    out = tmp_path / "exp"
    try:
        proc, seconds = evolve_on(f"tcp://127.0.0.1:{server.server_port}", out)
    finally:
        server.shutdown()
        server.server_close()
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert lines[0] == (f"error: --scheduler: no Dask scheduler answers at tcp://127.0.0.1:"
                        f"{server.server_port} within 10 s (what answers there is something that "
                        "accepts connections but sends no Dask handshake, not a Dask scheduler); "
                        "check the address, or start one (docs/cluster.md)")  # fmt: skip
    assert seconds < 30, seconds
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_unit_of_another_driver_writes_nothing(tmp_path):
    """A unit whose token is not the one the experiment's lock names now (its driver died, or
    another took over) stops before writing anything."""
    out = tmp_path / "exp"
    with experiment_lock(out, "evolve"):
        prepare_directory(EXP, out)
        before = sorted(p.name for p in out.rglob("*"))
        with pytest.raises(cluster.Superseded, match="not by the driver"):
            cluster.evolve_unit(EXP, str(out), 10.0, 0, 2, token="a dead driver's")
        assert sorted(p.name for p in out.rglob("*")) == before


def test_unit_locks_keep_a_second_copy_of_a_unit_waiting(tmp_path):
    """A second copy of a unit (one Dask took for lost) waits while the first holds its runs'
    locks, and stops when its driver no longer owns the experiment; the lock files go."""
    paths = [tmp_path / "arena10" / "run0.h5", tmp_path / "arena10" / "run1.h5"]
    got, stop = [], threading.Event()

    def guard():
        if stop.is_set():
            raise cluster.Superseded("superseded")

    def second_copy():
        try:
            with cluster.unit_locks(paths, guard, poll=0.01):
                got.append("locked")
        except cluster.Superseded:
            got.append("superseded")

    with cluster.unit_locks(paths[1:], guard):
        thread = threading.Thread(target=second_copy)
        thread.start()
        time.sleep(0.3)
        assert got == [] and thread.is_alive()
        stop.set()
        thread.join(10)
    assert got == ["superseded"]
    stop.clear()
    second_copy()
    assert got == ["superseded", "locked"]
    assert not list(tmp_path.rglob("*.lock"))


def test_split_follows_the_worker_count():
    assert cluster.split(EXP, 1) == [(10.0, 0, 3), (30.0, 0, 3)]
    assert cluster.split(EXP, 4) == [(10.0, 0, 2), (10.0, 2, 3), (30.0, 0, 2), (30.0, 2, 3)]
    assert len(cluster.split(EXP, 100)) == 6  # at most one run per unit


def test_cluster_flags_and_table():
    spec = cluster.ClusterSpec.parse("local:3", None, {"retries": 1})
    assert (spec.local, spec.retries) == (3, 1)
    assert cluster.ClusterSpec.parse(None, None, {"scheduler": "tcp://h:8786"}).scheduler
    assert cluster.ClusterSpec.parse(None, None, None) is None
    with pytest.raises(ValueError, match="expected local:N"):
        cluster.ClusterSpec.parse("local:x")
    with pytest.raises(ValueError, match="unknown key"):
        cluster.ClusterSpec.parse(None, None, {"workers": 3})


def test_local_starts_at_most_one_worker_per_core_and_unit(monkeypatch):
    """local:64 on 2 cores started 64 workers for 2 units without a word (122 s against 26 s
    for local:2): now at most one per usable core and work unit, and one line saying so."""
    monkeypatch.setattr(cluster, "usable_cores", lambda: 2)
    spec = cluster.ClusterSpec.parse("local:64")
    assert spec.local_workers(units=6) == (
        2,
        (
            "--cluster: local:64 on 2 usable cores: starting 2 worker processes (one per core and "
            "unit; more would only add start-up time, and the results do not depend on it)"
        ),
    )
    n, note = spec.local_workers(units=1)
    assert n == 1 and note.startswith("--cluster: local:64 on 2 usable cores for 1 work unit: "
                                      "starting 1 worker process (")  # fmt: skip
    assert cluster.ClusterSpec(local=2).local_workers(units=6) == (2, None)
    assert spec.describe(units=6) == "a local cluster of 2 worker processes"
    started = {}

    class FakeCluster:  # what Units asks distributed for, without starting processes
        def __init__(self, n_workers, **kw):
            started["n_workers"] = n_workers
            raise RuntimeError("stop here")

    monkeypatch.setattr(distributed, "LocalCluster", FakeCluster)
    with pytest.warns(UserWarning, match="local:64 on 2 usable cores: starting 2 worker"):
        with pytest.raises(RuntimeError, match="stop here"):
            cluster.Units(spec, "cpu", units=4).__enter__()
    assert started == {"n_workers": 2}


def test_the_slurm_example_makes_its_job_script():
    """runs/paper-slurm.toml's [cluster.slurm]: the job script SLURMCluster would submit (here
    none is: jobs = 0); the experiment itself is runs/paper.toml's."""
    pytest.importorskip("dask_jobqueue")
    toml = Path(__file__).resolve().parents[2] / "runs" / "paper-slurm.toml"
    assert ExperimentConfig.from_toml(toml) == ExperimentConfig.from_toml(toml.with_name(
        "paper.toml"))  # fmt: skip
    table = load_toml(toml)["cluster"]
    table["slurm"].update(jobs=0, scheduler_options={"dashboard_address": None})
    with cluster.Units(cluster.ClusterSpec.parse(None, None, table), "cpu") as units:
        script = units.client.cluster.job_script()
        assert (units.workers, units.cpu_threads) == (0, 1)
    for line in ("#SBATCH --cpus-per-task=32", "#SBATCH -t 02:00:00", "#SBATCH -p compute",
                 "source $HOME/taichi_swarm/.venv/bin/activate", "--nthreads 1", "--nworkers 32",
                 "--lifetime 110m --lifetime-stagger 5m"):  # fmt: skip
        assert line in script, line


def test_without_dask_the_flag_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(RuntimeError, match=r"pip install taichi-swarm\[dask\]"):
        cluster.Units(cluster.ClusterSpec(local=1), "cpu").__enter__()
