"""The controller interface (docs/controllers.md): what both rollout kernels call, per robot,
once per control period, and what a user's own controller implements.

A controller is an instance of a `@ti.data_oriented` subclass of `Controller`, passed to the
kernels as a template argument: Taichi compiles one kernel per controller instance, with no
feature flag in the kernel body (`controller_for` keeps one instance per configuration, so a
process compiles each once). Its plain attributes are compile-time constants.

Each swarm s and controller c (a group; 0 when homogeneous) has a flat float32 parameter vector
`params[s, c, :]` of `n_params` values: by default its genes (the layout's blocks, in order)
then its fixed array (the reservoir, the starting weights). Each robot i may hold `n_state`
float32 of its own in `state[s, i, :]` (plastic weights, memory), set by `initial_state` at
`Simulator.set_controllers` and at every reset. `io[s, i, :]` is the external controllers'
buffer (`External`, `Probe`). The three ndarrays reach the controller's functions as one tuple
`arr = (params, state, io)`.

- `load(s, c, arr)` -> the controller's weights as thread-local values (read once per swarm and
  launch by the lanes kernel, which shares them over its lanes);
- `act(w, xs, j, s, i, arr, p)` -> the command (v m/s, omega rad/s) of robot i from its
  inputs xs[m, j], m < 9 (docs/model.md "Sensing"): the lanes kernel and the tiles pass their
  (9, lanes) matrix and the robot's lane, the general kernel a (9, 1) column and j = 0 (a copy
  of the column into a vector would stop the lanes kernel's loop from vectorising: half its
  speed);
  p the model constants (`kernels_common.Params`). A stateful
  controller reads and updates state[s, i] here (its per-period update). The drive model
  (`kernels_common.drive`: the wheels' clip and the preset's mechanisms) follows for every
  controller alike.

`per_robot = True` says that `act` touches ndarrays per robot (state, io): the lanes kernel
and the tiles then call it in a loop over their real robots rather than over SIMD lanes
(padding lanes would index past the arrays). `reference` is the NumPy oracle of `act` for the tests.

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import numpy as np
import taichi as ti

from ...config import ControllerLayout, SimConfig, controller_layout


@ti.data_oriented
class Controller:
    """Base class of every controller: a built-in one or a user's (docs/controllers.md)."""

    name = "controller"
    n_state = 0  # float32 per robot in state[s, i, :]
    per_robot = False  # act touches ndarrays per robot: the lanes kernel loops over robots
    io_width = 0  # float32 per robot in io[s, i, :] that act reads or writes

    def __init__(self, cfg: SimConfig):
        self.options = dict(cfg.controller_options)
        self.genes = cfg.layout.n_genes  # per controller (group)
        self.fixed_shape = cfg.layout.fixed_shape
        self.fixed_size = cfg.layout.fixed_size
        self.n_params = self.genes + self.fixed_size

    @classmethod
    def layout(cls, options: dict) -> ControllerLayout:
        """The genome blocks and fixed array of this controller with `options` (the TOML table
        [sim.controller_options]); raise `config.FieldError("controller_options.<key>", ...)`
        on a bad option. Built-ins are described in `config.controller_layout`."""
        raise NotImplementedError

    # Host side ---------------------------------------------------------------------------
    def pack(self, genes: np.ndarray, fixed: np.ndarray) -> np.ndarray:
        """genes (S, G, genes) and fixed (S, G, fixed_size) float64 -> params (S, G, n_params)
        float32: the genes, then the fixed array, each row-major."""
        return np.concatenate([genes, fixed], axis=-1).astype(np.float32)

    def initial_state(self, params: np.ndarray, ctrl: np.ndarray) -> np.ndarray | None:
        """Each robot's state at a reset (S, N, n_state) float32 from params (S, G, n_params)
        float32 and each robot's controller ctrl (S, N); None without state."""
        return None

    def reference(self, params: np.ndarray, state, obs: np.ndarray, cfg: SimConfig):
        """NumPy oracle of one period of `act` for robots that all run one controller:
        params (S, n_params), state (S, N, n_state) or None, obs (S, N, 9) -> (commands
        (S, N, 2) float64 (v m/s, omega rad/s), the state after the period)."""
        raise NotImplementedError

    # Taichi side (override both) ---------------------------------------------------------
    @ti.func
    def load(self, s, c, arr: ti.template()):
        return c

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        return ti.math.vec2(0.0, 0.0)


@ti.func
def unit_command(a0, a1, p: ti.template()):
    """a in (0, 1)^2 -> the command (v, omega): v = max_speed a0, omega = max_turn (2 a1 - 1),
    the study's mapping, for the reservoirs and the MLP."""
    return ti.math.vec2(p.max_speed * a0, p.max_turn * (2.0 * a1 - 1.0))


def unit_command_np(cfg: SimConfig, a: np.ndarray) -> np.ndarray:
    """`unit_command` in NumPy: a (..., 2) -> (v, omega) (..., 2)."""
    return np.stack([cfg.max_speed * a[..., 0], cfg.max_turn_rate * (2.0 * a[..., 1] - 1.0)], -1)


_CACHE: dict = {}


def controller_for(cfg: SimConfig) -> Controller:
    """The controller instance of a configuration, one per (controller, options) and process,
    so that each compiles once."""
    key = (cfg.controller, cfg.controller_options)
    ctl = _CACHE.get(key)
    if ctl is None:
        from . import BUILT_IN

        cls = BUILT_IN.get(cfg.controller)
        if cls is None:
            from ...config import fail, plugin_class

            cls = plugin_class(cfg.controller)
            if not (isinstance(cls, type) and issubclass(cls, Controller)):
                fail("controller", "a subclass of taichi_swarm.sim.controllers.Controller",
                     cfg.controller)  # fmt: skip
        ctl = _CACHE[key] = cls(cfg)
    return ctl


__all__ = [
    "Controller",
    "controller_for",
    "unit_command",
    "unit_command_np",
    "controller_layout",
]
