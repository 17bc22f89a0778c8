"""Controllers (docs/controllers.md): the interface `base.Controller` that both rollout
kernels call, and the built-in controllers by their `SimConfig.controller` name."""

from .base import Controller, controller_for, unit_command, unit_command_np
from .external import External, Probe, external, probe
from .hebbian import Hebbian
from .mlp import MLP
from .reservoir import Reservoir

BUILT_IN = {"original": Reservoir, "paper": Reservoir, "mlp": MLP, "hebbian": Hebbian}

__all__ = ["Controller", "controller_for", "unit_command", "unit_command_np",
           "External", "Probe", "external", "probe", "Hebbian", "MLP", "Reservoir",
           "BUILT_IN"]  # fmt: skip
