"""taichi_swarm: evolve controllers for robot swarms with limited sensing (see SPEC.md)."""

from .config import SimConfig

__version__ = "0.1.0"
__all__ = ["SimConfig", "__version__"]
