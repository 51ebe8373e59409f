"""The down camera's image warp of the visual odometry, compiled: scipy's
``ndimage.affine_transform(img, matrix, offset, order=1, mode="nearest")`` of a 2-D float64
image, the same IEEE operations on the same values in the same order.

For an output pixel (i, j) scipy's ``NI_GeometricTransform`` takes the input coordinate
c = offset + i m0 + j m1 per axis (added in that order), the taps floor(c) and floor(c) + 1
clamped to the image (mode "nearest" extends the edge pixel), the weights w0 = 1 - (c -
floor(c)) and w1 = 1 - w0 (the last weight is one minus the others), and the value
0 + (p00 w0a) w0b + (p01 w0a) w1b + (p10 w1a) w0b + (p11 w1a) w1b, taps in row-major order.
Here the same, without scipy's per-pixel generic filter set-up, which dominated
slam.odometry's largest stage. tests/test_odometry.py
holds the two equal bit for bit (random rotations, zooms, shifts and image sizes, and the
warps of a simulated flight); :func:`slam.odometry.warp_reference` is scipy's call.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["warp_bilinear_nearest"]


@nb.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _clamp(idx, n):
    return 0 if idx < 0 else (n - 1 if idx > n - 1 else idx)


@nb.njit(nogil=True, cache=True, error_model="numpy")
def _warp(img, m00, m01, m10, m11, o0, o1, out):
    h, w = img.shape
    for i in range(h):
        fi = float(i)
        for j in range(w):
            fj = float(j)
            c0 = o0
            c0 += fi * m00
            c0 += fj * m01
            c1 = o1
            c1 += fi * m10
            c1 += fj * m11
            f0 = math.floor(c0)
            f1 = math.floor(c1)
            wa0 = 1.0 - (c0 - f0)
            wa1 = 1.0 - wa0
            wb0 = 1.0 - (c1 - f1)
            wb1 = 1.0 - wb0
            a, b = int(f0), int(f1)
            a0, a1 = _clamp(a, h), _clamp(a + 1, h)
            b0, b1 = _clamp(b, w), _clamp(b + 1, w)
            t = 0.0
            t += img[a0, b0] * wa0 * wb0
            t += img[a0, b1] * wa0 * wb1
            t += img[a1, b0] * wa1 * wb0
            t += img[a1, b1] * wa1 * wb1
            out[i, j] = t


def warp_bilinear_nearest(img: np.ndarray, matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``ndimage.affine_transform(img, matrix, offset=offset, order=1, mode="nearest")`` of a
    2-D float64 image with a 2 x 2 matrix (pull: output pixel o reads the input at matrix o + offset)."""
    img = np.ascontiguousarray(img, dtype=np.float64)
    m = np.asarray(matrix, dtype=np.float64)
    o = np.asarray(offset, dtype=np.float64)
    if img.ndim != 2 or m.shape != (2, 2) or o.shape != (2,):
        raise ValueError(f"warp_bilinear_nearest: a 2-D image, a 2x2 matrix and 2 offsets, got "
                         f"{img.shape}, {m.shape}, {o.shape}")
    out = np.empty_like(img)
    _warp(img, float(m[0, 0]), float(m[0, 1]), float(m[1, 0]), float(m[1, 1]), float(o[0]), float(o[1]), out)
    return out
