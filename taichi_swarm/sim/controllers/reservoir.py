"""The study's reservoir controllers (docs/model.md "Controller"): "original", inputs -> fixed
reservoir layer (9) -> softplus -> evolved W_out -> sigmoid; "paper", two fixed softplus
layers and (tanh(o) + 1) / 2, computed as sigmoid(2 o), the same function without a libm call.
Genes: W_out (2, 9) row-major; fixed array: the run's reservoir (9, 9) or (2, 9, 9).

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import numpy as np
import taichi as ti

from ...config import N_HIDDEN, N_INPUTS, N_OUTPUTS, SimConfig
from ..fastmath import sigmoid_many, softplus_many
from .base import Controller, unit_command, unit_command_np

mat9 = ti.types.matrix(N_HIDDEN, N_INPUTS, ti.f32)
mat29 = ti.types.matrix(N_OUTPUTS, N_HIDDEN, ti.f32)
W_OUT = N_OUTPUTS * N_HIDDEN  # genes: W_out first in params
LAYER = N_HIDDEN * N_INPUTS


@ti.data_oriented
class Reservoir(Controller):
    """`controller = "original"` (one reservoir layer) or `"paper"` (two)."""

    def __init__(self, cfg: SimConfig):
        super().__init__(cfg)
        self.name = cfg.controller
        self.layers = 1 if cfg.controller == "original" else 2

    @ti.func
    def load(self, s, c, arr: ti.template()):
        prm = ti.static(arr[0])
        w1 = mat9(0.0)
        w2 = mat9(0.0)
        wo = mat29(0.0)
        for o, k in ti.static(ti.ndrange(N_OUTPUTS, N_HIDDEN)):
            wo[o, k] = prm[s, c, o * N_HIDDEN + k]
        for k, m in ti.static(ti.ndrange(N_HIDDEN, N_INPUTS)):
            w1[k, m] = prm[s, c, W_OUT + k * N_INPUTS + m]
        if ti.static(self.layers == 2):
            for k, m in ti.static(ti.ndrange(N_HIDDEN, N_INPUTS)):
                w2[k, m] = prm[s, c, W_OUT + LAYER + k * N_INPUTS + m]
        return w1, w2, wo

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        # w = (w1, w2, wo), read in place: unpacking it would copy 180 weights per robot
        # the nine units' sums, then their softplus step by step side by side (`fastmath`'s
        # _many forms: the same bits, without waiting on one chain after another)
        acc = ti.Vector([0.0] * N_HIDDEN)
        for k in ti.static(range(N_HIDDEN)):
            a = 0.0
            for m in ti.static(range(N_INPUTS)):
                a += w[0][k, m] * xs[m, j]
            acc[k] = a
        h = softplus_many(acc, N_HIDDEN)
        if ti.static(self.layers == 2):
            h = softplus_many(w[1] @ h, N_HIDDEN)
        o = w[2] @ h
        if ti.static(self.layers == 2):
            o *= 2.0  # (tanh(o) + 1) / 2 is sigmoid(2 o) exactly, without a libm call
        out = sigmoid_many(o, N_OUTPUTS)
        return unit_command(out[0], out[1], p)

    def reference(self, params, state, obs, cfg):
        S = obs.shape[0]
        params = np.asarray(params, np.float64)
        w_out_t = params[:, :W_OUT].reshape(S, N_OUTPUTS, N_HIDDEN).swapaxes(1, 2)
        res = params[:, W_OUT:].reshape(S, self.layers, N_HIDDEN, N_INPUTS)
        h = np.logaddexp(0.0, obs @ res[:, 0].swapaxes(-1, -2))
        if self.layers == 2:
            h = np.logaddexp(0.0, h @ res[:, 1].swapaxes(-1, -2))
            a = (np.tanh(h @ w_out_t) + 1.0) / 2.0
        else:
            a = np.exp(-np.logaddexp(0.0, -(h @ w_out_t)))
        return unit_command_np(cfg, a), state
