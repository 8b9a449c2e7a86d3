"""Transcendental functions for the simulator, one element at a time with the C library's libm.

numpy picks its float64 kernels for exp, power, arctan2, tan, log (and more) by the CPU it runs
on: on an AVX-512 machine they are SIMD approximations whose last bit differs from libm's in a
few values in a thousand. Those bits end up in the recordings (joint angles, tool poses), so the
same seed would give other bytes on another CPU. Python's `math` calls the scalar libm on every
CPU, which is also what numpy computes without AVX-512, so the shipped recordings keep their bytes.

Every sim module takes its sin, cos, tan, exp, arctan2 and non-square powers from here. Exact
IEEE operations (+, -, *, /, sqrt, floor, comparisons) and `np.hypot` (libm, never dispatched)
may stay numpy's. The cost is about 30 ns per element, small beside the ray casting.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

Real = float | np.ndarray


def _elementwise(fn: Callable[..., float], nin: int) -> Callable[..., Real]:
    def apply(*args: Real) -> Real:
        if len(args) != nin:
            raise TypeError(f"{fn.__name__} takes {nin} argument(s), got {len(args)}")
        arrays = [np.asarray(a, dtype=np.float64) for a in args]
        if nin > 1:
            arrays = np.broadcast_arrays(*arrays)
        shape = arrays[0].shape
        # map over Python floats: about 30 ns an element, a quarter faster than np.frompyfunc. A
        # memoryview of the contiguous float64s hands them out one by one, a fifth faster than
        # building a list of them first (.tolist()).
        values = map(fn, *(memoryview(np.ascontiguousarray(a).reshape(-1)) for a in arrays))
        out = np.fromiter(values, np.float64, count=arrays[0].size).reshape(shape)
        return out if shape else out[()]

    apply.__name__ = fn.__name__
    apply.__doc__ = f"math.{fn.__name__} element by element, float64 out (libm on every CPU)."
    return apply


sin = _elementwise(math.sin, 1)
cos = _elementwise(math.cos, 1)
tan = _elementwise(math.tan, 1)
exp = _elementwise(math.exp, 1)
arctan2 = _elementwise(math.atan2, 2)
power = _elementwise(math.pow, 2)
