"""The study's data, shipped with the package (taichi_swarm/data/README.md: provenance and
attribution): its logged evolution and its three best controllers, read by `make calibrate`,
`make robustness`, the report's comparison with the study and the tests. Imports nothing of
the package."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

_HERE = files(__package__)

#: every trial's fitness of all 30 runs, genomes and reservoirs of runs 0-19 at 6 generations
STUDY_EVOLUTION = Path(str(_HERE / "study_evolution.h5"))
#: the best controller of each arena (10, 30, 45 m): genome, reservoir, logged fitness
STUDY_CONTROLLERS = Path(str(_HERE / "original_best_controllers.json"))

__all__ = ["STUDY_CONTROLLERS", "STUDY_EVOLUTION"]
