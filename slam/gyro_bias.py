"""The gyroscope's bias, estimated from the familiar down views (docs/design.md#gyro-bias-from-views).

A familiar down view measures its heading offset z = e_now - e_T: the estimate's heading
error now minus its error when the view's template was learnt (the patch is cut at the
estimate's heading; docs/design.md#heading-from-views). The estimate's heading is the
gyroscope's integral plus everything the loop added to it (corrections, closures, the bias
taken off): psi_est = psi_gyro + c, so e = g + c with g the raw gyroscope's integrated
error. The loop knows c at both times, so

    y = z - (c_now - c_T) = g_now - g_T = int_T^now (b + w) dt ~ b a + nu

is a measurement of the bias b over the template's age a, free of every correction made
in between. A scalar Kalman filter on b: the drift's random walk (Hector's Gauss-Markov
rate drift, q_b = 2 f sigma_d^2 / rate rad^2/s^3) between frames, and per measurement

    var(nu) = q_w a + R + q_b a^3 / 3

(the white noise integrated over a, q_w = sigma^2 / rate; the view's own noise R; the
bias's change within a). A measurement whose innovation is beyond ``gate_sd`` standard
deviations is refused (a false match). The heading the loop integrates is the gyroscope's
minus b's estimate. The loop gives the filter one measurement per run of frames against a
template (:meth:`slam.heading.HeadingFromViews.bias_measurement`): their white noise is one walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError
from .sensors import ImuParams

__all__ = ["GyroBiasFilter", "bias_noise_of"]


def bias_noise_of(imu: ImuParams) -> tuple[float, float]:
    """(q_w rad^2/s, q_b rad^2/s^3) of the z gyroscope of ``imu``: its white noise
    integrated, and the per-second growth of its drift's variance (slam.sensors.gauss_markov_error:
    drift_k = (1 - dt f) drift_k-1 - dt w_k, var w = 2 f sigma_d^2, so dt 2 f sigma_d^2 per second)."""
    return (imu.gyro_noise_rad_s[2] ** 2 / imu.rate_hz,
            2.0 * imu.gyro_drift_frequency_hz * imu.gyro_drift_rad_s[2] ** 2 / imu.rate_hz)


@dataclass
class GyroBiasFilter:
    """A scalar Kalman filter on the z gyroscope's bias b (rad/s).

    q_w, q_b : the gyroscope's noise (:func:`bias_noise_of`); r_rad2 : the variance of a
    view's heading measurement; prior_sd_rad_s : the bias's standard deviation before any
    view; gate_sd : innovations beyond this many standard deviations are refused.
    """

    q_w: float
    q_b: float
    r_rad2: float
    prior_sd_rad_s: float
    gate_sd: float = 3.0

    def __post_init__(self) -> None:
        for name in ("q_w", "q_b", "r_rad2", "prior_sd_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"GyroBiasFilter.{name}: must be finite and >= 0, got {v!r}")
        if not self.gate_sd > 0:   # inf: no gate
            raise InputError(f"GyroBiasFilter.gate_sd: must be > 0, got {self.gate_sd!r}")
        self.bias_rad_s = 0.0
        self.var_rad2_s2 = self.prior_sd_rad_s ** 2
        self.updates = 0
        self.refused = 0

    def predict(self, dt_s: float) -> None:
        """The drift's random walk over ``dt_s``."""
        self.var_rad2_s2 += self.q_b * max(float(dt_s), 0.0)

    def measurement_var(self, age_s: float) -> float:
        """var(nu) of a measurement over a template ``age_s`` old (module docstring)."""
        a = float(age_s)
        return self.q_w * a + self.r_rad2 + self.q_b * a ** 3 / 3.0

    def innovation_var(self, age_s: float) -> float:
        """The variance of a measurement over a template ``age_s`` old about the filter's
        prediction b a: the bias's remaining variance a^2 var_b plus :meth:`measurement_var`."""
        a = float(age_s)
        return a * a * self.var_rad2_s2 + self.measurement_var(a)

    def update(self, y_rad: float, age_s: float) -> bool:
        """One measurement y = b a + nu (rad) over a template ``age_s`` old; False if the
        age is not positive, y is not finite, or the innovation is past the gate."""
        a = float(age_s)
        if not (a > 0 and math.isfinite(a) and math.isfinite(y_rad)):
            return False
        s = self.innovation_var(a)
        innovation = float(y_rad) - a * self.bias_rad_s
        if innovation * innovation > self.gate_sd ** 2 * s:
            self.refused += 1
            return False
        k = self.var_rad2_s2 * a / s
        self.bias_rad_s += k * innovation
        self.var_rad2_s2 *= 1.0 - k * a
        self.updates += 1
        return True
