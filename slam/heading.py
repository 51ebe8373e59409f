"""The estimate's heading from the familiar down views, and the gyroscope's bias from them:
one interface, :class:`HeadingFromViews`, that the loop (:mod:`slam.loop`) calls at three
points of a frame (docs/design.md#heading-from-views):

- :meth:`~HeadingFromViews.yaw_change`: the odometry's yaw change less the bias filter's
  estimate (``gyro_bias_from_views``), the raw gyroscope's yaw counted;
- :meth:`~HeadingFromViews.at_view`: the estimate's heading less the raw gyroscope's at the
  frame's view (c of :mod:`slam.gyro_bias`), which a new view's link keeps;
- :meth:`~HeadingFromViews.correct`: the view's heading measurement to the bias filter, and
  the map's heading corrected by it (``heading_gain``, weighed by the template's age with
  ``heading_by_age``: :func:`heading_weight`).
"""

from __future__ import annotations

import math
from typing import Any

from .geometry import wrap_angle_rad
from .gyro_bias import GyroBiasFilter, bias_noise_of
from .run_config import RatSlamParams
from .sensors import ImuParams

__all__ = ["HeadingFromViews", "heading_weight", "plausible_offset"]

# (q_w, q_d) of heading_weight and the bias filter for the default z gyroscope; once, not
# per frame: ImuParams validates every field when it is made
_GYRO_HEADING_Q = bias_noise_of(ImuParams())


def heading_weight(age_s: float, t_s: float, view_sd_deg: float, gyro_bias: GyroBiasFilter | None = None) -> float:
    """The weight of a familiar view's heading measurement against a template learnt
    ``age_s`` ago, ``t_s`` into the flight: the Kalman gain P / (P + R) of the heading error
    the gyroscope has added since the template (docs/design.md#heading-by-age).

    P = q_w a + q_d t a^2: the gyroscope's white noise integrated over the age a (q_w =
    sigma_z^2 / rate, rad^2/s) and its drift (Hector's Gauss-Markov rate drift, started at
    0 at launch: variance 2 f sigma_d^2 t / rate after t, turning the heading by the drift
    times a), with the default sensor model's z gyroscope (slam.sensors.ImuParams); R the
    variance of a view's heading measurement, ``view_sd_deg``. An age that is not finite (a
    template without a link time) weighs 1. With the bias filter (``gyro_bias``) P + R is
    the filter's innovation variance (:meth:`slam.gyro_bias.GyroBiasFilter.innovation_var`):
    the drift's term is the bias left after the filter, P = q_w a + (var_b + q_d a / 3) a^2."""
    if not math.isfinite(age_s):
        return 1.0
    a = max(float(age_s), 0.0)
    r = math.radians(view_sd_deg) ** 2
    if gyro_bias is not None:
        return max(1.0 - r / gyro_bias.innovation_var(a), 0.0) if a > 0 else 0.0
    q_w, q_d = _GYRO_HEADING_Q
    p = q_w * a + q_d * max(float(t_s), 0.0) * a * a
    return p / (p + r)


def plausible_offset(offset_rad: float, max_deg: float) -> float | None:
    """A measured heading offset within ``max_deg`` (``max_heading_offset_deg``, the guard
    against a false match), else None (NaN, none measured, included)."""
    if not abs(offset_rad) <= math.radians(max_deg):
        return None
    return offset_rad


class HeadingFromViews:
    """The heading corrections of the familiar down views and the gyroscope's bias filter
    (``gyro_bias_from_views``; :attr:`gyro_bias` is None without it).

    ``gyro_yaw_rad`` is the raw gyroscope's yaw since launch, ``c_rad`` the estimate's
    heading less it (and less the launch yaw) at the last frame's view, ``corrections`` the
    frames whose view corrected the map's heading.
    """

    def __init__(self, params: RatSlamParams, start_yaw_rad: float) -> None:
        self.params = params
        self.start_yaw_rad = float(start_yaw_rad)
        self.gyro_bias = (GyroBiasFilter(*_GYRO_HEADING_Q, math.radians(params.heading_view_sd_deg) ** 2,
                                         math.radians(params.gyro_bias_prior_sd_deg_s), params.gyro_bias_gate_sd)
                          if params.gyro_bias_from_views else None)
        self.gyro_yaw_rad = 0.0
        self.c_rad = 0.0
        self.corrections = 0
        self._pending: tuple[int, float, float] | None = None   # (template, y, age) of the run going on
        self._used: dict[int, tuple[float, float]] = {}          # (y, age) last given per template

    def plausible(self, offset_rad: float) -> float | None:
        """:func:`plausible_offset` at ``max_heading_offset_deg``."""
        return plausible_offset(offset_rad, self.params.max_heading_offset_deg)

    def yaw_change(self, dt_s: float, delta_yaw_rad: float) -> float:
        """The yaw change of an interval ``dt_s`` long as the loop integrates it: the
        odometry's less the bias filter's estimate times ``dt_s`` (the odometry's as it is
        without the filter); the raw yaw is counted either way."""
        self.gyro_yaw_rad += float(delta_yaw_rad)
        if self.gyro_bias is None:
            return delta_yaw_rad
        self.gyro_bias.predict(dt_s)
        return float(delta_yaw_rad) - self.gyro_bias.bias_rad_s * dt_s

    def at_view(self, estimate_yaw_rad: float) -> float:
        """c at this frame's view: the estimate's heading less the launch yaw and the raw
        gyroscope's yaw (a new template's link keeps it, :class:`slam.view_links.ViewLink`)."""
        self.c_rad = float(wrap_angle_rad(estimate_yaw_rad - self.start_yaw_rad - self.gyro_yaw_rad))
        return self.c_rad

    def correct(self, experience_map, offset_rad: float | None, template_id: int, link_c_rad: float | None,
                age_s: float, t_s: float, loop_closure: bool) -> None:
        """The frame's heading measurement ``offset_rad`` (None: none) against template
        ``template_id`` learnt ``age_s`` ago (its link's c: ``link_c_rad``, None if it has no
        link): to the bias filter, then the map's heading corrected by ``heading_gain`` (times
        :func:`heading_weight` with ``heading_by_age``), unless the frame closed a loop."""
        gain = self.params.heading_gain
        if self.gyro_bias is not None:
            self.bias_measurement(template_id, link_c_rad, offset_rad, age_s)
        if offset_rad is not None and self.params.heading_by_age:
            gain *= heading_weight(age_s, t_s, self.params.heading_view_sd_deg, self.gyro_bias)
        if offset_rad is not None and not loop_closure and gain > 0:
            experience_map.correct_heading(offset_rad, gain)
            self.corrections += 1

    def bias_measurement(self, template_id: int, link_c_rad: float | None, offset_rad: float | None,
                         age_s: float) -> None:
        """The frame's heading measurement against a template for the bias filter
        (docs/design.md#gyro-bias-from-views): the view's offset less the loop's own turns
        since the template (``link_c_rad``, its c) is the gyroscope's error over ``age_s``,
        y = g_now - g_T.

        Successive frames measured against one template share g_T: their white noise is one
        random walk from T, and the last of a run of them (the oldest age) holds what the
        run says of the bias. So a run is given to the filter once, when it ends, and a later
        run against a template already used gives only its increment since the last one."""
        pending = self._pending
        if offset_rad is not None and link_c_rad is not None:
            y = offset_rad - float(wrap_angle_rad(self.c_rad - link_c_rad))
            if pending is not None and pending[0] != template_id:
                self._flush(*pending)
            self._pending = (template_id, y, age_s)
        elif pending is not None:
            self._flush(*pending)
            self._pending = None

    def _flush(self, template_id: int, y_rad: float, age_s: float) -> None:
        """One run of measurements against a template, ending at (y, age), to the filter."""
        y0, a0 = self._used.get(template_id, (0.0, 0.0))
        if age_s > a0:
            self.gyro_bias.update(y_rad - y0, age_s - a0)
            self._used[template_id] = (y_rad, age_s)

    def metrics(self) -> dict[str, Any] | None:
        """The bias filter's state for metrics.json (None without the filter)."""
        b = self.gyro_bias
        if b is None:
            return None
        return {"estimate_rad_s": b.bias_rad_s, "sd_rad_s": math.sqrt(b.var_rad2_s2), "updates": b.updates,
                "refused": b.refused}
