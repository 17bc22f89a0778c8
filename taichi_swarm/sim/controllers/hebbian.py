"""The Hebbian controller of the authors' follow-up (docs/controllers.md "hebbian";
docs/controllers.md):
a 9 -> 9 -> 9 -> 2 network, tanh at every layer, no biases, whose 180 weights each robot
adapts on its own, every control period, after acting:

    x1 = tanh(W1 s), x2 = tanh(W2 x1), o = tanh(W3 x2);  v = speed o0 (may be negative),
    omega = turn o1;  then for every synapse w (pre-synaptic activity u, post-synaptic y):
    w += eta (A u y + B u + C y + D).

Synapses in the order W1, W2, W3, each row-major (post-synaptic unit major). Genes: the rule's
coefficients [A (180) | B (180) | C (180) | D (180)] = 720; fixed array: the starting weights
(180,), N(0, init_sigma^2), shared by every robot of the swarm and every repetition of a
candidate (`sim.seeds.start_weights` draws them from the candidate's key). Each robot's
plastic weights are its state (180 float32 in state[s, i]). tanh is 2 sigmoid(2 x) - 1
(`fastmath`).

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

import numpy as np
import taichi as ti

from ...config import HEBBIAN_SYNAPSES, N_HIDDEN, N_INPUTS, N_OUTPUTS, SimConfig, hebbian_options
from ..fastmath import tanh_many
from .base import Controller

# (first synapse, pre-synaptic size, post-synaptic size) of W1, W2, W3
LAYERS = ((0, N_INPUTS, N_HIDDEN), (N_HIDDEN * N_INPUTS, N_HIDDEN, N_HIDDEN),
          (N_HIDDEN * N_INPUTS + N_HIDDEN * N_HIDDEN, N_HIDDEN, N_OUTPUTS))  # fmt: skip
RULE = 4 * HEBBIAN_SYNAPSES  # genes A, B, C, D, then the starting weights in params


@ti.data_oriented
class Hebbian(Controller):
    """`controller = "hebbian"` with [sim.controller_options] eta, init_sigma, speed, turn."""

    name = "hebbian"
    n_state = HEBBIAN_SYNAPSES
    per_robot = True

    def __init__(self, cfg: SimConfig):
        super().__init__(cfg)
        o = hebbian_options(cfg.controller_options)
        self.eta = o["eta"]
        self.speed = o["speed"]
        self.turn = o["turn"]

    def initial_state(self, params, ctrl):
        S = params.shape[0]
        start = params[:, :, RULE : RULE + HEBBIAN_SYNAPSES]  # (S, G, 180)
        return np.ascontiguousarray(start[np.arange(S)[:, None], ctrl], dtype=np.float32)

    @ti.func
    def load(self, s, c, arr: ti.template()):
        """The rule's coefficients (4, 180): rows A, B, C, D, thread-local for the launch."""
        prm = ti.static(arr[0])
        coef = ti.Matrix([[0.0] * HEBBIAN_SYNAPSES] * 4)
        for q, n in ti.static(ti.ndrange(4, HEBBIAN_SYNAPSES)):
            coef[q, n] = prm[s, c, q * HEBBIAN_SYNAPSES + n]
        return coef

    @ti.func
    def act(self, w: ti.template(), xs: ti.template(), j, s, i, arr: ti.template(),
            p: ti.template()):  # fmt: skip
        st = ti.static(arr[1])
        u0 = ti.Vector([0.0] * N_INPUTS)  # a copy: the learning rule reads it again
        for m in ti.static(range(N_INPUTS)):
            u0[m] = xs[m, j]
        u1 = self._forward(st, s, i, LAYERS[0][0], u0, N_INPUTS, N_HIDDEN)
        u2 = self._forward(st, s, i, LAYERS[1][0], u1, N_HIDDEN, N_HIDDEN)
        o = self._forward(st, s, i, LAYERS[2][0], u2, N_HIDDEN, N_OUTPUTS)
        # every layer's new weights before any is stored: 1.14x side by side (LLVM's code
        # reloaded fewer of the addresses it had spilled; docs/results/performance)
        n1 = self._learned(st, s, i, w, LAYERS[0][0], u0, u1, N_INPUTS, N_HIDDEN)
        n2 = self._learned(st, s, i, w, LAYERS[1][0], u1, u2, N_HIDDEN, N_HIDDEN)
        n3 = self._learned(st, s, i, w, LAYERS[2][0], u2, o, N_HIDDEN, N_OUTPUTS)
        self._store(st, s, i, LAYERS[0][0], n1, N_INPUTS * N_HIDDEN)
        self._store(st, s, i, LAYERS[1][0], n2, N_HIDDEN * N_HIDDEN)
        self._store(st, s, i, LAYERS[2][0], n3, N_HIDDEN * N_OUTPUTS)
        return ti.math.vec2(self.speed * o[0], self.turn * o[1])

    @ti.func
    def _forward(self, st: ti.template(), s, i, first: ti.template(), pre, n_pre: ti.template(),
                 n_post: ti.template()):  # fmt: skip
        """One layer: tanh(W pre), W robot i's own weights from synapse `first` (post-major)."""
        acc = ti.Vector([0.0] * n_post)  # the sums, then their tanh side by side
        for k in ti.static(range(n_post)):
            a = 0.0
            for m in ti.static(range(n_pre)):
                a += st[s, i, first + k * n_pre + m] * pre[m]
            acc[k] = a
        return tanh_many(acc, n_post)

    @ti.func
    def _learned(self, st: ti.template(), s, i, c: ti.template(), first: ti.template(), pre,
                 post, n_pre: ti.template(), n_post: ti.template()):  # fmt: skip
        """One layer's weights after w += eta (A u y + B u + C y + D), (n_post * n_pre,)
        post-major from synapse `first`, with the coefficients c (4, 180) of `load` (read in
        place: a Taichi function copies a plain argument); `_store` writes them."""
        new = ti.Vector([0.0] * (n_post * n_pre))
        for k, m in ti.static(ti.ndrange(n_post, n_pre)):
            n = ti.static(first + k * n_pre + m)
            u = pre[m]
            y = post[k]
            a = c[0, n]
            b = c[1, n]
            cc = c[2, n]
            d = c[3, n]
            new[k * n_pre + m] = st[s, i, n] + self.eta * (a * u * y + b * u + cc * y + d)
        return new

    @ti.func
    def _store(self, st: ti.template(), s, i, first: ti.template(), new, size: ti.template()):
        for q in ti.static(range(size)):
            st[s, i, first + q] = new[q]  # robot i's own weights: no atomic

    def reference(self, params, state, obs, cfg):
        params = np.asarray(params, np.float64)
        w = np.array(state, np.float64)  # (S, N, 180), a copy: the new state
        coef = params[:, :RULE].reshape(-1, 4, HEBBIAN_SYNAPSES)
        acts = [np.asarray(obs, np.float64)]
        for first, n_pre, n_post in LAYERS:
            m = w[:, :, first : first + n_pre * n_post].reshape(*w.shape[:2], n_post, n_pre)
            acts.append(np.tanh(np.einsum("snkm,snm->snk", m, acts[-1])))
        for (first, n_pre, n_post), u, y in zip(LAYERS, acts[:-1], acts[1:], strict=True):
            uy = (y[..., :, None] * u[..., None, :]).reshape(*w.shape[:2], -1)
            uu = np.broadcast_to(u[..., None, :], (*w.shape[:2], n_post, n_pre)).reshape(uy.shape)
            yy = np.broadcast_to(y[..., :, None], (*w.shape[:2], n_post, n_pre)).reshape(uy.shape)
            sl = slice(first, first + n_pre * n_post)
            a, b, c, d = (coef[:, q, None, sl] for q in range(4))
            w[:, :, sl] += self.eta * (a * uu * yy + b * uu + c * yy + d)
        o = acts[-1]
        return np.stack([self.speed * o[..., 0], self.turn * o[..., 1]], -1), w
