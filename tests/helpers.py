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
from taichi_swarm.runlog import plain_value as plain  # noqa: F401  (re-exported for tests)


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`taichi-swarm ARGS` in a fresh process (its own ti.init), output captured as text."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", *args],
        capture_output=True, text=True, timeout=300, cwd=cwd, env=env,
    )  # fmt: skip


def assert_versions(attrs) -> None:
    """The software versions a file's provenance attributes must record."""
    assert attrs["package_version"] == ts.__version__
    assert attrs["python_version"] == platform.python_version()
    assert attrs["taichi_version"] == ".".join(map(str, ti.__version__))
    assert attrs["numpy_version"] == np.__version__
    assert attrs["h5py_version"] == h5py.__version__
    assert attrs["hdf5_version"] == h5py.version.hdf5_version
