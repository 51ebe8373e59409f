"""Local view cells: view templates from the image intensity profile (paper Section 4).

A frame becomes a template: the column-mean intensity profile of the grayscale image
(optionally of a band of rows), area-averaged to ``profile_width_px`` columns and
normalised to a fixed mean, so that a global change of brightness does not make a new
place. The profile is compared with every stored template over a small range of pixel
shifts by the mean absolute difference over the overlap, and the best template is

    k_m = argmin_k min_s f(s, I^j, I^k)                                  # eq. (13)

If the best difference exceeds ``new_template_threshold`` the profile is stored as a new
template (a new view cell). The view-cell activity V is ``activity_peak`` for the cell of
this frame and decays geometrically for the others.

With the downward camera (``camera = "down"``, or ``"auto"`` when the flight recorded it)
a template is a ring patch instead: the ground below the drone sampled on ``ring_count``
rings around the body's nadir and ``bearing_count`` bearings measured from world east,
the image turned by the estimated heading (:func:`ring_patch`). Eq. (13) then matches
by the mean absolute difference over the whole patch, at circular shifts of up to
``bearing_shift_range`` bearings (:func:`match_ring_patch`): the shifts absorb the error
of the estimated heading, as the column shifts absorb a small rotation of the front
camera. Why the down camera, and how its thresholds were chosen:
docs/design.md#down-camera-views.

References
----------
Pirozzo et al. 2025, Section 4, eq. (13); Ball et al. 2013 (OpenRatSLAM), LocalViewMatch:
the shifted-overlap comparison and the profile normalisation follow its conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, NamedTuple

import numpy as np

from hwsim.support import ParameterError, params_from_mapping

from .errors import InputError
from .world import DOWN_CAMERA, CameraParams

__all__ = ["LocalViewParams", "ViewResult", "LocalView", "intensity_profile", "match_profile", "ring_patch",
           "match_ring_patch", "refine_shift", "nadir_centred", "VIEW_CAMERAS"]

VIEW_CAMERAS = ("auto", "front", "down")


#: largest size along one axis of a template, in samples (columns, rings, bearings)
MAX_TEMPLATE_SIZE = 4096


@dataclass(frozen=True)
class LocalViewParams:
    """Local view cells (paper Section 4, eq. 13); the down camera: docs/design.md#down-camera-views.

    Attributes
    ----------
    profile_width_px : front templates: columns of a profile (the image area-averaged down
        to them), an integer in [2, 4096].
    shift_range_px : front templates: the largest shift tried each way (eq. 13's s), in
        template columns, in [0, profile_width_px // 2] (half the profile must overlap).
    new_template_threshold : front templates: the difference (eq. 13's f, in units of the
        normalised profile) above which a frame makes a new template, > 0; 0.015, about a
        template a second and a half on T4.
    profile_mean : the mean a template is scaled to, so that a change of brightness makes
        no new place, >= 0 (0: intensity / 255 unscaled).
    row_start_frac, row_stop_frac : front templates: the band of image rows used, as
        fractions of the height, 0 <= start < stop <= 1; the whole image.
    activity_peak : view-cell activity V of the frame's cell, > 0.
    activity_decay : factor on every other cell's activity each frame, in [0, 1); 0: one-hot.
    camera : the camera that makes templates: "front" (column profiles), "down" (ring
        patches; a flight without down frames is an error) or "auto" (down when the flight
        recorded it: the ground looks the same whichever way the drone faces).
    ring_count, bearing_count : rings (>= 1) and bearings (>= 4) of a down template,
        integers; 8 x 72, bearings of 5 degrees.
    ring_radius_frac : radius of the outer ring, a fraction of half the image height, in
        (0, 1]; 0.85 keeps the disc in the image at 4 m, the nadir 13 px behind its centre.
    ring_samples : samples per cell along each of radius and bearing (area average), >= 1.
    bearing_shift_range : down templates: the largest circular shift tried each way (eq.
        13's s), in bearings, in [0, bearing_count // 2]; 6 (30 degrees) is far more than
        the gyroscope's heading error over a flight (docs/design.md#heading-from-views).
    down_template_threshold : ``new_template_threshold`` of down templates, > 0; 0.022 lies
        above a place seen again and below places 1-2.5 m apart at the 4 m cruise height
        (docs/design.md#down-camera-views).
    heading_height_tolerance : guard: a down view measures heading only against a template
        seen from a height within this fraction of the present one (docs/design.md#heading-from-views).
    heading_max_difference : guard: ... and only from a match this close (eq. 13's f).
    heading_min_rise : guard: ... whose f rises by at least this fraction of itself one
        bearing either side of the best shift (a flat curve has no bearing).
    match_threshold_ratio : a template is one of a familiar view's matches for the map
        (:attr:`ViewResult.matches`) within this many times the threshold, >= 1; 1.5: at 1
        a place's own template often fell out of its matches (docs/design.md#look-alike-views).
    """

    profile_width_px: int = 60
    shift_range_px: int = 4
    new_template_threshold: float = 0.015
    profile_mean: float = 0.4
    row_start_frac: float = 0.0
    row_stop_frac: float = 1.0
    activity_peak: float = 1.0
    activity_decay: float = 0.0
    camera: str = "auto"
    ring_count: int = 8
    bearing_count: int = 72
    ring_radius_frac: float = 0.85
    ring_samples: int = 3
    bearing_shift_range: int = 6
    down_template_threshold: float = 0.022
    heading_height_tolerance: float = 0.1
    heading_max_difference: float = 0.016
    heading_min_rise: float = 0.1
    match_threshold_ratio: float = 1.5

    def __post_init__(self) -> None:
        name = type(self).__name__
        if self.camera not in VIEW_CAMERAS:
            raise ParameterError(f"{name}.camera: expected one of {', '.join(map(repr, VIEW_CAMERAS))}, "
                                 f"got {self.camera!r}")
        for f in fields(self):
            if f.name == "camera":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"{name}.{f.name}: expected a finite number, got {value!r}")
        for key in ("profile_width_px", "shift_range_px", "ring_count", "bearing_count", "ring_samples",
                    "bearing_shift_range"):
            value = getattr(self, key)
            if value != int(value):
                raise ParameterError(f"{name}.{key}: expected an integer, got {value!r}")
            if value > MAX_TEMPLATE_SIZE:
                # a template is a few hundred numbers; one of more than MAX_TEMPLATE_SIZE
                # along an axis is a typo, and would not fit in memory
                raise ParameterError(f"{name}.{key}: must be <= {MAX_TEMPLATE_SIZE}, got {value!r}")
            object.__setattr__(self, key, int(value))
        if self.profile_width_px < 2:
            raise ParameterError(f"{name}.profile_width_px: must be >= 2, got {self.profile_width_px}")
        # at least half the profile must overlap at the largest shift, or the mean
        # difference is taken over too few columns to mean anything
        if not 0 <= self.shift_range_px <= self.profile_width_px // 2:
            raise ParameterError(f"{name}.shift_range_px: must be in [0, profile_width_px // 2 = "
                                 f"{self.profile_width_px // 2}], got {self.shift_range_px}")
        if not self.new_template_threshold > 0:
            raise ParameterError(f"{name}.new_template_threshold: must be > 0, got {self.new_template_threshold!r}")
        if not self.profile_mean >= 0:
            raise ParameterError(f"{name}.profile_mean: must be >= 0, got {self.profile_mean!r}")
        if not 0.0 <= self.row_start_frac < self.row_stop_frac <= 1.0:
            raise ParameterError(f"{name}.row_start_frac, row_stop_frac: need 0 <= start < stop <= 1, got "
                                 f"{self.row_start_frac!r}, {self.row_stop_frac!r}")
        for key in ("ring_count", "ring_samples"):
            if getattr(self, key) < 1:
                raise ParameterError(f"{name}.{key}: must be >= 1, got {getattr(self, key)}")
        if self.bearing_count < 4:
            raise ParameterError(f"{name}.bearing_count: must be >= 4, got {self.bearing_count}")
        if not 0 <= self.bearing_shift_range <= self.bearing_count // 2:
            raise ParameterError(f"{name}.bearing_shift_range: must be in [0, bearing_count // 2 = "
                                 f"{self.bearing_count // 2}], got {self.bearing_shift_range}")
        if not 0 < self.ring_radius_frac <= 1:
            raise ParameterError(f"{name}.ring_radius_frac: must be in (0, 1], got {self.ring_radius_frac!r}")
        if not self.down_template_threshold > 0:
            raise ParameterError(f"{name}.down_template_threshold: must be > 0, got "
                                 f"{self.down_template_threshold!r}")
        if not self.match_threshold_ratio >= 1:
            raise ParameterError(f"{name}.match_threshold_ratio: must be >= 1, got {self.match_threshold_ratio!r}")
        if not self.activity_peak > 0:
            raise ParameterError(f"{name}.activity_peak: must be > 0, got {self.activity_peak!r}")
        if not 0.0 <= self.activity_decay < 1.0:
            raise ParameterError(f"{name}.activity_decay: must be in [0, 1), got {self.activity_decay!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "") -> "LocalViewParams":
        """From a TOML table; unknown keys and bad values are errors naming the key."""
        return params_from_mapping(cls, data, source)


class ViewResult(NamedTuple):
    """What the local view made of one frame.

    template_id : the matched or the new template (= view cell index).
    is_new : a new template was stored for this frame.
    difference : best mean absolute difference (eq. 13), inf for the first frame.
    shift_px : shift of the best match in template columns (bearings, for down views); the
        current profile equals the template moved right by ``shift_px``.
    activity : view-cell activity V, one value per template (a copy).
    heading_offset_rad : down views: the bearing shift refined to a fraction of a bearing
        (the apex of the V through the differences at the best shift and its neighbours,
        :func:`refine_shift`), as an angle: how far the estimated heading is off now,
        relative to its error when the template was learnt
        (docs/design.md#heading-from-views); 0 for front views. Measured against the best
        match among the templates learnt as new where that match measures one, else
        against the best match (a template of :meth:`LocalView.learn_last`,
        docs/design.md#views-of-this-place).
    heading_measured : the offset was measured (a familiar down view centred on the nadir).
    heading_template_id : the template the offset was measured against (-1 if none).
    matches : every template the frame matches (difference within the threshold that makes
        a view familiar), best first; a new view: its new template only. In a repetitive
        world a place looks like others a ground period away, and the best of eq. (13) is
        any of them: the loop picks among the matches by the packet and the map
        (docs/design.md#look-alike-views).
    match_offsets_rad : down views: the heading offset measured against each of
        ``matches`` (as ``heading_offset_rad`` for the best), NaN where none is measured.
    match_differences : eq. (13)'s difference of each of ``matches``.
    match_limit : the widest difference a match may have (``match_threshold_ratio`` times
        the threshold).
    close_matches : how many of ``matches`` (the first) lie within the threshold itself;
        the others within ``match_threshold_ratio`` times it.
    """

    template_id: int
    is_new: bool
    difference: float
    shift_px: int
    activity: np.ndarray
    heading_offset_rad: float = 0.0
    heading_measured: bool = False
    matches: np.ndarray = np.zeros(0, dtype=np.int64)
    match_offsets_rad: np.ndarray = np.zeros(0)
    close_matches: int = 0
    match_differences: np.ndarray = np.zeros(0)
    match_limit: float = math.inf
    heading_template_id: int = -1

    def match_view_distances(self) -> np.ndarray:
        """|V_i - V_j| of eq. (28) for an experience of each of ``matches``: the difference
        over ``match_limit``, the widest a match may have (0 for the same image, 1 at the
        edge; docs/design.md#look-alike-views). A new view: 0 for its own template."""
        if self.is_new:
            return np.zeros(self.matches.size)
        return np.clip(self.match_differences / self.match_limit, 0.0, 1.0)


def _check_image(image: Any, min_width_px: int) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise InputError(f"local view: expected a numpy image, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InputError(f"local view: expected a uint8 grayscale image, got dtype {image.dtype}")
    if image.ndim != 2:
        raise InputError(f"local view: expected a 2-D (height, width) image, got shape {image.shape}")
    if image.size == 0:
        raise InputError(f"local view: empty image, shape {image.shape}")
    if image.shape[1] < min_width_px:
        raise InputError(f"local view: image {image.shape[1]} px wide is narrower than the "
                         f"{min_width_px}-column profile")
    return image


def intensity_profile(image: np.ndarray, params: LocalViewParams = LocalViewParams()) -> np.ndarray:
    """Normalised column-mean intensity profile (profile_width_px,) of a uint8 image."""
    img = _check_image(image, params.profile_width_px)
    h, w = img.shape
    r0 = int(math.floor(params.row_start_frac * h))
    r1 = max(r0 + 1, int(math.ceil(params.row_stop_frac * h)))
    columns = img[r0:r1].mean(axis=0, dtype=np.float64) / 255.0
    # area average onto profile_width_px bins with integer edges, so that a shift of the
    # image by a whole number of bins shifts the profile exactly
    edges = np.round(np.linspace(0.0, w, params.profile_width_px + 1)).astype(np.intp)
    sums = np.add.reduceat(columns, edges[:-1])
    return _normalised(sums / np.diff(edges), params.profile_mean)


def _shift_windows(width: int, shift_range: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index of the template column read at each (shift, column), its validity and counts."""
    shifts = np.arange(-shift_range, shift_range + 1)
    idx = np.arange(width)[None, :] - shifts[:, None]          # current[i] ~ template[i - s]
    valid = (idx >= 0) & (idx < width)
    return shifts, np.clip(idx, 0, width - 1), valid


def match_profile(profile: np.ndarray, templates: np.ndarray, shift_range_px: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Best difference and shift of ``profile`` (w,) against each template of (n, w).

    The difference at shift s is the mean absolute difference over the overlapping
    columns (eq. 13's f); returns (min over s of f, argmin s) per template.
    """
    templates = np.asarray(templates, dtype=np.float64)
    n, w = templates.shape
    if n == 0:
        return np.empty(0), np.empty(0, dtype=np.intp)
    shifts, idx, valid = _shift_windows(w, shift_range_px)
    # (n, shifts, w): every template read at every shift at once
    diff = np.abs(templates[:, idx] - profile[None, None, :])
    mad = np.where(valid[None], diff, 0.0).sum(axis=2) / valid.sum(axis=1)[None, :]
    best = np.argmin(mad, axis=1)
    return mad[np.arange(n), best], shifts[best]


def _nadir_px(height_m: float, image_shape: tuple[int, int], camera: CameraParams,
              params: LocalViewParams) -> tuple[float, float, float]:
    """Where the body's nadir lies in a down image, (u, v) = (c_x + f m_y / h, c_y + f m_x / h)
    for a camera mounted at (m_x, m_y, m_z) at height h = height_m + m_z (f the focal length
    in px), and the radius of the outer ring: (u, v, rho_max) in px."""
    h_px, w_px = image_shape
    f = 0.5 * w_px / math.tan(math.radians(camera.hfov_deg) / 2.0)
    cx, cy = (w_px - 1) / 2.0, (h_px - 1) / 2.0
    mx, my, mz = camera.mount_xyz_m
    height = max(height_m + mz, 1e-3)
    rho_max = params.ring_radius_frac * min(cx, cy)
    return cx + f * my / height, cy + f * mx / height, rho_max


def nadir_centred(height_m: float, image_shape: tuple[int, int], camera: CameraParams = DOWN_CAMERA,
                  params: LocalViewParams = LocalViewParams()) -> bool:
    """Whether the rings of :func:`ring_patch` are centred on the body's nadir at this height
    (below it the nadir leaves the disc's reach and the centre stops at the border: the
    patch then turns about the wrong point, and its bearing shift is no heading)."""
    h_px, w_px = image_shape
    u, v, rho_max = _nadir_px(height_m, image_shape, camera, params)
    return bool(rho_max <= u <= w_px - 1 - rho_max and rho_max <= v <= h_px - 1 - rho_max)


def _normalised(template: np.ndarray, profile_mean: float) -> np.ndarray:
    """``template`` scaled in place to mean ``profile_mean`` (not if 0, nor a black frame:
    it has no shape to normalise)."""
    if profile_mean > 0:
        mean = template.mean()
        if mean > 0:
            template *= profile_mean / mean
    return template


def ring_patch(image: np.ndarray, yaw_rad: float, height_m: float, camera: CameraParams = DOWN_CAMERA,
               params: LocalViewParams = LocalViewParams()) -> np.ndarray:
    """Down template (ring_count, bearing_count): the ground around the nadir, world-aligned.

    ``camera`` looks straight down with the image top forward (Hector's downward camera,
    :data:`slam.world.DOWN_CAMERA`); ``yaw_rad`` and ``height_m`` (above the ground at
    z = 0) are the estimate's, never the ground truth. The rings are centred on the
    body's nadir, (u, v) = (c_x + f m_y / h, c_y + f m_x / h) for a camera mounted at
    (m_x, m_y, m_z) at height h = height_m + m_z, kept far enough from the border for the
    outer ring (at low height the nadir leaves the image and the centre stops at the
    border). Bearing phi (from world east, counter-clockwise) is at body angle
    phi - yaw, drawn at (u - rho sin, v - rho cos) of it. Each cell is the mean of
    ring_samples^2 bilinear samples; the patch is normalised to mean
    ``profile_mean`` like a front profile.
    """
    img = _check_image(image, 2)
    if not (math.isfinite(yaw_rad) and math.isfinite(height_m)):
        raise InputError(f"local view: estimated heading and height must be finite, got {yaw_rad!r}, {height_m!r}")
    h_px, w_px = img.shape
    p = params
    u_nadir, v_nadir, rho_max = _nadir_px(height_m, img.shape, camera, p)
    u0 = min(max(u_nadir, rho_max), w_px - 1 - rho_max)
    v0 = min(max(v_nadir, rho_max), h_px - 1 - rho_max)
    k = p.ring_samples
    rho = (np.arange(p.ring_count * k) + 0.5) * (rho_max / (p.ring_count * k))
    body = (np.arange(p.bearing_count * k) + 0.5) * (2.0 * math.pi / (p.bearing_count * k)) - yaw_rad
    u = u0 - rho[:, None] * np.sin(body)[None, :]
    v = v0 - rho[:, None] * np.cos(body)[None, :]
    # bilinear: the ground texture is finer than 2 px at 4 m, and nearest-pixel samples
    # of a turned image alias (a 90 degree turn: 0.011 against 0.005 here)
    ui, vi = np.floor(u).astype(np.intp), np.floor(v).astype(np.intp)
    fu, fv = u - ui, v - vi
    ui1, vi1 = np.minimum(ui + 1, w_px - 1), np.minimum(vi + 1, h_px - 1)
    g = img.astype(np.float64) / 255.0
    samples = ((1 - fv) * ((1 - fu) * g[vi, ui] + fu * g[vi, ui1])
               + fv * ((1 - fu) * g[vi1, ui] + fu * g[vi1, ui1]))
    return _normalised(samples.reshape(p.ring_count, k, p.bearing_count, k).mean(axis=(1, 3)), p.profile_mean)


def match_ring_patch(patch: np.ndarray, templates: np.ndarray, shift_range: int, with_curve: bool = False):
    """Best difference and shift of a down template (r, b) against each of (n, r, b).

    eq. (13) with circular shifts over bearings: f(s) is the mean absolute difference of
    the whole patch and the template turned by s bearings (the current patch equals the
    template rolled by ``shift``); returns (min over s of f, argmin s) per template, and
    with ``with_curve`` also f at every shift (n, 2 shift_range + 1).
    """
    templates = np.asarray(templates, dtype=np.float64)
    n = templates.shape[0]
    shifts = np.arange(-shift_range, shift_range + 1)
    if n == 0:
        empty = (np.empty(0), np.empty(0, dtype=np.intp))
        return (*empty, np.empty((0, shifts.size))) if with_curve else empty
    mad = np.empty((n, shifts.size))
    for j, s in enumerate(shifts):
        mad[:, j] = np.abs(np.roll(templates, int(s), axis=2) - patch[None]).mean(axis=(1, 2))   # eq. (13)'s f
    best = np.argmin(mad, axis=1)
    if with_curve:
        return mad[np.arange(n), best], shifts[best], mad
    return mad[np.arange(n), best], shifts[best]


def refine_shift(curve: np.ndarray, best_index: int) -> float:
    """Sub-sample position of a minimum of a mean-absolute-difference curve: the apex of the
    symmetric V through the curve at ``best_index`` and its two neighbours (an L1 cost is
    V-shaped near its minimum, where a parabola would pull the estimate towards the
    sample); 0 at the ends of the curve."""
    if not 0 < best_index < curve.size - 1:
        return 0.0
    m, c, p = curve[best_index - 1], curve[best_index], curve[best_index + 1]
    rise = max(m, p) - c
    return float(0.5 * (m - p) / rise) if rise > 0 else 0.0


class LocalView:
    """The view cells: a growing store of templates and their activity vector V.

    One kind of template per instance: front column profiles (:meth:`observe`) or, when
    ``down_camera`` is given, down ring patches (:meth:`observe_down`).
    """

    def __init__(self, params: LocalViewParams = LocalViewParams(), down_camera: CameraParams | None = None,
                 prune: bool = True) -> None:
        self.params = params
        self.down_camera = down_camera
        # down views: compare only the templates that the rings' sorted values do not rule out
        # (:meth:`match_down`); False compares every template (the same result, tested)
        self.prune = bool(prune)
        size = params.ring_count * params.bearing_count if down_camera is not None else params.profile_width_px
        self._templates = np.empty((16, size), dtype=np.float64)
        self._n = 0
        self._activity = np.empty(16, dtype=np.float64)
        self._height = np.empty(16, dtype=np.float64)   # height each down template was seen from
        self.last_scored = 0   # templates compared by the last observation (eq. 13, at every shift)
        self._sorted = np.empty((16, size), dtype=np.float64)   # down templates, each ring's values sorted
        # a template learnt as new (True) or by learn_last (False: a heading reference of last resort)
        self._reference = np.empty(16, dtype=bool)
        self._last: tuple[np.ndarray, float] | None = None   # the last frame's template and height (learn_last)

    @property
    def n_templates(self) -> int:
        """Number of stored templates (view cells)."""
        return self._n

    @property
    def templates(self) -> np.ndarray:
        """Stored templates (n_templates, size), read-only view: profile_width_px columns, or
        ring_count * bearing_count values (row-major, rings by bearings) for down templates."""
        view = self._templates[: self._n]
        view.flags.writeable = False
        return view

    @property
    def activity(self) -> np.ndarray:
        """View-cell activity V (n_templates,), a copy."""
        return self._activity[: self._n].copy()

    @property
    def template_heights_m(self) -> np.ndarray:
        """The height each template was seen from (n_templates,), in m (NaN for front
        templates), a copy."""
        return self._height[: self._n].copy()

    @property
    def learnt_as_new(self) -> np.ndarray:
        """Whether each template was learnt as new (True) or by :meth:`learn_last` (False: a
        heading reference of last resort, docs/design.md#views-of-this-place), a copy."""
        return self._reference[: self._n].copy()

    def add_template(self, template: np.ndarray, height_m: float = math.nan, learnt_as_new: bool = True) -> int:
        """Store ``template`` (a profile, or a flattened ring patch) as a new view cell, seen
        from ``height_m``; returns its id. :meth:`observe`, :meth:`observe_down` and
        :meth:`learn_last` store theirs this way."""
        size = self._templates.shape[1]
        profile = np.asarray(template, dtype=np.float64).reshape(-1)
        if profile.size != size or not np.all(np.isfinite(profile)):
            raise InputError(f"local view: a template is {size} finite values, got shape {np.shape(template)}")
        if self._n == self._templates.shape[0]:
            # double the capacity: amortised O(1) growth without per-template objects
            self._templates = np.concatenate([self._templates, np.empty_like(self._templates)])
            self._activity = np.concatenate([self._activity, np.zeros_like(self._activity)])
            self._height = np.concatenate([self._height, np.empty_like(self._height)])
            self._sorted = np.concatenate([self._sorted, np.empty_like(self._sorted)])
            self._reference = np.concatenate([self._reference, np.empty_like(self._reference)])
        self._templates[self._n] = profile
        if self.down_camera is not None:
            p = self.params
            self._sorted[self._n] = np.sort(profile.reshape(p.ring_count, p.bearing_count), axis=1).ravel()
        self._activity[self._n] = 0.0
        self._height[self._n] = height_m
        self._reference[self._n] = bool(learnt_as_new)
        self._n += 1
        return self._n - 1

    @property
    def heading_invariant(self) -> bool:
        """True for down templates: they are world-aligned, so a match says nothing of heading."""
        return self.down_camera is not None

    def observe(self, image: np.ndarray) -> ViewResult:
        """Match one grayscale uint8 front frame, store a new template if none is close (eq. 13)."""
        p = self.params
        if self.down_camera is not None:
            raise InputError("local view: this view takes down frames (observe_down)")
        profile = intensity_profile(image, p)
        self._last = (profile, math.nan)
        self.last_scored = self._n
        diffs, shifts = match_profile(profile, self._templates[: self._n], p.shift_range_px)
        return self._decide(profile, diffs, shifts, p.new_template_threshold)

    def observe_down(self, image: np.ndarray, yaw_rad: float, height_m: float) -> ViewResult:
        """Match one down frame at the estimated heading and height (eq. 13 on ring patches)."""
        p = self.params
        if self.down_camera is None:
            raise InputError("local view: this view takes front frames (observe); give down_camera")
        patch = ring_patch(image, yaw_rad, height_m, self.down_camera, p)
        self._last = (patch.ravel(), float(height_m))
        diffs, shifts, curves = self.match_down(patch, p.match_threshold_ratio * p.down_template_threshold)
        view = self._decide(patch.ravel(), diffs, shifts, p.down_template_threshold, height_m)
        if view.is_new:
            return view
        centred = nadir_centred(height_m, image.shape, self.down_camera, p)
        offsets = np.array([self._heading_offset(j, diffs, shifts, curves, height_m) if centred else math.nan
                            for j in view.matches])
        view = view._replace(match_offsets_rad=offsets)
        # the heading: the best match among the templates learnt as new, where it measures
        # one; else the best match (one learnt by learn_last measures the error relative to
        # its own, already corrected: a reference of last resort, e.g. through a hover,
        # docs/design.md#views-of-this-place)
        ref = np.flatnonzero(self._reference[view.matches])
        if ref.size and math.isfinite(offsets[ref[0]]):
            return view._replace(heading_offset_rad=float(offsets[ref[0]]), heading_measured=True,
                                 heading_template_id=int(view.matches[ref[0]]))
        if not math.isfinite(offsets[0]):
            return view
        return view._replace(heading_offset_rad=float(offsets[0]), heading_measured=True,
                             heading_template_id=int(view.matches[0]))

    def learn_last(self, view: ViewResult) -> ViewResult:
        """Store the last observed frame's template as a new view cell, though it matched
        (``view``, what :meth:`observe_down` or :meth:`observe` made of it): the loop's call
        for a familiar view whose templates all belong to other places
        (:attr:`slam.run_config.RatSlamParams.learn_views_here`). Returns the frame's
        ViewResult as a new view (its template the only match, the most active cell) that
        keeps the heading offset measured against the look-alike: the ground's pattern is
        world-aligned, so a look-alike's bearing shift measures the heading as well as the
        place's own template would. The template is a heading reference only where no
        template learnt as new measures one (:attr:`ViewResult.heading_offset_rad`):
        matched later, it measures the error relative to its own, and the heading can
        drift down a chain of such templates (docs/design.md#views-of-this-place)."""
        if self._last is None:
            raise InputError("local view: learn_last needs an observed frame")
        template, height_m = self._last
        self._last = None   # a frame is learnt once
        k = self.add_template(template, height_m, learnt_as_new=False)
        act = self._activity[: self._n]
        act[k] = self.params.activity_peak
        return ViewResult(k, True, view.difference, 0, act.copy(), view.heading_offset_rad, view.heading_measured,
                          matches=np.array([k], dtype=np.int64), match_offsets_rad=np.full(1, math.nan), close_matches=1,
                          match_differences=np.zeros(1), match_limit=math.inf,
                          heading_template_id=view.heading_template_id)

    def _heading_offset(self, k: int, diffs: np.ndarray, shifts: np.ndarray, curves: np.ndarray,
                        height_m: float) -> float:
        """The heading offset measured by the match with template ``k`` (rad), NaN if its
        match gives none (docs/design.md#heading-from-views)."""
        p = self.params
        if not abs(height_m / self._height[k] - 1.0) <= p.heading_height_tolerance:
            return math.nan  # a patch spans a height-proportional disc: seen from elsewhere, no heading
        b = int(shifts[k]) + p.bearing_shift_range
        curve = curves[k]
        rise = min(curve[b - 1], curve[b + 1]) - curve[b] if 0 < b < curve.size - 1 else 0.0
        if not (diffs[k] <= p.heading_max_difference and rise >= p.heading_min_rise * diffs[k]):
            return math.nan  # a poor or flat match: its bearing is no measurement
        frac = refine_shift(curve, b)
        # a ground feature at bearing phi appears at phi - (heading error) in the patch
        return (int(shifts[k]) + frac) * 2.0 * math.pi / p.bearing_count

    #: below this many templates every one is compared (the bound costs a pass of its own)
    PRUNE_MIN_TEMPLATES = 32
    #: compared first, those of the smallest bound: the best of them sets the cut
    PRUNE_FIRST = 8
    #: a bound must exceed the best difference by this much to rule a template out: both are
    #: means of ring_count x bearing_count terms below 4 (the patches' mean is 0.4), whose
    #: rounding is far below it
    PRUNE_MARGIN = 1e-9

    def match_down(self, patch: np.ndarray, threshold: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """eq. (13) for a down patch against the templates: (differences, shifts, curves) per
        template, as :func:`match_ring_patch` gives them for every template that can be the
        best or lie within ``threshold`` (a match, :attr:`ViewResult.matches`); the others get
        an infinite difference (and a zero shift and curve).

        A circular shift of the bearings permutes each ring, and over all permutations the
        mean absolute difference of two rings is smallest between their values sorted (the
        optimal matching on a line), so the mean over the rings of |sort(template ring) -
        sort(patch ring)| is a lower bound of f at every shift. A template whose bound
        exceeds both the threshold and the best difference found among the templates of the
        smallest bounds (plus :attr:`PRUNE_MARGIN`) can be neither the best nor a match;
        every template that can be the best, tie it or match is compared, so the argmin of
        eq. (13), the matches, their differences and curves are those of the full comparison
        (tested; ``prune = False`` compares all)."""
        p = self.params
        n = self._n
        shape = (n, p.ring_count, p.bearing_count)
        templates = self._templates[:n].reshape(shape)
        if not self.prune or n < self.PRUNE_MIN_TEMPLATES:
            self.last_scored = n
            return match_ring_patch(patch, templates, p.bearing_shift_range, with_curve=True)
        patch_sorted = np.sort(patch, axis=1).ravel()
        bound = np.abs(self._sorted[:n] - patch_sorted[None, :]).mean(axis=1)
        first = np.argpartition(bound, self.PRUNE_FIRST)[: self.PRUNE_FIRST]
        best = float(match_ring_patch(patch, templates[np.sort(first)], p.bearing_shift_range)[0].min())
        keep = np.flatnonzero(bound <= max(best, threshold) + self.PRUNE_MARGIN)   # includes those of `first` that matter
        d, s, c = match_ring_patch(patch, templates[keep], p.bearing_shift_range, with_curve=True)
        self.last_scored = int(keep.size)
        diffs = np.full(n, np.inf)
        shifts = np.zeros(n, dtype=s.dtype)
        curves = np.zeros((n, c.shape[1]))
        diffs[keep], shifts[keep], curves[keep] = d, s, c
        return diffs, shifts, curves

    def _decide(self, template: np.ndarray, diffs: np.ndarray, shifts: np.ndarray, threshold: float,
                height_m: float = math.nan) -> ViewResult:
        p = self.params
        if self._n:
            k = int(np.argmin(diffs))                                   # eq. (13)
            difference, shift = float(diffs[k]), int(shifts[k])
        else:
            k, difference, shift = -1, math.inf, 0
        is_new = not difference <= threshold
        limit = p.match_threshold_ratio * threshold
        if is_new:
            k, shift = self.add_template(template, height_m), 0
            matches = np.array([k], dtype=np.int64)
        else:
            matches = np.flatnonzero(diffs <= limit)
            matches = matches[np.argsort(diffs[matches], kind="stable")]   # the best (lowest index of ties) first
        close = int(np.count_nonzero(diffs[matches] <= threshold)) if not is_new else 1
        act = self._activity[: self._n]
        act *= p.activity_decay
        act[k] = p.activity_peak
        return ViewResult(k, is_new, difference, shift, act.copy(), matches=matches,
                          match_offsets_rad=np.full(matches.size, math.nan), close_matches=close,
                          match_differences=np.zeros(1) if is_new else diffs[matches].astype(np.float64),
                          match_limit=limit)
