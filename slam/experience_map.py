"""Experience map: a graph of experiences, transitions and relaxation (paper Section 4).

An experience (eq. 27) holds the pose-cell centroid(s) P, the view cell V and the map
position p = (x, y, z) with a yaw. Each frame the current (P, V) is scored against every
experience,

    S = mu_p |P_i - P_j| + mu_v |V_i - V_j|                               # eq. (28)

with |P_i - P_j| the wrap-around (toroidal) Euclidean distance in cells and
|V_i - V_j| = 0 for the same view cell and 1 otherwise (half the L1 distance of one-hot
view vectors). If no experience scores below S_max a new one is made at
p_current + delta p (eqs. 29-30) with a transition from the current one. If another
experience scores below S_max the map moves to it; if the two were not linked, the new
link closes a cycle: a loop closure. Relaxation (eq. 31) then pulls every experience
towards the positions its links predict.

Two guards that the paper does not have (see :class:`ExperienceMapParams`): a match is a
candidate only within ``max_match_distance_m`` of the estimate, and it closes a loop only
when ``min_loop_length_m`` of flight lie between the experience and now. When the view
is heading-invariant (down-camera templates, ``heading_free``), the heading axis is left
out of |P_i - P_j| and a closure corrects the position only.

Conventions follow OpenRatSLAM's experience map: a transition stores the odometric
displacement in the frame (yaw) of the experience it leaves and the yaw change, so that
correcting an experience's yaw turns the links that leave it; and the relaxation also
corrects yaw. Eq. (31) as printed subtracts delta p^{ki} for incoming links; the
constraint of an incoming link k -> i is p^i = p^k + delta p^{ki}, so the residual used
here is p^k + delta p^{ki} - p^i (the same residual as for the outgoing link seen from k;
docs/errata.md#eq-31).

References
----------
Pirozzo et al. 2025, Section 4, eqs. (27)-(31) (eq. 30 writes e_i for the new e_j,
docs/errata.md#eq-30); Milford & Wyeth 2008; Ball et al. 2013 (OpenRatSLAM), ExperienceMap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from hwsim.support import ParameterError, atomic_write_text, params_from_mapping

from .errors import InputError
from .geometry import wrap_angle_rad

__all__ = ["ExperienceMapParams", "ExpUpdate", "ExperienceMap", "relax_reference", "torus_distance_cells", "wrap_angle_rad"]


#: most relaxation iterations per update (eq. 31): 20 converge the paper's maps; 10,000
#: already cost seconds per frame
MAX_RELAXATION_LOOPS = 10_000


@dataclass(frozen=True)
class ExperienceMapParams:
    """Experience map (paper Section 4, eqs. 27-31); why each default: docs/design.md#tuned-settings.

    Attributes
    ----------
    mu_p : weight of the pose-cell distance in S (eq. 28), per cell, >= 0. 0.5: a match
        needs the packets within s_max / mu_p = 2 cells (2 m), half the repetitive world's
        4 m ground period, the most that still refuses the nearest look-alike place.
    mu_v : weight of the view-cell difference |V_i - V_j| in S (eq. 28), >= 0; 1.
    s_max : an experience matches when S < s_max (eq. 28), > 0. 1: with mu_v = 1 a match
        needs the same view.
    correction_rate : alpha of eq. (31), in (0, 1); 0.5 (stable with ``normalise_by_links``).
    relaxation_loops : iterations of eq. (31) after each update, an integer in
        [0, 10,000] (MAX_RELAXATION_LOOPS); 20 converge the paper's maps.
    relaxation_max_link_updates : guard on a frame's cost: the most link updates
        (iterations x links) a frame's relaxation makes on average (:meth:`ExperienceMap.relax_bounded`),
        an integer >= 1; 100,000 (about 2 ms) is above every map of the evaluation (docs/design.md#cost-of-a-frame).
    normalise_by_links : divide each experience's correction by its links (N_j + N_t): the
        simultaneous eq. (31) is then stable for any alpha < 1. Ablation switch: False is
        eq. (31) as printed, which oscillates once alpha x 2 x (links of an experience) >= 2.
    anchor_first_experience : hold the first experience (the launch pose, known) fixed in
        relaxation, so that the map cannot turn and slide as a whole, which an unaligned
        RMSE (eq. 32) counts. Ablation switch: False relaxes every one, as OpenRatSLAM does.
    max_match_distance_m : guard, not in the paper: only experiences within this distance
        of the estimate are candidates, in m, > 0 (inf: the paper). 2 m, half the 4 m ground
        period: a look-alike place is a period away (docs/design.md#tuned-settings).
    min_loop_length_m : guard, not in the paper: a match closes a loop only after this much
        odometric path since the matched experience, in m, >= 0 (0: the paper). 10 m: from
        high up a frame re-matches the place just passed (docs/design.md#tuned-settings).
    """

    mu_p: float = 0.5
    mu_v: float = 1.0
    s_max: float = 1.0
    correction_rate: float = 0.5
    relaxation_loops: int = 20
    relaxation_max_link_updates: int = 100_000
    normalise_by_links: bool = True
    anchor_first_experience: bool = True
    max_match_distance_m: float = 2.0
    min_loop_length_m: float = 10.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("normalise_by_links", "anchor_first_experience"):
                if not isinstance(value, bool):
                    raise ParameterError(f"{name}.{f.name}: expected true or false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) or (f.name == "max_match_distance_m" and value == math.inf)):
                raise ParameterError(f"{name}.{f.name}: expected a finite number, got {value!r}")
        for key in ("mu_p", "mu_v"):
            if not getattr(self, key) >= 0:
                raise ParameterError(f"{name}.{key}: must be >= 0, got {getattr(self, key)!r}")
        if not self.min_loop_length_m >= 0:
            raise ParameterError(f"{name}.min_loop_length_m: must be >= 0, got {self.min_loop_length_m!r}")
        if not self.max_match_distance_m > 0:
            raise ParameterError(f"{name}.max_match_distance_m: must be > 0, got {self.max_match_distance_m!r}")
        if not self.s_max > 0:
            raise ParameterError(f"{name}.s_max: must be > 0, got {self.s_max!r}")
        if not 0 < self.correction_rate < 1:
            raise ParameterError(f"{name}.correction_rate: must be in (0, 1), got {self.correction_rate!r}")
        loops = self.relaxation_loops
        if loops != int(loops) or not 0 <= loops <= MAX_RELAXATION_LOOPS:
            raise ParameterError(f"{name}.relaxation_loops: must be an integer in [0, {MAX_RELAXATION_LOOPS}], "
                                 f"got {loops!r}")
        object.__setattr__(self, "relaxation_loops", int(loops))
        budget = self.relaxation_max_link_updates
        if budget != int(budget) or not budget >= 1:
            raise ParameterError(f"{name}.relaxation_max_link_updates: must be an integer >= 1, got {budget!r}")
        object.__setattr__(self, "relaxation_max_link_updates", int(budget))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "") -> "ExperienceMapParams":
        """From a TOML table; unknown keys and bad values are errors naming the key."""
        return params_from_mapping(cls, data, source)


class ExpUpdate(NamedTuple):
    """Outcome of one :meth:`ExperienceMap.update`.

    experience_id : the current experience after the update.
    created : a new experience was made.
    loop_closure : the map moved to an experience it had no link to from the current one.
    score : S of the best existing experience (eq. 28), inf when there was none.
    """

    experience_id: int
    created: bool
    loop_closure: bool
    score: float


def _view_ids(view_id) -> np.ndarray:
    """The view id(s) of a frame as int64 (a non-empty sequence of integers >= 0)."""
    arr = np.array(view_id, dtype=object, ndmin=1)
    ok = arr.ndim == 1 and arr.size > 0 and all(
        not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, np.integer)) and v >= 0 for v in arr)
    if not ok:
        raise InputError(f"experience map: view_id must be an integer >= 0 or a sequence of them, got {view_id!r}")
    return arr.astype(np.int64)


def _heading_offsets(heading_offset_rad, n: int) -> np.ndarray:
    """A frame's heading offset(s) as n floats: a finite number (taken for every view id),
    or one per view id, finite or NaN (none measured: 0)."""
    if np.ndim(heading_offset_rad) == 0:
        try:
            value = float(heading_offset_rad)
        except (TypeError, ValueError):
            value = math.nan
        if isinstance(heading_offset_rad, (bool, str)) or not math.isfinite(value):
            raise InputError(f"experience map: heading_offset_rad must be finite, got {heading_offset_rad!r}")
        return np.full(n, value)
    try:
        arr = np.asarray(heading_offset_rad, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.full(0, math.nan)
    if arr.shape != (n,) or np.any(np.isinf(arr)):
        raise InputError(f"experience map: heading_offset_rad must be {n} finite values or NaN (one per view id), "
                         f"got {heading_offset_rad!r}")
    return np.where(np.isnan(arr), 0.0, arr)


def _grow(arr: np.ndarray, need: int) -> np.ndarray:
    """``arr``, or a copy twice as long (the new rows uninitialised) when it holds fewer than ``need``."""
    if need <= arr.shape[0]:
        return arr
    return np.concatenate([arr, np.empty_like(arr)])


def torus_distance_cells(a: np.ndarray, b: np.ndarray, grid_shape_cells: Sequence[float]) -> np.ndarray:
    """Euclidean distance on the torus between centroids a (..., d) and b (..., d), in cells.

    Each axis wraps at its grid size: (x' - i) mod n, taking the shorter way (eq. 17,
    docs/errata.md#eq-17).
    """
    n = np.asarray(grid_shape_cells, dtype=np.float64)
    d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)) % n
    d = np.minimum(d, n - d)
    return np.sqrt((d * d).sum(axis=-1))


def _rotate_z(xyz: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) about z by yaw (...)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    out = np.empty_like(xyz)
    out[..., 0] = c * xyz[..., 0] - s * xyz[..., 1]
    out[..., 1] = s * xyz[..., 0] + c * xyz[..., 1]
    out[..., 2] = xyz[..., 2]
    return out


def relax_reference(loops: int, a: np.ndarray, b: np.ndarray, dxyz: np.ndarray, dyaw: np.ndarray,
                    gain: np.ndarray, xyz: np.ndarray, yaw: np.ndarray) -> None:
    """``loops`` simultaneous iterations of eq. (31) in numpy over links a -> b (displacements
    dxyz in the frame of a, yaw changes dyaw), each experience moved by ``gain`` times its
    sum, in place on xyz (n, 3) and yaw (n,): the plain form of :func:`slam._relax_numba.relax_loops`."""
    n = yaw.size
    for _ in range(loops):
        # residual of each link: where the link puts its end minus where the end is
        r_xyz = xyz[b] - (xyz[a] + _rotate_z(dxyz, yaw[a]))
        r_yaw = wrap_angle_rad(yaw[b] - (yaw[a] + dyaw))
        # scatter-add onto both ends of every link; bincount with weights does what
        # np.add.at does, 1.5-1.8x faster at 1000-3000 experiences.
        # eq. (31): outgoing links add p^j - p^i - dp^ij, incoming p^k + dp^ki - p^i
        # (docs/errata.md#eq-31: the printed sign for incoming links is wrong)
        c_xyz = np.stack([np.bincount(a, r_xyz[:, k], n) - np.bincount(b, r_xyz[:, k], n)
                          for k in range(3)], axis=1)
        c_yaw = np.bincount(a, r_yaw, n) - np.bincount(b, r_yaw, n)
        xyz += gain[:, None] * c_xyz
        yaw[:] = wrap_angle_rad(yaw + gain * c_yaw)


class _GridIndex:
    """The experiences binned in a grid of cubes of side g = max_match_distance_m, by the
    position each had when it was binned, for the match's search (eq. 28 scores only the
    experiences within g of the estimate).

    Relaxation (eq. 31) moves experiences after they are binned; ``slack`` bounds how far
    any has moved since (the largest distance, measured after each relaxation), so every
    experience within g of a point q now was binned within g + slack of q, in the cells that
    the box q +- (g + slack) overlaps: :meth:`near` returns those cells' experiences, a
    superset of the candidates, and the caller applies the exact test. When the slack passes
    g / 2 the experiences are binned again where they are (an O(n) step, after the map's
    corrections have moved some experience by g / 2 since the last one), so a search reads
    the cells of a box at most 3 g wide, at most 4^3 = 64 cells (27 without slack: 2 g wide).
    """

    def __init__(self, cell_m: float) -> None:
        self.cell_m = float(cell_m)
        self.cells: dict[tuple[int, int, int], list[int]] = {}
        self.binned = np.empty((64, 3))    # the position of each experience when binned
        self.n = 0
        self.slack = 0.0
        self.rebins = 0

    def _key(self, xyz: np.ndarray) -> tuple[int, int, int]:
        k = np.floor(xyz / self.cell_m)
        return int(k[0]), int(k[1]), int(k[2])

    def add(self, i: int, xyz: np.ndarray) -> None:
        if i >= self.binned.shape[0]:
            self.binned = np.concatenate([self.binned, np.empty_like(self.binned)])
        self.binned[i] = xyz
        self.n = i + 1
        self.cells.setdefault(self._key(xyz), []).append(i)

    def moved(self, xyz: np.ndarray) -> None:
        """Positions (n, 3) after a relaxation: grow the slack, bin again past g / 2."""
        d = xyz[: self.n] - self.binned[: self.n]
        self.slack = max(self.slack, float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d), initial=0.0))))
        if self.slack > 0.5 * self.cell_m:
            self.cells = {}
            self.binned[: self.n] = xyz[: self.n]
            keys = np.floor(xyz[: self.n] / self.cell_m).astype(np.int64)
            for i, k in enumerate(map(tuple, keys.tolist())):
                self.cells.setdefault(k, []).append(i)
            self.slack = 0.0
            self.rebins += 1

    def near(self, q: np.ndarray) -> np.ndarray:
        """Experiences binned in the cells that q +- (g + slack) overlaps, in increasing order."""
        # a little more than the slack: a distance measured with rounding
        reach = self.cell_m + self.slack * (1.0 + 1e-9) + 1e-9 * (1.0 + float(np.max(np.abs(q))))
        lo = np.floor((q - reach) / self.cell_m).astype(np.int64)
        hi = np.floor((q + reach) / self.cell_m).astype(np.int64)
        found: list[int] = []
        cells = self.cells
        for x in range(int(lo[0]), int(hi[0]) + 1):
            for y in range(int(lo[1]), int(hi[1]) + 1):
                for z in range(int(lo[2]), int(hi[2]) + 1):
                    ids = cells.get((x, y, z))
                    if ids:
                        found.extend(ids)
        out = np.array(found, dtype=np.intp)
        out.sort()
        return out


class ExperienceMap:
    """The experience graph, in growing arrays (no per-experience objects).

    Parameters
    ----------
    grid_shape_cells : size of each axis of the pose-cell centroid vector, for the
        wrap-around distance; e.g. (n_x, n_y, n_z, n_theta), or the six axes of both networks.
    params : :class:`ExperienceMapParams`.
    start_xyz_m, start_yaw_rad : pose given to the first experience.
    heading_axis : which axis of the centroid is the heading (theta'), if any; a
        heading-free match (:meth:`match`) leaves it out.
    spatial_index : find the candidates of a match (within ``max_match_distance_m`` of the
        estimate) in a grid of the experiences (:class:`_GridIndex`) instead of measuring the
        distance to every experience; the same candidates (tested), so the same map. False
        is the plain search: an implementation switch, kept for the tests.
    """

    def __init__(self, grid_shape_cells: Sequence[float], params: ExperienceMapParams = ExperienceMapParams(),
                 start_xyz_m: Sequence[float] = (0.0, 0.0, 0.0), start_yaw_rad: float = 0.0,
                 heading_axis: int | None = None, spatial_index: bool = True) -> None:
        shape = np.asarray(grid_shape_cells, dtype=np.float64).reshape(-1)
        if shape.size == 0 or not np.all(np.isfinite(shape)) or not np.all(shape > 0):
            raise ParameterError(f"ExperienceMap.grid_shape_cells: need sizes > 0, got {list(grid_shape_cells)}")
        if heading_axis is not None and not (isinstance(heading_axis, int) and 0 <= heading_axis < shape.size
                                             and shape.size > 1):
            raise ParameterError(f"ExperienceMap.heading_axis: need an axis of the {shape.size} in grid_shape_cells, "
                                 f"got {heading_axis!r}")
        self.heading_axis = heading_axis
        self._place_axes = np.array([k for k in range(shape.size) if k != heading_axis], dtype=np.intp)
        start = np.asarray(start_xyz_m, dtype=np.float64).reshape(-1)
        if start.shape != (3,) or not np.all(np.isfinite(start)) or not math.isfinite(start_yaw_rad):
            raise ParameterError(f"ExperienceMap.start_xyz_m: need 3 finite values, got {start_xyz_m!r}")
        self.params = params
        self.grid_shape_cells = shape
        self._start_xyz = start
        self._start_yaw = float(start_yaw_rad)
        d = shape.size
        self._n = 0
        self._xyz = np.empty((64, 3))
        self._yaw = np.empty(64)
        self._pc = np.empty((64, d))
        self._view = np.empty(64, dtype=np.int64)
        self._path = np.empty(64)        # odometric path length flown when each was made (m)
        self._path_m = 0.0
        self._m = 0
        self._from = np.empty(64, dtype=np.intp)
        self._to = np.empty(64, dtype=np.intp)
        self._dxyz = np.empty((64, 3))
        self._dyaw = np.empty(64)
        self._relax_wait = 0                        # frames since the last iteration (relax_bounded)
        self.last_link_updates = 0                  # link updates of the last frame's relaxation
        self._linked: set[tuple[int, int]] = set()
        self._current = -1
        self._acc_xyz = np.zeros(3)      # odometry since the current experience, in its frame
        self._acc_yaw = 0.0
        self.loop_closures = 0
        # the per-frame work of a match: experiences whose distance to the estimate was
        # measured (the search), and those within the gate, scored by eq. (28)
        self.last_examined = 0
        self.last_scored = 0
        gate = params.max_match_distance_m
        self._index = _GridIndex(gate) if spatial_index and math.isfinite(gate) else None
        #: whether candidates are searched through the grid index (False: every experience)
        self.spatial_index = self._index is not None

    # --- accessors ---------------------------------------------------------------------
    @property
    def n_experiences(self) -> int:
        """Number of experiences in the map."""
        return self._n

    @property
    def n_links(self) -> int:
        """Number of transitions (links) in the map."""
        return self._m

    @property
    def index_rebins(self) -> int:
        """How often the spatial index binned the experiences again where relaxation had
        moved them (:class:`_GridIndex`); 0 without the index."""
        return self._index.rebins if self._index is not None else 0

    @property
    def current_id(self) -> int:
        """Index of the current experience (-1 before the first update)."""
        return self._current

    @property
    def positions_xyz_m(self) -> np.ndarray:
        """Map positions of the experiences (n, 3), a copy."""
        return self._xyz[: self._n].copy()

    def positions_of(self, ids: Sequence[int]) -> np.ndarray:
        """Map positions (k, 3) of the experiences ``ids`` as they are now (relaxed), a copy."""
        idx = np.asarray(ids, dtype=np.intp).reshape(-1)
        if idx.size and not (0 <= idx.min() and idx.max() < self._n):
            raise InputError(f"experience map: no experience among ids {idx.tolist()} (have {self._n})")
        return self._xyz[idx]

    @property
    def yaw_rad(self) -> np.ndarray:
        """Map yaw of the experiences (n,), a copy."""
        return self._yaw[: self._n].copy()

    @property
    def view_ids(self) -> np.ndarray:
        """View cell (template id) of each experience (n,), a copy."""
        return self._view[: self._n].copy()

    @property
    def pose_cell_centroids(self) -> np.ndarray:
        """Pose-cell centroid of each experience (n, d) in cells, a copy."""
        return self._pc[: self._n].copy()

    @property
    def links(self) -> dict[str, np.ndarray]:
        """Transitions as arrays: from_id, to_id (m,), delta_xyz_m (m, 3) in the frame of
        from_id, delta_yaw_rad (m,) (eq. 29)."""
        m = self._m
        return {"from_id": self._from[:m].copy(), "to_id": self._to[:m].copy(),
                "delta_xyz_m": self._dxyz[:m].copy(), "delta_yaw_rad": self._dyaw[:m].copy()}

    def current_pose(self) -> tuple[np.ndarray, float]:
        """Estimate (xyz_m (3,), yaw_rad): the current experience plus odometry since it."""
        if self._current < 0:
            return self._start_xyz + _rotate_z(self._acc_xyz, np.float64(self._start_yaw)), \
                float(wrap_angle_rad(self._start_yaw + self._acc_yaw))
        i = self._current
        xyz = self._xyz[i] + _rotate_z(self._acc_xyz, self._yaw[i])
        return xyz, float(wrap_angle_rad(self._yaw[i] + self._acc_yaw))

    # --- growth ------------------------------------------------------------------------
    def _add_experience(self, xyz: np.ndarray, yaw: float, pc: np.ndarray, view_id: int) -> int:
        n = self._n
        self._xyz, self._yaw = _grow(self._xyz, n + 1), _grow(self._yaw, n + 1)
        self._pc, self._view = _grow(self._pc, n + 1), _grow(self._view, n + 1)
        self._path = _grow(self._path, n + 1)
        self._xyz[n], self._yaw[n], self._pc[n], self._view[n] = xyz, wrap_angle_rad(yaw), pc, view_id
        self._path[n] = self._path_m
        self._n = n + 1
        if self._index is not None:
            self._index.add(n, self._xyz[n])
        return n

    def _add_link(self, i: int, j: int) -> None:
        m = self._m
        for name in ("_from", "_to", "_dxyz", "_dyaw"):
            setattr(self, name, _grow(getattr(self, name), m + 1))
        self._from[m], self._to[m] = i, j
        self._dxyz[m], self._dyaw[m] = self._acc_xyz, wrap_angle_rad(self._acc_yaw)   # eq. (29)
        self._m = m + 1
        self._linked.add((min(i, j), max(i, j)))

    # --- the update --------------------------------------------------------------------
    def update(self, odometry_delta_xyz_m: Sequence[float], delta_yaw_rad: float,
               pose_cell_centroid: Sequence[float], view_id: int, heading_free: bool = False) -> ExpUpdate:
        """One frame: :meth:`integrate` the odometry, then :meth:`match` (eqs. 28-31)."""
        self.integrate(odometry_delta_xyz_m, delta_yaw_rad)
        return self.match(pose_cell_centroid, view_id, heading_free)

    def integrate(self, odometry_delta_xyz_m: Sequence[float], delta_yaw_rad: float) -> None:
        """Add one frame's odometry to the estimate (the current experience plus odometry).

        Parameters
        ----------
        odometry_delta_xyz_m : displacement over the frame in the level body frame at the
            start of the frame (e.g. the mean body velocity over the frame times its
            period), in m.
        delta_yaw_rad : yaw change over the frame, in rad.
        """
        delta = np.asarray(odometry_delta_xyz_m, dtype=np.float64).reshape(-1)
        if delta.shape != (3,) or not np.all(np.isfinite(delta)):
            raise InputError(f"experience map: odometry_delta_xyz_m must be 3 finite values, got {odometry_delta_xyz_m!r}")
        if not math.isfinite(delta_yaw_rad):
            raise InputError(f"experience map: delta_yaw_rad must be finite, got {delta_yaw_rad!r}")
        # integrate in the frame of the current experience; the midpoint yaw makes a
        # turn made while moving bend the step by half its angle
        mid = np.float64(self._acc_yaw + 0.5 * delta_yaw_rad)
        self._acc_xyz = self._acc_xyz + _rotate_z(delta, mid)
        self._acc_yaw += float(delta_yaw_rad)
        self._path_m += float(np.linalg.norm(delta))

    def match(self, pose_cell_centroid: Sequence[float], view_id, heading_free: bool = False,
              heading_offset_rad=0.0, view_distance=None) -> ExpUpdate:
        """Score the current (P, V) against every experience (eq. 28); create, move or close.

        Parameters
        ----------
        pose_cell_centroid : centroid(s) of the pose-cell packet(s), in cells, one per axis
            of ``grid_shape_cells``.
        view_id : the view cell (template) of this frame, or every template the frame
            matches (:attr:`slam.local_view.ViewResult.matches`, the best first): |V_i - V_j|
            is 0 for an experience of any of them (docs/design.md#look-alike-views). A new
            experience takes the first.
        heading_free : the view is heading-invariant (down templates): the heading axis
            (``heading_axis``) is left out of |P_i - P_j|, and a loop closure takes the
            heading from the view instead of the experience.
        heading_offset_rad : with ``heading_free``: how far the estimated heading is off
            now relative to when the view's template was learnt (the bearing shift of the
            match, :attr:`slam.local_view.ViewResult.heading_offset_rad`). A closure
            corrects the estimate's heading by it, and its link carries it to the map. With
            several view ids: one offset per id (NaN: none measured, taken as 0), and a
            closure takes the one of the experience's view.
        view_distance : with several view ids: |V_i - V_j| of eq. (28) for an experience of
            each (in [0, 1]; default 0): a graded view cell, the frame's difference from
            the template over the largest a match may have.

        A closure snaps the position onto the experience in x and y and keeps the height:
        the height comes from the altimeter, and the link carries the map's height
        difference, so relaxation never pulls an altitude across a difference the views
        cannot see.
        """
        pc = np.asarray(pose_cell_centroid, dtype=np.float64).reshape(-1)
        if pc.shape != self.grid_shape_cells.shape or not np.all(np.isfinite(pc)):
            raise InputError(f"experience map: pose_cell_centroid must be {self.grid_shape_cells.size} finite "
                             f"values, got {pose_cell_centroid!r}")
        views = _view_ids(view_id)
        offsets = _heading_offsets(heading_offset_rad, views.size)
        vdist = np.zeros(views.size) if view_distance is None else np.asarray(view_distance, dtype=np.float64)
        if vdist.shape != views.shape or not np.all((vdist >= 0) & (vdist <= 1)):
            raise InputError(f"experience map: view_distance must be {views.size} values in [0, 1], got {view_distance!r}")
        view_id = int(views[0])
        heading_free = bool(heading_free) and self.heading_axis is not None
        self.last_scored = self.last_examined = 0

        if self._n == 0:
            xyz, yaw = self.current_pose()
            self._current = self._add_experience(xyz, yaw, pc, view_id)
            self._acc_xyz, self._acc_yaw = np.zeros(3), 0.0
            return ExpUpdate(self._current, True, False, math.inf)

        p = self.params
        here, here_yaw = self.current_pose()
        best, best_score = self._best_match(here, pc, views, vdist, heading_free)
        created = closure = False
        if best_score >= p.s_max:
            # eq. (30): p^i + delta p^ij (the new experience is e_j, docs/errata.md#eq-30)
            new = self._add_experience(here, here_yaw, pc, view_id)
            self._add_link(self._current, new)
            self._current, created = new, True
            self._acc_xyz, self._acc_yaw = np.zeros(3), 0.0
        elif best != self._current:
            key = (min(best, self._current), max(best, self._current))
            loop_m = self._path_m - self._path[best]
            if key not in self._linked and loop_m >= p.min_loop_length_m:
                seen = np.flatnonzero(views == self._view[best])
                self._close_loop(best, here, here_yaw, heading_free, float(offsets[seen[0]]) if seen.size else 0.0)
                closure = True
            else:
                # moving along a known link (hovering, turning on the spot), or back to a
                # place of the last min_loop_length_m, keeps the odometry:
                # re-express it from the new experience instead of snapping onto it, or the
                # estimate loses every turn smaller than a pose cell (T4's corners: 90 deg lost)
                self._acc_xyz = _rotate_z(here - self._xyz[best], np.float64(-self._yaw[best]))
                self._acc_yaw = float(wrap_angle_rad(here_yaw - self._yaw[best]))
            self._current = best
        if closure or (self.loop_closures and p.relaxation_loops):
            # without a cycle every link is satisfied by construction: nothing to relax
            self.relax_bounded(p.relaxation_loops)
        return ExpUpdate(self._current, created, closure, best_score)

    def _best_match(self, here: np.ndarray, pc: np.ndarray, views: np.ndarray, vdist: np.ndarray,
                    heading_free: bool) -> tuple[int, float]:
        """The candidate (:meth:`_candidates`) of least S (eq. 28) and its S; (-1, inf) when
        there is none."""
        p = self.params
        cand = self._candidates(here)
        self.last_scored = int(cand.size)
        if not cand.size:
            return -1, math.inf
        axes = self._place_axes if heading_free else slice(None)
        dist = torus_distance_cells(self._pc[cand][:, axes], pc[None, axes], self.grid_shape_cells[axes])
        # |V_i - V_j|: 1 for a view the frame does not match, else its graded distance
        order = np.argsort(views, kind="stable")
        pos = np.clip(np.searchsorted(views[order], self._view[cand]), 0, views.size - 1)
        hit = views[order][pos] == self._view[cand]
        vterm = np.where(hit, vdist[order][pos], 1.0)
        score = p.mu_p * dist + p.mu_v * vterm                                           # eq. (28)
        k = int(np.argmin(score))
        return int(cand[k]), float(score[k])

    def _close_loop(self, best: int, here: np.ndarray, here_yaw: float, heading_free: bool,
                    heading_offset_rad: float) -> None:
        """A loop closure from the current experience onto ``best``: the link (eq. 29), and
        the estimate snapped onto ``best`` in x and y (heading: see :meth:`match`)."""
        i = self._current
        if heading_free:
            # the link carries the map's heading difference plus the drift the view saw
            self._acc_yaw = float(wrap_angle_rad(self._yaw[best] - self._yaw[i] + heading_offset_rad))
            new_yaw = here_yaw - heading_offset_rad
        else:
            new_yaw = float(self._yaw[best])
        # and the map's height difference: a closure does not move heights
        self._acc_xyz = np.array([self._acc_xyz[0], self._acc_xyz[1], self._xyz[best, 2] - self._xyz[i, 2]])
        self._add_link(i, best)
        self.loop_closures += 1
        # the estimate snaps onto the experience in x and y, keeps its height
        self._acc_xyz = np.array([0.0, 0.0, here[2] - self._xyz[best, 2]])
        self._acc_yaw = float(wrap_angle_rad(new_yaw - self._yaw[best]))

    def correct_heading(self, offset_rad: float, gain: float) -> None:
        """Turn the estimate's heading by -gain x offset (a familiar down view measured the
        heading error ``offset_rad`` relative to its template's, docs/design.md#heading-from-views)."""
        if not (math.isfinite(offset_rad) and math.isfinite(gain)):
            raise InputError(f"experience map: heading correction must be finite, got {offset_rad!r}, {gain!r}")
        self._acc_yaw -= gain * float(offset_rad)

    def _candidates(self, here: np.ndarray) -> np.ndarray:
        """Experiences that can match: within max_match_distance_m of the estimate, in
        increasing order. With the index, only the experiences of the grid cells near the
        estimate are measured (:class:`_GridIndex`); without it (``spatial_index=False``,
        the plain search) every experience; the same test on the same positions, so the
        same candidates."""
        gate = self.params.max_match_distance_m
        if self._index is not None:
            near = self._index.near(here)
            self.last_examined = int(near.size)
            d = np.linalg.norm(self._xyz[near] - here[None, :], axis=1)
            return near[d <= gate]
        n = self._n
        self.last_examined = n
        if not math.isfinite(gate):
            return np.arange(n)
        d = np.linalg.norm(self._xyz[:n] - here[None, :], axis=1)
        return np.flatnonzero(d <= gate)

    def relax_bounded(self, loops: int) -> None:
        """A frame's relaxation at a bounded rate, ``relaxation_max_link_updates`` link
        updates a frame on average: ``loops`` iterations over every link (:meth:`relax`)
        where that is within the bound, as many whole iterations as fit where one is, and
        one iteration every ceil(links / bound) frames where not even one fits. Always whole
        iterations of eq. (31), so the map relaxes towards the same fixed point, more slowly
        in frames when it is large; ``last_link_updates`` is the frame's work."""
        m, budget = self._m, self.params.relaxation_max_link_updates
        self.last_link_updates = 0
        if m == 0 or loops <= 0:
            return
        if m <= budget:
            k = min(loops, budget // m)
        else:
            self._relax_wait += 1
            if self._relax_wait < -(-m // budget):
                return
            self._relax_wait, k = 0, 1
        self.relax(k)
        self.last_link_updates = k * m

    def relax(self, loops: int, reference: bool = False) -> None:
        """Run ``loops`` simultaneous iterations of eq. (31) over every link, both ends.

        Compiled (:func:`slam._relax_numba.relax_loops`); ``reference`` runs the numpy form
        (:func:`relax_reference`), which gives the same map bit for bit (tested)."""
        m, n = self._m, self._n
        if m == 0 or loops <= 0:
            return
        a, b = self._from[:m], self._to[:m]
        alpha = self.params.correction_rate
        if self.params.normalise_by_links:
            deg = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
            gain = alpha / np.maximum(deg, 1)
        else:
            gain = np.full(n, alpha)
        if self.params.anchor_first_experience:
            gain[0] = 0.0
        xyz, yaw = self._xyz[:n], self._yaw[:n]
        if reference:
            relax_reference(int(loops), a, b, self._dxyz[:m], self._dyaw[:m], gain, xyz, yaw)
        else:
            from ._relax_numba import relax_loops

            relax_loops(int(loops), a, b, self._dxyz[:m], self._dyaw[:m], gain, xyz, yaw)
        if self._index is not None:
            self._index.moved(xyz)

    # --- output ------------------------------------------------------------------------
    def to_csv(self, path) -> Any:
        """Write the experiences (id, x_m, y_m, z_m, yaw_rad, view_id, pc_0..) atomically."""
        d = self.grid_shape_cells.size
        header = ["id", "x_m", "y_m", "z_m", "yaw_rad", "view_id"] + [f"pc_{k}_cells" for k in range(d)]
        lines = [",".join(header)]
        for i in range(self._n):
            x, y, z = self._xyz[i]
            row = [str(i), repr(float(x)), repr(float(y)), repr(float(z)), repr(float(self._yaw[i])),
                   str(int(self._view[i]))] + [repr(float(v)) for v in self._pc[i]]
            lines.append(",".join(row))
        return atomic_write_text(path, "\n".join(lines) + "\n")

    def links_to_csv(self, path) -> Any:
        """Write the links (from_id, to_id, dx_m, dy_m, dz_m, dyaw_rad) atomically."""
        lines = ["from_id,to_id,dx_m,dy_m,dz_m,dyaw_rad"]
        for k in range(self._m):
            dx, dy, dz = self._dxyz[k]
            lines.append(f"{self._from[k]},{self._to[k]},{float(dx)!r},{float(dy)!r},{float(dz)!r},"
                         f"{float(self._dyaw[k])!r}")
        return atomic_write_text(path, "\n".join(lines) + "\n")
