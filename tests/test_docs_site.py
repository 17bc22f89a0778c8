"""The documentation site (mkdocs.yml, `make docs`): it builds with warnings as errors, so a
broken link, a page missing from the nav or a docstring mkdocstrings cannot render fails here."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("mkdocs", path=str(Path(sys.executable).parent)) is None,
                    reason="mkdocs is in the dev extra")  # fmt: skip
def test_the_site_builds_strictly(tmp_path):
    mkdocs = str(Path(sys.executable).parent / "mkdocs")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    argv = [mkdocs, "build", "--strict", "--site-dir", str(tmp_path / "site")]
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in ("Simulator", "FieldClimbVectorEnv", "ExperimentConfig", "PluginConfig"):
        assert name in api
    assert (tmp_path / "site" / "config" / "index.html").exists()
