"""Small helpers shared by the test files (the CLI as a subprocess, HDF5 attribute values)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from taichi_swarm.runlog import plain_value as plain  # noqa: F401  (re-exported for tests)


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`taichi-swarm ARGS` in a fresh process (its own ti.init), output captured as text."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "taichi_swarm.cli", *args],
        capture_output=True, text=True, timeout=300, cwd=cwd, env=env,
    )  # fmt: skip
