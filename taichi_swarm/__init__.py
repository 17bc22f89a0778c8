"""taichi_swarm: evolve controllers for robot swarms with limited sensing.

The model, its numbers and this interface are described in docs/model.md (docs/api.md for the API):

    import taichi_swarm as ts
    ts.init(arch="cpu")
    cfg = ts.SimConfig(arena_size=10.0)
    fitness = ts.evaluate(cfg, genomes, w_hidden, seeds)
"""

from . import _startup

_startup.install()  # a signal while the command line still imports: one line (_startup.py)

from .backend import backend_info, init, shutdown  # noqa: E402
from .config import SimConfig  # noqa: E402
from .envs import install_registration  # noqa: E402

install_registration()  # "taichi_swarm/FieldClimb-v0" for gymnasium.make(_vec), once it loads

# The simulator imports Taichi (a second of start-up and a banner): load it on first use, so
# that `taichi-swarm --help`, config checks and the analysis start fast.
_LAZY = {"Simulator": "sim.simulator", "RunOutput": "sim.simulator", "evaluate": "sim.evaluate"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__version__ = "0.1.0"
__all__ = [
    "SimConfig", "Simulator", "RunOutput", "evaluate", "init", "backend_info", "shutdown",
    "__version__",
]  # fmt: skip
