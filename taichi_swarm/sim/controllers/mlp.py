"""A multilayer perceptron controller (docs/controllers.md): inputs (9) -> hidden layers of
any width (`config.mlp_options`: 0 to MLP_MAX_LAYERS layers of 1 to MLP_MAX_WIDTH units, one
activation for all, with or without biases) -> 2 outputs through the sigmoid -> the study's
command mapping. Every weight is a gene (blocks w0, b0, w1, ... of `config.controller_layout`);
there is no fixed array. tanh is 2 sigmoid(2 x) - 1 (`fastmath`, no libm call, so the lanes
kernel's loops still vectorise).

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import numpy as np
import taichi as ti

from ...config import MLP_ACTIVATIONS, N_INPUTS, N_OUTPUTS, SimConfig, mlp_options
from ..fastmath import sigmoid_many, softplus_many, tanh_many
from .base import Controller, unit_command, unit_command_np

TANH, SOFTPLUS, RELU, SIGMOID = range(4)  # MLP_ACTIVATIONS' order


@ti.func
def activate_many(u, n: ti.template(), kind: ti.template()):
    """The activation of the n hidden units u by its index in MLP_ACTIVATIONS, chosen at compile
    time (an int: Taichi turns a string comparison in its scope into something else), step by
    step over all n units (`fastmath`'s _many forms: each unit's bits as alone, without waiting
    on one unit's chain after another's)."""
    out = ti.Vector([0.0] * n)
    if ti.static(kind == TANH):
        out = tanh_many(u, n)
    elif ti.static(kind == SOFTPLUS):
        out = softplus_many(u, n)
    elif ti.static(kind == RELU):
        for q in ti.static(range(n)):
            out[q] = ti.max(u[q], 0.0)
    else:
        out = sigmoid_many(u, n)
    return out


def activate_np(z: np.ndarray, kind: str) -> np.ndarray:
    if kind == "tanh":
        return np.tanh(z)
    if kind == "softplus":
        return np.logaddexp(0.0, z)
    if kind == "relu":
        return np.maximum(z, 0.0)
    return np.exp(-np.logaddexp(0.0, -z))


@ti.data_oriented
class MLP(Controller):
    """`controller = "mlp"` with [sim.controller_options] hidden, activation, bias."""

    name = "mlp"

    def __init__(self, cfg: SimConfig):
        super().__init__(cfg)
        o = mlp_options(cfg.controller_options)
        self.sizes = (N_INPUTS, *o["hidden"], N_OUTPUTS)
        self.activation = o["activation"]
        self.kind = MLP_ACTIVATIONS.index(self.activation)
        self.bias = o["bias"]
        offsets, at = [], 0  # (weights, biases) offset of each layer in params
        for k in range(len(self.sizes) - 1):
            n_in, n_out = self.sizes[k], self.sizes[k + 1]
            offsets.append((at, at + n_out * n_in))
            at += n_out * n_in + (n_out if self.bias else 0)
        self.offsets = tuple(offsets)
        self.n_layers = len(offsets)
        self.width = max(self.sizes)  # one vector type for every layer's activity

    @ti.func
    def load(self, s, c, arr: ti.template()):
        return c  # the weights are read where they are used (any size compiles the same)

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        prm = ti.static(arr[0])
        h = ti.Vector([0.0] * self.width)  # one vector type for every layer's activity
        for m in ti.static(range(N_INPUTS)):
            h[m] = xs[m, j]
        for k in ti.static(range(self.n_layers)):
            n_in = ti.static(self.sizes[k])
            w_at = ti.static(self.offsets[k][0])
            b_at = ti.static(self.offsets[k][1])
            n_out = ti.static(self.sizes[k + 1])
            acc = ti.Vector([0.0] * n_out)  # the layer's sums, then its activations side by side
            for j in ti.static(range(n_out)):
                a = 0.0
                if ti.static(self.bias):
                    a = prm[s, w, b_at + j]
                for m in ti.static(range(n_in)):
                    a += prm[s, w, w_at + j * n_in + m] * h[m]
                acc[j] = a
            if ti.static(k < self.n_layers - 1):
                acc = activate_many(acc, n_out, self.kind)
            # element-wise (`h = acc` kept the old h); the next layer reads only these n_out
            for m in ti.static(range(n_out)):
                h[m] = acc[m]
        out = sigmoid_many(h, N_OUTPUTS)
        return unit_command(out[0], out[1], p)

    def reference(self, params, state, obs, cfg):
        params = np.asarray(params, np.float64)
        h = np.asarray(obs, np.float64)
        for k, (w_at, b_at) in enumerate(self.offsets):
            n_in, n_out = self.sizes[k], self.sizes[k + 1]
            w = params[:, w_at : w_at + n_out * n_in].reshape(-1, n_out, n_in)
            z = h @ w.swapaxes(1, 2)
            if self.bias:
                z = z + params[:, None, b_at : b_at + n_out]
            h = activate_np(z, self.activation) if k < self.n_layers - 1 else z
        return unit_command_np(cfg, np.exp(-np.logaddexp(0.0, -h))), state
