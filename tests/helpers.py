"""Small helpers shared by the test files (the CLI as a subprocess, HDF5 attribute values)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import taichi as ti

import taichi_swarm as ts
from taichi_swarm.study.runlog import plain_value as plain  # noqa: F401  (re-exported for tests)


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`taichi-swarm ARGS` in a fresh process (its own ti.init), output captured as text."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", *args],
        capture_output=True, text=True, timeout=300, cwd=cwd, env=env,
    )  # fmt: skip


def marked_outputs(script: str, args: list, mark: str) -> list[str]:
    """Run `python -c script ARG` for every ARG, concurrently, each a fresh process (its own
    ti.init, on the CPU whatever TAICHI_SWARM_TEST_ARCH says); returns, per ARG, the one
    line of its output that starts with `mark`, less the mark."""
    env = {k: v for k, v in os.environ.items() if k != "TAICHI_SWARM_TEST_ARCH"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, str(a)],
            cwd=Path(__file__).resolve().parents[1],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        for a in args
    ]
    outputs = []
    for a, proc in zip(args, procs, strict=True):
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"argument {a} failed:\n{err[-3000:]}"
        lines = [line for line in out.splitlines() if line.startswith(mark)]
        assert len(lines) == 1, out
        outputs.append(lines[0][len(mark) :])
    return outputs


def assert_versions(attrs) -> None:
    """The software versions a file's provenance attributes must record."""
    assert attrs["package_version"] == ts.__version__
    assert attrs["python_version"] == platform.python_version()
    assert attrs["taichi_version"] == ".".join(map(str, ti.__version__))
    assert attrs["numpy_version"] == np.__version__
    assert attrs["h5py_version"] == h5py.__version__
    assert attrs["hdf5_version"] == h5py.version.hdf5_version
