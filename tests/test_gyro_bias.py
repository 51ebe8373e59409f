"""slam.gyro_bias: the scalar Kalman filter on the gyroscope's bias (docs/design.md#gyro-bias-from-views)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam.errors import InputError
from slam.gyro_bias import GyroBiasFilter, bias_noise_of
from slam.sensors import ImuParams

Q_W, Q_B = bias_noise_of(ImuParams())
R = math.radians(0.17) ** 2


def test_the_noise_is_the_default_gyroscopes():
    """q_w = sigma_z^2 / rate (0.015 rad/s at 100 Hz), q_b = 2 f sigma_d^2 / rate (Hector's
    drift, 0.1 rad/s at 1/3600 Hz): the per-second variance growth of gauss_markov_error's
    drift, checked against the simulator's own drift over 2,000 seeds."""
    from slam.sensors import gauss_markov_error

    assert Q_W == pytest.approx(0.015**2 / 100.0, rel=1e-12)
    assert Q_B == pytest.approx(2.0 / 3600.0 * 0.1**2 / 100.0, rel=1e-12)
    rng = np.random.default_rng(7)
    # 60 s of 100 Hz updates, no white noise: the drift alone, 2,000 independent channels
    drift = gauss_markov_error(rng, 6000, 0.01, np.zeros(2000), np.full(2000, 0.1), 1.0 / 3600.0)[-1]
    var = float(np.var(drift))
    # the sample variance of 2,000 normals is within 4 x sqrt(2 / 2000) of the true one
    # (the drift's decay over 60 s at 1/3600 Hz is 3 %: a one-sided term)
    assert abs(var / (Q_B * 60.0) - 1.0) < 4.0 * math.sqrt(2.0 / 2000) + 0.04


def _synthetic(rng, f: GyroBiasFilter, bias_rad_s: float, n: int) -> None:
    """n measurements y = b a + nu of a constant bias, ages 0.1-20 s, nu of the filter's own variance."""
    for a in rng.uniform(0.1, 20.0, n):
        f.predict(0.1)
        f.update(bias_rad_s * a + rng.normal(0.0, math.sqrt(f.measurement_var(a))), a)


def test_the_filter_finds_a_constant_bias_and_knows_its_error():
    """Over 300 trials of 200 measurements of a constant bias drawn from the prior, the
    filter's error divided by its own standard deviation has unit variance: the mean of
    its square is within 4 x sqrt(2 / 300) of 1 (chi-square), and the error is far below
    the prior's."""
    rng = np.random.default_rng(3)
    z2, err = [], []
    for _ in range(300):
        f = GyroBiasFilter(Q_W, 0.0, R, prior_sd_rad_s=math.radians(0.2), gate_sd=math.inf)
        b = rng.normal(0.0, math.radians(0.2))
        _synthetic(rng, f, b, 200)
        z2.append((f.bias_rad_s - b) ** 2 / f.var_rad2_s2)
        err.append(abs(f.bias_rad_s - b))
    assert abs(np.mean(z2) - 1.0) < 4.0 * math.sqrt(2.0 / 300)
    assert np.median(err) < 0.05 * math.radians(0.2)


def test_a_false_match_is_refused_by_the_gate():
    """After 100 measurements of a bias of 0.001 rad/s, a 10 degree offset over a 10 s
    template (a false match; the loop's plausibility gate lets up to 10 degrees through) is
    refused and changes nothing; without the gate (the ablation) it moves the estimate by
    more than two of its standard deviations."""
    est = {}
    for gate in (3.0, math.inf):
        rng = np.random.default_rng(5)
        f = GyroBiasFilter(Q_W, Q_B, R, prior_sd_rad_s=math.radians(0.2), gate_sd=gate)
        _synthetic(rng, f, 0.001, 100)
        before = (f.bias_rad_s, f.var_rad2_s2, f.updates)
        taken = f.update(math.radians(10.0), 10.0)
        est[gate] = (before, taken, f)
    before, taken, f = est[3.0]
    assert not taken and f.refused == 1 and (f.bias_rad_s, f.var_rad2_s2, f.updates) == before
    before, taken, f = est[math.inf]
    assert taken and abs(f.bias_rad_s - before[0]) > 2.0 * math.sqrt(before[1])


def test_the_variance_grows_with_the_drift_and_falls_with_a_measurement():
    f = GyroBiasFilter(Q_W, Q_B, R, prior_sd_rad_s=0.0)
    f.predict(100.0)
    assert f.var_rad2_s2 == pytest.approx(Q_B * 100.0, rel=1e-12)
    v = f.var_rad2_s2
    assert f.update(0.0, 5.0) and f.var_rad2_s2 < v
    # an age that is not positive, or a measurement that is not finite, is no measurement
    for y, a in ((0.0, 0.0), (0.0, -1.0), (math.nan, 1.0), (0.0, math.inf)):
        v, b = f.var_rad2_s2, f.bias_rad_s
        assert not f.update(y, a) and (f.var_rad2_s2, f.bias_rad_s) == (v, b)


@pytest.mark.parametrize("field, value", [("q_w", -1.0), ("r_rad2", math.nan), ("prior_sd_rad_s", math.inf)])
def test_bad_filter_parameters_are_named(field, value):
    kw = dict(q_w=Q_W, q_b=Q_B, r_rad2=R, prior_sd_rad_s=0.001)
    kw[field] = value
    with pytest.raises(InputError, match=f"GyroBiasFilter.{field}"):
        GyroBiasFilter(**kw)


def test_a_run_against_one_template_fed_every_frame_is_overconfident():
    """Why the loop gives a run of frames against one template to the filter once
    (slam.heading.HeadingFromViews.bias_measurement, docs/design.md#gyro-bias-from-views): their
    white noise is one random walk from the template. Over 300 trials of 10 runs of 20
    frames (ages 0.1-2 s, a new walk per run), the end point of each run keeps the
    filter's error at its stated variance (mean of z^2 within 4 x sqrt(2 / 300) of 1);
    every frame fed (the ablation) counts the walk twenty times, and the error is more than
    twice the variance the filter claims."""
    rng = np.random.default_rng(11)
    ages = np.linspace(0.1, 2.0, 20)
    z2 = {"end": [], "every": []}
    for _ in range(300):
        b = rng.normal(0.0, math.radians(0.2))
        f = {k: GyroBiasFilter(Q_W, 0.0, R, prior_sd_rad_s=math.radians(0.2), gate_sd=math.inf) for k in z2}
        for _ in range(10):
            walk = np.cumsum(rng.normal(0.0, math.sqrt(Q_W * 0.1), ages.size))   # the white noise since T
            y = b * ages + walk + rng.normal(0.0, math.sqrt(R), ages.size)       # each frame's own view noise
            f["end"].update(y[-1], ages[-1])
            for yk, ak in zip(y, ages):
                f["every"].update(yk, ak)
        for k in z2:
            z2[k].append((f[k].bias_rad_s - b) ** 2 / f[k].var_rad2_s2)
    print(f"mean z^2: end points {np.mean(z2['end']):.2f}, every frame {np.mean(z2['every']):.2f}")
    assert abs(np.mean(z2["end"]) - 1.0) < 4.0 * math.sqrt(2.0 / 300)
    assert np.mean(z2["every"]) > 2.0
