"""The counter-based noise stream of the model (docs/model.md §6: no Taichi random generator
in anything that affects results): a pure function of (spawn seed, robot, step, channel), the
same on every backend and thread count, in Taichi (`normal`) and in NumPy (`normal_np`, for the
reference and the tests).

Each draw hashes its key with `lowbias32` (C. Wellons' 32-bit integer hash, a bijection with
full avalanche) chained over the key's words in the order seed low, seed high, robot (the
robot's `stream`, computed once), step, channel word; two hashes give four 16-bit uniforms,
and their Irwin-Hall sum, centred and scaled to unit variance, is the normal deviate: exact mean and
variance, tails cut at +-2 sqrt(3) = 3.46 sigma, and integer arithmetic only, so the robot
loops of the lanes kernel still vectorise (no libm call).

Channels: 0 heading noise (step = substeps since `Simulator.reset`); the sensor noise of
docs/model.md "Reality gap" (step = control periods since the reset): 1-4 the distances d0-d3,
5-8 the headings h0-h3, 9 the field g (`normal8_at`: one hash, four 8-bit uniforms, as the
readings are 8-bit anyway), 10-11 the dropouts of quadrants 0-1 and 2-3 (16-bit uniforms, two
per hash); 14 the robot failures (step 0, drawn on the host: `failure_periods`); 16 the
adaptive controller's choice (`bits24`; step = its re-draws since the reset). A `normal` uses
channel words 2c, 2c + 1, the others word 2c, so no two channels share a hash.
"""

import math

import numpy as np
import taichi as ti

from . import hostmath

CHANNEL_HEADING = 0
CHANNEL_DISTANCE = 1  # + quadrant
CHANNEL_BEARING = 5  # + quadrant (the neighbour's relative heading)
CHANNEL_FIELD = 9
CHANNEL_DROPOUT = 10  # + quadrant // 2; quadrant % 2 picks the 16-bit half
CHANNEL_FAILURE = 14
UNIFORM_BITS = 16  # a dropout uniform is one half of a hash
_SCALE8 = 1.0 / 256.0
CHANNEL_ADAPTIVE = 16  # above every sensor-noise and failure channel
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
def at_step(robot_stream, step):
    """The key of one step of a robot's `stream`: shared by that step's channels (`normal_at`,
    `uniform_at`), so a period's draws hash the step once."""
    return lowbias32(robot_stream ^ ti.cast(step, ti.u32))


@ti.func
def normal(robot_stream, step, channel):
    """A unit normal deviate (f32) at (step, channel) of a robot's `stream` (u32)."""
    return normal_at(at_step(robot_stream, step), channel)


@ti.func
def uniform_at(h, channel, half: ti.template()):
    """A uniform integer in [0, 2^16) (i32), half 0 (low) or 1 (high) of one hash at a channel
    of a step key `at_step`: u < `threshold(p)` has probability p to within 2^-17."""
    x = lowbias32(h ^ (ti.cast(channel, ti.u32) * ti.u32(2)))
    if ti.static(half == 1):
        x = x >> ti.u32(16)
    return ti.cast(x & ti.u32(0xFFFF), ti.i32)


@ti.func
def normal8_at(h, channel):
    """A unit normal deviate (f32) from one hash at a channel of a step key `at_step`: the
    Irwin-Hall sum of its four bytes, uniforms (k + 1/2) / 256 (variance 1 - 2^-16, tails
    +-2 sqrt(3), on a lattice of 0.0068 sigma: finer than the 8-bit readings it perturbs)."""
    a = lowbias32(h ^ (ti.cast(channel, ti.u32) * ti.u32(2)))
    u = ((a & ti.u32(0xFF)) + ((a >> ti.u32(8)) & ti.u32(0xFF)) + ((a >> ti.u32(16)) & ti.u32(0xFF))
         + (a >> ti.u32(24)))  # fmt: skip
    # via i32 (u < 1021): a signed conversion, which SIMD units have, unlike the unsigned one
    return (ti.cast(ti.cast(u, ti.i32), ti.f32) * _SCALE8 + 2.0 * _SCALE8 - 2.0) * _SQRT3


@ti.func
def normal_at(h, channel):
    """A unit normal deviate (f32) at a channel of a step key `at_step`."""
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


def _step_np(keys: np.ndarray, robots, step) -> np.ndarray:
    keys = np.asarray(keys, dtype=np.uint32)
    lo, hi = keys[:, 0, None], keys[:, 1, None]
    robots = np.asarray(robots, dtype=np.uint32)
    with np.errstate(over="ignore"):
        h = _lowbias32_np(_lowbias32_np(_lowbias32_np(lo) ^ hi) ^ robots)
        return _lowbias32_np(h ^ np.uint32(step))


def _hash_np(keys, robots, step, channel: int) -> np.ndarray:
    h = _step_np(keys, robots, step)
    with np.errstate(over="ignore"):
        return _lowbias32_np(h ^ np.uint32(2 * channel))


def uniform_np(keys: np.ndarray, robots, step, channel: int, half: int) -> np.ndarray:
    """`uniform_at` in NumPy: integers in [0, 2^16) (S, N) int64, as `normal_np`."""
    x = _hash_np(keys, robots, step, channel)
    return ((x >> np.uint32(16 * half)) & np.uint32(0xFFFF)).astype(np.int64)


def normal8_np(keys: np.ndarray, robots, step, channel: int) -> np.ndarray:
    """`normal8_at` in NumPy, float64 (S, N), as `normal_np`."""
    x = _hash_np(keys, robots, step, channel).astype(np.int64)
    u = (x & 0xFF) + ((x >> 8) & 0xFF) + ((x >> 16) & 0xFF) + (x >> 24)
    return (u * _SCALE8 + 2.0 * _SCALE8 - 2.0) * _SQRT3


def threshold(p: float) -> int:
    """The integer t with P(uniform < t) = p (to 2^-17): round(p 2^UNIFORM_BITS)."""
    return int(round(p * 2**UNIFORM_BITS))


NEVER = 2**31 - 1  # the failure period of a robot that never fails


def failure_periods(failures, control_period: float, keys: np.ndarray, n_robots: int):
    """Per robot, the first control period (since the spawn) in which it has failed: (S, N)
    int32, NEVER for a robot that works throughout. `failures` is a `config.RobotFailures`
    (None: NEVER everywhere), keys (S, 2) uint32 (`split_seed`).

    One uniform per robot (channel CHANNEL_FAILURE, step 0), u = (k + 1/2) / 2^32: with
    `fraction`, the round(fraction N) robots of the smallest u (ties to the lower index) fail
    at `time`; with `hazard`, robot i fails at -ln(u_i) / hazard (exponential); with both, at
    the earlier. A failure at time t takes effect from period ceil(t / control_period)."""
    keys = np.asarray(keys, dtype=np.uint32)
    out = np.full((keys.shape[0], n_robots), NEVER, dtype=np.int64)
    if failures is None:
        return out.astype(np.int32)
    k = _hash_np(keys, np.arange(n_robots), 0, CHANNEL_FAILURE).astype(np.int64)
    times = np.full(out.shape, np.inf)
    m = int(round(failures.fraction * n_robots))
    if m > 0:
        rank = np.argsort(np.argsort(k, axis=1, kind="stable"), axis=1, kind="stable")
        times = np.where(rank < m, failures.time, times)
    if failures.hazard > 0:
        u = (k + 0.5) / 2**32
        times = np.minimum(times, -hostmath.log(u) / failures.hazard)
    finite = np.isfinite(times)
    periods = np.ceil(np.where(finite, times, 0.0) / control_period - 1e-9)
    out = np.where(finite, np.minimum(periods, NEVER), NEVER)
    return out.astype(np.int32)


def bits24_np(keys: np.ndarray, robots, step, channel: int) -> np.ndarray:
    """`stream` and `bits24` in NumPy: keys (S, 2) uint32, robots broadcastable against (S, N),
    one step and channel -> (S, N) uint32 in [0, 2^24)."""
    with np.errstate(over="ignore"):
        return _hash_np(keys, robots, step, channel) >> np.uint32(8)
