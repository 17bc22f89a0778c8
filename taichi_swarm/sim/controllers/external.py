"""Commands from outside the kernels (docs/controllers.md "External actions"): `External`
reads each robot's command (v m/s, omega rad/s) from io[s, i, 0:2] (`Simulator.step`);
`Probe` runs another controller and writes each robot's inputs to io[s, i, 0:9] and the
command to io[s, i, 9:11] (`Simulator.observe` and `actions`, on the kernel that `run` uses).

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import taichi as ti

from ...config import N_INPUTS
from .base import Controller


@ti.data_oriented
class External(Controller):
    """The commands of io[s, i, 0:2], one per robot and period."""

    name = "external"
    per_robot = True
    io_width = 2

    def __init__(self):
        self.n_params = 0

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        io = ti.static(arr[2])
        return ti.math.vec2(io[s, i, 0], io[s, i, 1])


@ti.data_oriented
class Probe(Controller):
    """`inner`'s commands, with each robot's inputs and command written to io."""

    name = "probe"
    per_robot = True
    io_width = N_INPUTS + 2

    def __init__(self, inner: Controller):
        self.inner = inner
        self.n_state = inner.n_state
        self.n_params = inner.n_params

    @ti.func
    def load(self, s, c, arr: ti.template()):
        return self.inner.load(s, c, arr)

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        io = ti.static(arr[2])
        for m in ti.static(range(N_INPUTS)):
            io[s, i, m] = xs[m, j]
        cmd = self.inner.act(w, xs, j, s, i, arr, p)
        io[s, i, N_INPUTS] = cmd[0]
        io[s, i, N_INPUTS + 1] = cmd[1]
        return cmd


_EXTERNAL = External()
_PROBES: dict[int, Probe] = {}


def external() -> External:
    """The one External instance (one compile per kernel variant and process)."""
    return _EXTERNAL


def probe(inner: Controller) -> Probe:
    """The Probe of `inner` (one per controller instance, kept with it)."""
    out = _PROBES.get(id(inner))
    if out is None or out.inner is not inner:
        out = _PROBES[id(inner)] = Probe(inner)
    return out
