"""taichi_swarm: evolve controllers for robot swarms with limited sensing.

The model, its numbers and this interface are specified in SPEC.md (section 10 for the API):

    import taichi_swarm as ts
    ts.init(arch="cpu")
    cfg = ts.SimConfig(arena_size=10.0)
    fitness = ts.evaluate(cfg, genomes, w_hidden, seeds)
"""

from .backend import backend_info, init
from .config import SimConfig
from .evaluate import evaluate
from .simulator import RunOutput, Simulator

__version__ = "0.1.0"
__all__ = [
    "SimConfig", "Simulator", "RunOutput", "evaluate", "init", "backend_info", "__version__",
]  # fmt: skip
