"""Wire resistance (IR drop) of a crossbar tile: the first-order static model and its bound.

Layout (the deck of :func:`hwsim.tile_deck.tile_deck`): a tile of R rows x C cells has
P = 2C device columns, the G+ device of cell j at device column 2j and its G- device at
2j + 1. Row i's driver sits before device column 0; device column p is reached through
p + 1 row segments. Every device column ends in its sense node (virtual ground) below row
R - 1, so the device of row i reaches it through R - i column segments. Each segment is
``r`` ohm (:attr:`hwsim.crossbar.CrossbarConfig.wire_ohm_per_cell`).

By Kirchhoff's current law the current in a row segment is the sum of the device currents
downstream of it, and the current in a column segment the sum of the device currents above
it; so with device voltages u (row node minus column node) and driver voltages u0 (V_read on
a driven row, 0 on the others, the same for every device of a row), exactly

    u = u0 - r L (G o u),     (L x)_(i,p) = sum_p' (min(p, p') + 1) x_(i,p') + sum_i' (R - max(i, i')) x_(i',p),

L counting the segments two devices share (docs/devices.md#wire-resistance). To first
order u1 = u0 - r L (G o u0), and the column current of line p, sum_i G_ip u1_ip, is by the
symmetry of L the same as that of devices of conductance G (1 - w), w = r L G (L applied to
the conductances themselves), for ANY set of driven rows. The model stores
G_eff = G / (1 + w) (the same to first order, and positive for any r: the equivalent series
resistance w / G is r (p + 1 + R - i) from the device's own current plus the share of the
currents of the devices on its wires). What it neglects is the remainder
r^2 L G o (L (G o u)): with |u| <= V_read (every node lies between 0 and V_read) it is
bounded by :func:`neglected_bound_a`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from numpy.typing import ArrayLike, NDArray

__all__ = ["device_columns", "cell_columns", "share_apply", "wire_load", "effective_conductance",
           "neglected_bound_a", "device_voltages_v"]


def device_columns(gp_s: ArrayLike, gm_s: ArrayLike) -> NDArray[np.float64]:
    """(..., R, 2C) device conductances from (..., R, C) G+ and G-: G+ of cell j at 2j, G- at 2j + 1."""
    gp = np.asarray(gp_s, dtype=np.float64)
    gm = np.asarray(gm_s, dtype=np.float64)
    g = np.empty(gp.shape[:-1] + (2 * gp.shape[-1],))
    g[..., 0::2], g[..., 1::2] = gp, gm
    return g


def cell_columns(g: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The inverse of :func:`device_columns`: (G+, G-) of the device columns."""
    return g[..., 0::2], g[..., 1::2]


def share_apply(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """L x over the last two axes (rows, device columns): the segments each pair of devices
    shares, weighting ``x``. Row wire: sum_p' (min(p, p') + 1) x_p' = sum_{p' <= p} (p' + 1) x_p'
    + (p + 1) sum_{p' > p} x_p'; column line: sum_i' (R - max(i, i')) x_i' = sum_{i' >= i}
    (R - i') x_i' + (R - i) sum_{i' < i} x_i' (forward running sums only)."""
    n_rows, n_dev = x.shape[-2], x.shape[-1]
    p1 = np.arange(1, n_dev + 1, dtype=np.float64)
    run = np.cumsum(x, axis=-1)
    row = np.cumsum(x * p1, axis=-1) + p1 * (run[..., -1:] - run)
    ri = (n_rows - np.arange(n_rows, dtype=np.float64))[:, None]
    weighted = x * ri
    run_w = np.cumsum(weighted, axis=-2)
    run_x = np.cumsum(x, axis=-2)
    col = (run_w[..., -1:, :] - run_w + weighted) + ri * (run_x - x)
    return row + col


def wire_load(g: NDArray[np.float64], r_ohm: float) -> NDArray[np.float64]:
    """w = r L G: each device's first-order fractional loss of current to the wires (1)."""
    return r_ohm * share_apply(g)


def effective_conductance(g: NDArray[np.float64], r_ohm: float) -> NDArray[np.float64]:
    """G_eff = G / (1 + w), w = r L G (:func:`wire_load`); G itself when r is 0."""
    if r_ohm == 0:
        return np.array(g, dtype=np.float64)
    return g / (1.0 + wire_load(g, r_ohm))


def neglected_bound_a(g: NDArray[np.float64], r_ohm: float, v_row_v: ArrayLike) -> NDArray[np.float64]:
    """Bound on |I_exact - I_model| of each device column (A) with row voltages ``v_row_v`` (R,).

    Exactly u = u0 - rLGu gives u = u1 + (rLG)^2 u, with u1 = u0 - rLG u0 the first-order
    voltages, whose column currents are those of G (1 - w); the stored G / (1 + w) adds
    S = G w^2 / (1 + w) V per driven device. So I_exact - I_model = A - S with
    A = sum_i G (rLG)^2 u. Every node lies between the drivers' 0 and V, so |u| <= V, and
    |u| <= |u0| + rLG|u| <= |u0| + V w =: U (elementwise, with the min of the two); from
    u = u0 - rLGu >= u0 - rLG U =: u_lo. rLG has no negative entry, so A lies between
    A_lo = sum_i G (rLG)^2 u_lo and A_hi = sum_i G (rLG)^2 U, and |A - S| <= max(A_hi - S,
    S - A_lo): the second order's difference A - S (small when the devices dominate their
    own drop) plus a third-order width.
    """
    v = np.abs(np.asarray(v_row_v, dtype=np.float64))
    if r_ohm == 0 or not np.any(v):
        return np.zeros(g.shape[-1])
    v_max = float(v.max())
    w = wire_load(g, r_ohm)
    u0 = np.broadcast_to(v[:, None], g.shape)
    u_hi = np.minimum(v_max, u0 + v_max * w)
    u_lo = np.maximum(-v_max, u0 - r_ohm * share_apply(g * u_hi))

    def second(u: NDArray[np.float64]) -> NDArray[np.float64]:   # sum_i G (rLG)^2 u per device column
        return (g * (r_ohm * share_apply(g * (r_ohm * share_apply(g * u))))).sum(axis=-2)

    series = (g * u0 * w**2 / (1.0 + w)).sum(axis=-2)
    return np.maximum(second(u_hi) - series, series - second(u_lo))


def device_voltages_v(g: NDArray[np.float64], v_row_v: ArrayLike, r_ohm: float) -> NDArray[np.float64]:
    """The exact device voltages u (V, R x P; row node minus column node) of the resistive
    tile, by nodal analysis: 2 R P nodes, a segment of ``r_ohm`` between neighbours on a
    row or column line, row i's driver at ``v_row_v[i]`` before device column 0, every
    line's sense node at 0 V below the last row; ``r_ohm`` > 0. It is what the model's
    G / (1 + w) approximates; the behavioural tile takes from it the flux that moves each
    device (read disturb), which the model's per-device V / (1 + w) misplaces (it puts the
    currents other devices lose on the column lines into the device's own voltage).
    """
    n_rows, n_dev = g.shape
    v = np.asarray(v_row_v, dtype=np.float64)
    n = n_rows * n_dev
    a = np.arange(n).reshape(n_rows, n_dev)
    b = a + n
    gw = 1.0 / r_ohm
    x = np.concatenate([a[:, :-1].ravel(), b[:-1, :].ravel(), a.ravel()])     # row segments, column segments, devices
    y = np.concatenate([a[:, 1:].ravel(), b[1:, :].ravel(), b.ravel()])
    c = np.concatenate([np.full(n_rows * (n_dev - 1) + (n_rows - 1) * n_dev, gw), g.ravel()])
    ends = np.concatenate([a[:, 0], b[-1, :]])                                 # the drivers' and the senses' segments
    rows = np.concatenate([x, y, x, y, ends])
    cols = np.concatenate([x, y, y, x, ends])
    vals = np.concatenate([c, c, -c, -c, np.full(ends.size, gw)])
    rhs = np.zeros(2 * n)
    rhs[a[:, 0]] = gw * v
    node = spl.spsolve(sp.csc_matrix((vals, (rows, cols)), shape=(2 * n, 2 * n)), rhs)
    return node[a] - node[b]
