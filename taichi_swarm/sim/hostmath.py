"""Transcendental functions on the host that give the same bits on every x86-64 CPU.

NumPy dispatches `np.exp`, `np.log`, `np.sin` and `np.cos` of float64 arrays to SIMD code chosen
for the CPU at run time (AVX-512 loops on one machine, libm on another), and those differ in the
last bit. Where such a value feeds a result (a field grid, the moving field's offsets, the
failure times: docs/portability.md), it is computed here, one element at a time through Python's
`math` (the C library's scalar functions, the same on every CPU with FMA, as the spawns of
sim/seeds.py already do). Only for arrays that are built once per simulator or launch: a
million elements take about half a second.
"""

from __future__ import annotations

import math

import numpy as np


def _elementwise(fn, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    out = np.fromiter(map(fn, a.ravel().tolist()), dtype=np.float64, count=a.size)
    return out.reshape(a.shape)


def exp(x) -> np.ndarray:
    """e^x, float64, elementwise (math.exp)."""
    return _elementwise(math.exp, x)


def log(x) -> np.ndarray:
    """ln x for x > 0, float64, elementwise (math.log)."""
    return _elementwise(math.log, x)


def sin(x) -> np.ndarray:
    """sin x, float64, elementwise (math.sin)."""
    return _elementwise(math.sin, x)


def cos(x) -> np.ndarray:
    """cos x, float64, elementwise (math.cos)."""
    return _elementwise(math.cos, x)
