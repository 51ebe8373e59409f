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

from hwsim.errors import ParameterError
from hwsim.params import params_from_mapping

from .errors import InputError

__all__ = ["LocalViewParams", "ViewResult", "LocalView", "intensity_profile", "match_profile"]


@dataclass(frozen=True)
class LocalViewParams:
    """Local view cells (paper Section 4, eq. 13).

    Attributes
    ----------
    profile_width_px : columns of a template (the image is area-averaged down to this).
    shift_range_px : largest shift tried, in template columns, each way (eq. 13's s).
    new_template_threshold : mean absolute difference above which a new template is made,
        in units of the normalised profile (whose mean is ``profile_mean``); 0.015 gives
        one template per ~1.5 s on T4 (seed 0), where frames 1 m apart differ by ~0.008.
    profile_mean : mean the profile is scaled to (0 keeps intensity / 255 unscaled).
    row_start_frac, row_stop_frac : band of image rows used, as fractions of the height.
    activity_peak : view-cell activity of the cell of the current frame.
    activity_decay : factor applied to every other cell's activity each frame (0: one-hot).
    """

    profile_width_px: int = 60
    shift_range_px: int = 4
    new_template_threshold: float = 0.015
    profile_mean: float = 0.4
    row_start_frac: float = 0.0
    row_stop_frac: float = 1.0
    activity_peak: float = 1.0
    activity_decay: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"{name}.{f.name}: expected a finite number, got {value!r}")
        for key in ("profile_width_px", "shift_range_px"):
            value = getattr(self, key)
            if value != int(value):
                raise ParameterError(f"{name}.{key}: expected an integer, got {value!r}")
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
    shift_px : shift of the best match in template columns; the current profile equals
        the template moved right by ``shift_px``.
    activity : view-cell activity V, one value per template (a copy).
    """

    template_id: int
    is_new: bool
    difference: float
    shift_px: int
    activity: np.ndarray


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
    profile = sums / np.diff(edges)
    if params.profile_mean > 0:
        mean = profile.mean()
        # a black frame has no shape to normalise; keep it as it is (all zero)
        if mean > 0:
            profile *= params.profile_mean / mean
    return profile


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


class LocalView:
    """The view cells: a growing store of templates and their activity vector V."""

    def __init__(self, params: LocalViewParams = LocalViewParams()) -> None:
        self.params = params
        self._templates = np.empty((16, params.profile_width_px), dtype=np.float64)
        self._n = 0
        self._activity = np.empty(16, dtype=np.float64)

    @property
    def n_templates(self) -> int:
        """Number of stored templates (view cells)."""
        return self._n

    @property
    def templates(self) -> np.ndarray:
        """Stored profiles (n_templates, profile_width_px), read-only view."""
        view = self._templates[: self._n]
        view.flags.writeable = False
        return view

    @property
    def activity(self) -> np.ndarray:
        """View-cell activity V (n_templates,), a copy."""
        return self._activity[: self._n].copy()

    def _append(self, profile: np.ndarray) -> int:
        if self._n == self._templates.shape[0]:
            # double the capacity: amortised O(1) growth without per-template objects
            self._templates = np.concatenate([self._templates, np.empty_like(self._templates)])
            self._activity = np.concatenate([self._activity, np.zeros_like(self._activity)])
        self._templates[self._n] = profile
        self._activity[self._n] = 0.0
        self._n += 1
        return self._n - 1

    def observe(self, image: np.ndarray) -> ViewResult:
        """Match one grayscale uint8 frame, store a new template if none is close (eq. 13)."""
        p = self.params
        profile = intensity_profile(image, p)
        diffs, shifts = match_profile(profile, self._templates[: self._n], p.shift_range_px)
        if self._n:
            k = int(np.argmin(diffs))                                   # eq. (13)
            difference, shift = float(diffs[k]), int(shifts[k])
        else:
            k, difference, shift = -1, math.inf, 0
        is_new = not difference <= p.new_template_threshold
        if is_new:
            k, shift = self._append(profile), 0
        act = self._activity[: self._n]
        act *= p.activity_decay
        act[k] = p.activity_peak
        return ViewResult(k, is_new, difference, shift, act.copy())
