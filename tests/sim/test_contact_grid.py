"""Contact friction's test through the neighbour structure (neighbours.contact_test) against a
brute-force NumPy oracle: every robot j != i closer than 2r + collision_margin, over all pairs.

The test is a boolean per robot, so the flags must be equal exactly, whether they came from the
Verlet lists (fresh, reused within their drift limit, remade past it, overflowing MAX_NEAR) or
from the grid query of a larger margin. (No `from __future__ import annotations`: Taichi reads
the kernel's.)
"""

import numpy as np
import pytest
import taichi as ti

from taichi_swarm.sim import neighbours
from taichi_swarm.sim.kernels_common import F32Array2D, I32Array2D, I32Array3D, Vec2Array2D

R = 0.055  # the robots' radius (SimConfig's default)
KEEP = 0.2  # contact_keep of the paper preset (contact_friction 0.8)


@ti.kernel
def contact_kernel(pos: Vec2Array2D, disp: Vec2Array2D, consts: F32Array2D,
                   cell_start: I32Array2D, cell_items: I32Array2D, robot_cell: I32Array2D,
                   near: I32Array3D, ref: Vec2Array2D, fresh: ti.i32):  # fmt: skip
    """neighbours.contact_test for every swarm; consts = [[two_r, reach, reach2, keep]]; fresh:
    invalidate the lists first (as a rollout launch does)."""
    for s in range(pos.shape[0]):
        if fresh:
            neighbours.invalidate(s, ref)
        neighbours.contact_test(s, pos, disp, pos.shape[1], consts[0, 0], consts[0, 1],
                                consts[0, 2], consts[0, 3], cell_start, cell_items, robot_cell,
                                near, ref)  # fmt: skip


class Scratch:
    """The arrays of a Simulator's neighbour grid, for S swarms of N robots."""

    def __init__(self, S: int, N: int, margin: float):
        k2 = neighbours.grid_side(N) ** 2
        self.pos = ti.ndarray(ti.math.vec2, (S, N))
        self.disp = ti.ndarray(ti.math.vec2, (S, N))
        self.cells = (
            ti.ndarray(ti.i32, (S, k2 + 1)), ti.ndarray(ti.i32, (S, N)),
            ti.ndarray(ti.i32, (S, N)), ti.ndarray(ti.i32, (S, N, neighbours.MAX_NEAR + 1)),
            ti.ndarray(ti.math.vec2, (S, N)),
        )  # fmt: skip
        two_r = np.float32(2.0) * np.float32(R)
        self.reach = two_r + np.float32(margin)
        self.reach2 = self.reach * self.reach
        self.consts = ti.ndarray(ti.f32, (1, 4))
        self.consts.from_numpy(np.array([[two_r, self.reach, self.reach2, KEEP]], np.float32))

    def keep(self, pos: np.ndarray, fresh: bool) -> np.ndarray:
        """(S, N) each robot's kept fraction of its forward motion at positions pos (S, N, 2)."""
        self.pos.from_numpy(pos.astype(np.float32))
        contact_kernel(self.pos, self.disp, self.consts, *self.cells, int(fresh))
        d = self.disp.to_numpy()
        assert np.all(d[..., 1] == 0.0)
        return d[..., 0]

    def oracle(self, pos: np.ndarray) -> np.ndarray:
        """The same over all pairs in NumPy, float32 as the kernel rounds: |p_j - p_i|^2."""
        p = pos.astype(np.float32)
        d = p[:, None, :, :] - p[:, :, None, :]  # [s, i, j] = p_j - p_i
        d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
        n = p.shape[1]
        touch = (d2 < self.reach2) & ~np.eye(n, dtype=bool)
        return np.where(touch.any(-1), np.float32(KEEP), np.float32(1.0))

    def ref(self) -> np.ndarray:
        """The positions the Verlet lists were made at."""
        return self.cells[4].to_numpy()


def layout(rng, S: int, n: int, L: float) -> np.ndarray:
    """Dense random robots in an L arena, a pile-up of 40 inside 2 cm (more partners than a list
    holds: those scan all robots), a coincident pair and robots far outside the arena."""
    pos = rng.uniform(0.0, L, (S, n, 2))
    pos[:, :40] = 0.5 * L + rng.uniform(-0.01, 0.01, (S, 40, 2))
    pos[:, 41] = pos[:, 40]
    pos[:, 42:46] = [(-30.0, -40.0), (-30.05, -40.08), (L + 700.0, 3.0), (L + 700.0, 3.11)]
    return pos


@pytest.mark.parametrize("margin", [0.01, 0.0, 0.04, 0.1])
def test_flags_equal_the_brute_force_oracle(margin):
    """A fresh launch, then robots moved by random drifts below and beyond the lists' limit;
    margin 0.01 and 0 use the Verlet lists, 0.04 and 0.1 (2r + SKIN does not cover the reach
    with room) the grid query."""
    S, n, L = 3, 500, 6.0
    rng = np.random.default_rng(int(margin * 1000) + 3)
    sc = Scratch(S, n, margin)
    pos = layout(rng, S, n, L)
    for step in range(6):
        keep = sc.keep(pos, fresh=step == 0)
        want = sc.oracle(pos)
        np.testing.assert_array_equal(keep, want)
        touching = (want < 1).mean()
        assert 0.2 < touching < 0.95  # many contacts, not all
        # drifts of every length up to 0.03 m, in random directions
        a = rng.uniform(-np.pi, np.pi, (S, n))
        r = rng.uniform(0.0, 0.03 if step % 2 else 0.015, (S, n))
        pos = pos + np.stack([r * np.cos(a), r * np.sin(a)], -1)


def test_lists_are_remade_past_the_contact_limit_only():
    """Pairs 2r + SKIN + 0.1 mm apart when the lists are made (not listed) that then approach
    each other: by 0.017 m each (below the limit 0.45 (SKIN - margin) = 0.018 m) they stay out of
    reach and the lists stay; by 0.022 m each (below collision_pass's 0.45 SKIN = 0.0225 m,
    beyond the contact limit) they touch, which only remade lists can see."""
    S, n, gap = 1, 60, 0.5
    sc = Scratch(S, n, 0.01)
    start = np.float32(2 * R + neighbours.SKIN + 1e-4)
    pos = np.zeros((S, n, 2))
    pos[0, 0::2, 0] = gap * np.arange(n // 2)
    pos[0, 1::2, 0] = gap * np.arange(n // 2)
    pos[0, 1::2, 1] = start
    keep = sc.keep(pos, fresh=True)
    np.testing.assert_array_equal(keep, 1.0)
    made = sc.ref()
    for drift, touch in ((0.017, False), (0.022, True)):
        moved = pos.copy()
        moved[0, 0::2, 1] += drift
        moved[0, 1::2, 1] -= drift
        keep = sc.keep(moved, fresh=False)
        np.testing.assert_array_equal(keep, sc.oracle(moved))
        np.testing.assert_array_equal(keep, np.float32(KEEP) if touch else 1.0)
        if touch:  # remade at the new positions
            np.testing.assert_array_equal(sc.ref(), moved.astype(np.float32))
        else:  # kept: made at the first positions
            np.testing.assert_array_equal(sc.ref(), made)


def test_a_crowded_robot_scans_all_robots():
    """Robots with more partners within 2r + SKIN than a list holds (40 on a ring 0.14 m away,
    out of reach) and one partner in reach (0.1 m): the lists keep only MAX_NEAR partners, so
    the test must scan all robots for them, as collision_pass does, or it may miss the one."""
    n_ring, clusters = 40, 12
    rng = np.random.default_rng(11)
    pos = []
    for c in range(clusters):
        centre = np.array([5.0 * c, 0.0]) + rng.uniform(0.0, 0.2, 2)
        a = np.linspace(0.0, 2 * np.pi, n_ring, endpoint=False) + rng.uniform(0, 1)
        ring = centre + 0.14 * np.stack([np.cos(a), np.sin(a)], -1)
        b = rng.uniform(0, 2 * np.pi)
        close = centre + 0.1 * np.array([np.cos(b), np.sin(b)])
        pos += [centre, *ring, close]
    pos = np.array(pos)[None]
    sc = Scratch(1, pos.shape[1], 0.01)
    keep = sc.keep(pos, fresh=True)
    want = sc.oracle(pos)
    np.testing.assert_array_equal(keep, want)
    assert np.all(want[0, :: n_ring + 2] == np.float32(KEEP))  # every centre touches its one
    near = sc.cells[3].to_numpy()
    assert np.all(near[0, :: n_ring + 2, 0] > neighbours.MAX_NEAR)  # overflowing lists
