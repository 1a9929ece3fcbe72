"""arctan2, exp and angle wrapping computed by the C library, the same to the bit on every x86-64
CPU.

numpy picks its SIMD kernels at run time: on a CPU with AVX-512 its float64 arctan2, exp, log,
tan and power differ from the C library's (and from its own kernels elsewhere) in the last bit.
sin, cos, sqrt and the arithmetic agree everywhere. The particle filter turns one bit into another
map: the same seed and code gave ACES 0.046 m on a machine without AVX-512 and 0.143 m on one with
it (docs/decisions/pf-proposal.md, "The same run on every machine"). The 2D chain (the bag reader,
the filter, the graph pass) therefore takes these two from here: numba ufuncs whose scalar
``math`` calls go to the C library (numba has no SVML here, so nothing is vectorised into
another kernel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import vectorize


@vectorize(["float64(float64, float64)"], cache=True)
def _atan2(y: float, x: float) -> float:
    return math.atan2(y, x)


@vectorize(["float64(float64)"], cache=True)
def _exp(x: float) -> float:
    return math.exp(x)


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.arctan2(y, x)`` (rad; y and x broadcast, float64) by the C library's atan2."""
    return np.asarray(_atan2(np.asarray(y, np.float64), np.asarray(x, np.float64)))


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles a (rad, any shape) wrapped to [-pi, pi] as ``atan2(sin a, cos a)`` by the C
    library (``geometry.wrap_angle``'s arithmetic differs from it in the last bit)."""
    a = np.asarray(a, np.float64)
    return atan2(np.sin(a), np.cos(a))


def exp(x: np.ndarray) -> np.ndarray:
    """``np.exp(x)`` (any shape, float64) by the C library's exp."""
    return np.asarray(_exp(np.asarray(x, np.float64)))
