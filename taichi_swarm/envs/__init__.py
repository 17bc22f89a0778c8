"""Environments for RL and EA users (docs/envs.md): the swarm as a Gymnasium vector environment,
a single-swarm Gymnasium environment and a PettingZoo parallel environment, on `Simulator.step`.

    import gymnasium, taichi_swarm
    envs = gymnasium.make_vec("taichi_swarm/FieldClimb-v0", num_envs=64, n_robots=14)

`import taichi_swarm` registers the id (Gymnasium 1.x loads no entry-point plug-ins) without
importing Gymnasium: a hook registers it the moment Gymnasium is imported, so the command line and
scripts that never use Gymnasium do not pay its import. Builds on `sim` and `config`.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

ENV_ID = "taichi_swarm/FieldClimb-v0"


def register() -> None:
    """Register ENV_ID with Gymnasium (idempotent)."""
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="taichi_swarm.envs.single:FieldClimbEnv",
        vector_entry_point="taichi_swarm.envs.vector:FieldClimbVectorEnv",
    )


class _RegisterOnImport(importlib.abc.MetaPathFinder):
    """Finds nothing itself: when `gymnasium` is imported, wraps its loader so that `register`
    runs once the package has executed, then leaves `sys.meta_path`. A mere
    `importlib.util.find_spec("gymnasium")` (which executes nothing) leaves it in place."""

    def __init__(self) -> None:
        self._searching = False

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium" or self._searching:
            return None
        self._searching = True  # the search below asks every finder again, this one included
        try:
            spec = importlib.util.find_spec(name)
        finally:
            self._searching = False
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module):
            exec_module(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            register()

        spec.loader.exec_module = exec_and_register
        return spec


def install_registration() -> None:
    """Register now if Gymnasium is already imported, else when it is (`_RegisterOnImport`)."""
    if "gymnasium" in sys.modules:
        register()
    elif importlib.util.find_spec("gymnasium") is not None and not any(
        isinstance(f, _RegisterOnImport) for f in sys.meta_path
    ):
        sys.meta_path.insert(0, _RegisterOnImport())


def parallel_env(**settings):
    """The PettingZoo parallel environment of one swarm (`parallel.FieldClimbParallelEnv`)."""
    from .parallel import FieldClimbParallelEnv

    return FieldClimbParallelEnv(**settings)


__all__ = ["ENV_ID", "install_registration", "parallel_env", "register"]
