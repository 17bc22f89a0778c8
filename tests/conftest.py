"""Test set-up: this fixture owns `ti.init` for the whole session.

CPU by default (CI); set TAICHI_SWARM_TEST_ARCH=cuda (or vulkan, metal) to run the suite on a
GPU backend. Tests marked `gpu` run only then.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import taichi_swarm as ts
from taichi_swarm.data import STUDY_CONTROLLERS

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
FIXTURES = Path(__file__).parent / "fixtures"


def pytest_configure(config):
    # the command line in a subprocess imports this checkout's package wherever it runs (a test
    # may run it in a temporary folder; the editable install may point to another checkout)
    root = str(Path(__file__).resolve().parents[1])
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH")) if p)  # fmt: skip
    ts.init(arch=ARCH, fast_math=False)  # the deterministic setting, whatever the default


def pytest_collection_modifyitems(config, items):
    if ARCH != "cpu":
        return
    skip = pytest.mark.skip(reason="GPU test: set TAICHI_SWARM_TEST_ARCH=cuda on a GPU machine")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def arch() -> str:
    return ARCH


@pytest.fixture(scope="session")
def best_controllers() -> dict:
    """The study's three best controllers (taichi_swarm/data/README.md: provenance)."""
    data = json.loads(STUDY_CONTROLLERS.read_text())
    return {
        float(k): (np.array(v["genome"]), np.array(v["W_hidden"]), v["fitness_during_evolution"])
        for k, v in data["controllers"].items()
    }
