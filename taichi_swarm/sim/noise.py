"""The counter-based noise stream of the model (SPEC.md section 6: no Taichi random generator
in anything that affects results): a pure function of (spawn seed, robot, step, channel), the
same on every backend and thread count, in Taichi (`normal`) and in NumPy (`normal_np`, for the
reference and the tests).

Each draw hashes its key with `lowbias32` (C. Wellons' 32-bit integer hash, a bijection with
full avalanche) chained over the key's words in the order seed low, seed high, robot (the
robot's `stream`, computed once), step, channel word; two hashes give four 16-bit uniforms,
and their Irwin-Hall sum, centred and scaled to unit variance, is the normal deviate: exact mean and
variance, tails cut at +-2 sqrt(3) = 3.46 sigma, and integer arithmetic only, so the robot
loops of the lanes kernel still vectorise (no libm call).

Channels: 0 heading noise (per substep; steps count substeps since `Simulator.reset`), 8 the
adaptive controller's choice (`bits24`; steps count its re-draws since reset).
"""

import math

import numpy as np
import taichi as ti

CHANNEL_HEADING = 0
CHANNEL_ADAPTIVE = 8  # apart from the low channels, which other mechanisms take
_M1, _M2 = 0x7FEB352D, 0x846CA68B
_SCALE = 1.0 / 65536.0
_SQRT3 = math.sqrt(3.0)


def split_seed(seeds) -> np.ndarray:
    """uint64 spawn seeds (S,) -> (S, 2) uint32 words (low, high), the stream keys."""
    s = np.asarray(seeds, dtype=np.uint64)
    return np.stack([s & np.uint64(0xFFFFFFFF), s >> np.uint64(32)], axis=-1).astype(np.uint32)


@ti.func
def lowbias32(x):
    x ^= x >> ti.u32(16)
    x *= ti.u32(_M1)
    x ^= x >> ti.u32(15)
    x *= ti.u32(_M2)
    x ^= x >> ti.u32(16)
    return x


@ti.func
def stream(lo, hi, robot):
    """The part of a key that stays fixed along a robot's stream: hash of (seed words, robot).
    Kernels compute it once per robot and launch, then `normal` per step and channel."""
    return lowbias32(lowbias32(lowbias32(lo) ^ hi) ^ ti.cast(robot, ti.u32))


@ti.func
def normal(robot_stream, step, channel):
    """A unit normal deviate (f32) at (step, channel) of a robot's `stream` (u32)."""
    h = lowbias32(robot_stream ^ ti.cast(step, ti.u32))
    c = ti.cast(channel, ti.u32) * ti.u32(2)
    a = lowbias32(h ^ c)
    b = lowbias32(h ^ (c + ti.u32(1)))
    u = (
        ti.cast(a & ti.u32(0xFFFF), ti.f32) + ti.cast(a >> ti.u32(16), ti.f32)
        + ti.cast(b & ti.u32(0xFFFF), ti.f32) + ti.cast(b >> ti.u32(16), ti.f32)
    )  # fmt: skip
    # four uniforms (k + 1/2) / 65536 in (0, 1): their sum has mean 2 and variance 1/3
    return (u * _SCALE + 2.0 * _SCALE - 2.0) * _SQRT3


@ti.func
def bits24(robot_stream, step, channel):
    """A uniform integer in [0, 2^24) (u32) at (step, channel) of a robot's `stream`: the top
    24 bits of the first word that `normal` would hash."""
    h = lowbias32(robot_stream ^ ti.cast(step, ti.u32))
    return lowbias32(h ^ (ti.cast(channel, ti.u32) * ti.u32(2))) >> ti.u32(8)


def _lowbias32_np(x: np.ndarray) -> np.ndarray:
    x = x ^ (x >> np.uint32(16))
    x = x * np.uint32(_M1)
    x = x ^ (x >> np.uint32(15))
    x = x * np.uint32(_M2)
    return x ^ (x >> np.uint32(16))


def normal_np(keys: np.ndarray, robots, step, channel: int) -> np.ndarray:
    """`stream` and `normal` in NumPy, float64: keys (S, 2) uint32 (`split_seed`), robots
    broadcastable against (S, N) (e.g. np.arange(N)), one step and channel -> (S, N)."""
    keys = np.asarray(keys, dtype=np.uint32)
    lo, hi = keys[:, 0, None], keys[:, 1, None]
    robots = np.asarray(robots, dtype=np.uint32)
    with np.errstate(over="ignore"):
        h = _lowbias32_np(_lowbias32_np(_lowbias32_np(lo) ^ hi) ^ robots)
        h = _lowbias32_np(h ^ np.uint32(step))
        total = np.zeros(h.shape)
        for word in (np.uint32(2 * channel), np.uint32(2 * channel + 1)):
            x = _lowbias32_np(h ^ word)
            total = total + (x & np.uint32(0xFFFF)) + (x >> np.uint32(16))
    return (total * _SCALE + 2.0 * _SCALE - 2.0) * _SQRT3


def bits24_np(keys: np.ndarray, robots, step, channel: int) -> np.ndarray:
    """`stream` and `bits24` in NumPy: keys (S, 2) uint32, robots broadcastable against (S, N),
    one step and channel -> (S, N) uint32 in [0, 2^24)."""
    keys = np.asarray(keys, dtype=np.uint32)
    lo, hi = keys[:, 0, None], keys[:, 1, None]
    robots = np.asarray(robots, dtype=np.uint32)
    with np.errstate(over="ignore"):
        h = _lowbias32_np(_lowbias32_np(_lowbias32_np(lo) ^ hi) ^ robots)
        h = _lowbias32_np(h ^ np.uint32(step))
        return _lowbias32_np(h ^ np.uint32(2 * channel)) >> np.uint32(8)
