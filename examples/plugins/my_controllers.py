"""An own controller for taichi_swarm, outside the package (docs/controllers.md).

`Linear`: each robot's command is a linear read-out of its 9 inputs, squashed,
    v = max_speed * sigmoid(a . x + a0),  omega = max_turn * tanh(b . x + b0),
with 20 evolved genes (blocks "a" (9,), "a0" (1,), "b" (9,), "b0" (1,)). Use it with

    [sim]
    controller = "my_controllers:Linear"

with this folder on PYTHONPATH (on every cluster worker too). No `from __future__ import
annotations` here: Taichi reads the annotations.
"""

import numpy as np
import taichi as ti

from taichi_swarm.config import ControllerLayout, FieldError, GeneBlock
from taichi_swarm.sim.controllers import Controller
from taichi_swarm.sim.fastmath import sigmoid


@ti.data_oriented
class Linear(Controller):
    name = "linear"

    @classmethod
    def layout(cls, options):
        if options:  # it takes no [sim.controller_options]
            raise FieldError(f"controller_options.{sorted(options)[0]}", "no options accepted")
        return ControllerLayout((GeneBlock("a", (9,)), GeneBlock("a0", (1,)),
                                 GeneBlock("b", (9,)), GeneBlock("b0", (1,))))  # fmt: skip

    @ti.func
    def load(self, s, c, arr: ti.template()):
        prm = ti.static(arr[0])  # params[s, c, :]: the genes in block order
        w = ti.Vector([0.0] * 20)
        for k in ti.static(range(20)):
            w[k] = prm[s, c, k]
        return w

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        za = w[9]
        zb = w[19]
        for m in ti.static(range(9)):
            za += w[m] * xs[m, j]
            zb += w[10 + m] * xs[m, j]
        tanh_zb = 2.0 * sigmoid(2.0 * zb) - 1.0
        return ti.math.vec2(p.max_speed * sigmoid(za), p.max_turn * tanh_zb)

    def reference(self, params, state, obs, cfg):
        g = np.asarray(params, np.float64)
        za = obs @ g[:, :9, None] + g[:, None, 9:10]
        zb = obs @ g[:, 10:19, None] + g[:, None, 19:20]
        v = cfg.max_speed / (1.0 + np.exp(-za[..., 0]))
        return np.stack([v, cfg.max_turn_rate * np.tanh(zb[..., 0])], -1), state
