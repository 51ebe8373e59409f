"""The relaxation of the experience map (eq. 31), compiled: the arithmetic of
:func:`slam.experience_map.relax_reference`, in the same order.

Each iteration takes every link's residual from the positions at the iteration's start,
p^a + R(yaw^a) delta p^ab - p^b and the wrapped yaw residual (docs/errata.md#eq-31), adds it
onto both ends in link order (outgoing and incoming sums kept apart and subtracted, as the
reference's two ``np.bincount`` do), then moves every experience by its gain times its sum.
The same IEEE operations on the same values in the same order: the same map, bit for bit
(tests/test_experience_map.py), without numpy's temporaries (5x faster at 3,000 links).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["relax_loops", "wrap_angle"]

_PI = np.pi
_TWO_PI = 2.0 * np.pi


@nb.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def wrap_angle(x):
    """slam.geometry.wrap_angle_rad of one angle: (x + pi) % 2 pi - pi. Where x + pi is in
    [0, 2 pi) the remainder is x + pi itself (fmod is exact, and Python's and numpy's
    remainders add nothing for a positive dividend), so it is not computed there."""
    t = x + _PI
    if 0.0 <= t < _TWO_PI:
        return t - _PI
    return t % _TWO_PI - _PI


@nb.njit(nogil=True, cache=True, error_model="numpy")
def relax_loops(loops, a, b, dxyz, dyaw, gain, xyz, yaw):
    """``loops`` simultaneous iterations of eq. (31) over links a -> b, in place on xyz, yaw."""
    m, n = a.size, yaw.size
    c_out = np.zeros((n, 3))
    c_in = np.zeros((n, 3))
    y_out = np.zeros(n)
    y_in = np.zeros(n)
    cos_yaw = np.empty(n)
    sin_yaw = np.empty(n)
    for _ in range(loops):
        c_out[:] = 0.0
        c_in[:] = 0.0
        y_out[:] = 0.0
        y_in[:] = 0.0
        for i in range(n):   # R(yaw^a) of every link leaving i: the same cos and sin
            cos_yaw[i] = math.cos(yaw[i])
            sin_yaw[i] = math.sin(yaw[i])
        for k in range(m):
            i, j = a[k], b[k]
            c, s = cos_yaw[i], sin_yaw[i]
            rx = xyz[j, 0] - (xyz[i, 0] + (c * dxyz[k, 0] - s * dxyz[k, 1]))
            ry = xyz[j, 1] - (xyz[i, 1] + (s * dxyz[k, 0] + c * dxyz[k, 1]))
            rz = xyz[j, 2] - (xyz[i, 2] + dxyz[k, 2])
            r_yaw = wrap_angle(yaw[j] - (yaw[i] + dyaw[k]))
            c_out[i, 0] += rx
            c_out[i, 1] += ry
            c_out[i, 2] += rz
            c_in[j, 0] += rx
            c_in[j, 1] += ry
            c_in[j, 2] += rz
            y_out[i] += r_yaw
            y_in[j] += r_yaw
        for i in range(n):
            for d in range(3):
                xyz[i, d] += gain[i] * (c_out[i, d] - c_in[i, d])
            yaw[i] = wrap_angle(yaw[i] + gain[i] * (y_out[i] - y_in[i]))
