"""Tests of the response figures: eq. (50) indices, step and disturbance metrics."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from flexarm_ros.control.metrics import (
    disturbance_response_metrics,
    prediction_error,
    prediction_error_indices,
    resample,
    step_response_metrics,
)
from flexarm_ros.errors import ControlError


# --------------------------------------------------------------------- eq. (50)
def test_prediction_error_indices_of_known_sequences():
    idx = prediction_error_indices([1.0, 0.0, 5.0], [0.0, 2.0, 2.0])  # e = [1, -2, 3]
    assert idx.rms == pytest.approx(math.sqrt(14.0 / 3.0), rel=1e-15)
    assert idx.peak_to_peak == 5.0
    assert idx.n_samples == 3
    # a sine over whole periods, sampled on its peaks: rms = A/sqrt(2), pk-pk = 2A
    k = np.arange(400)
    e = 0.7 * np.sin(2 * math.pi * k / 40 + math.pi / 4)
    t = k * 1e-3
    idx = prediction_error_indices(e + 3.0, np.full(400, 3.0), time=t, predicted_time=t.copy())
    assert idx.rms == pytest.approx(0.7 / math.sqrt(2), rel=1e-12)
    assert idx.peak_to_peak == pytest.approx(1.4, rel=1e-12)


def test_prediction_error_refuses_misaligned_or_unequal_records():
    t = np.arange(100) * 1e-3
    y = np.sin(t)
    with pytest.raises(ControlError, match="different lengths"):
        prediction_error(y, y[:-1])
    with pytest.raises(ControlError, match="not aligned"):
        prediction_error(y, y, time=t, predicted_time=t + 0.5e-3)
    with pytest.raises(ControlError, match="both"):
        prediction_error(y, y, time=t)
    with pytest.raises(ControlError, match="NaN"):
        prediction_error(np.r_[y[:-1], math.nan], y)
    with pytest.raises(ControlError, match="increasing"):
        prediction_error(y, y, time=t[::-1], predicted_time=t[::-1])
    # a record on another grid is compared after resampling onto the first one
    t2 = np.arange(0, 0.1, 0.25e-3)
    y2 = resample(t2, np.sin(t2) + 0.01, t[t <= t2[-1]])
    idx = prediction_error_indices(y2, np.sin(t[t <= t2[-1]]))
    assert idx.rms == pytest.approx(0.01, abs=2e-7)  # linear interpolation error of sin
    with pytest.raises(ControlError, match="extrapolation"):
        resample(t2, np.sin(t2), t + 1.0)


# ------------------------------------------------------------------------ steps
def second_order_step(zeta: float, wn: float, t: np.ndarray) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta * zeta)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta * zeta)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_step_metrics_of_a_second_order_system_match_closed_forms_and_python_control(zeta):
    wn = 50.0
    t = np.arange(0, 2.0, 1e-5)
    y = 3.0 * second_order_step(zeta, wn, t)
    m = step_response_metrics(t, y, final_value=3.0)
    assert m.overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)),
                                        rel=1e-6)
    assert m.peak_time == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta**2)), abs=2e-5)
    info = control.step_info(y, T=t, yfinal=3.0)
    assert 100 * m.overshoot == pytest.approx(info["Overshoot"], rel=1e-6)
    assert m.rise_time == pytest.approx(info["RiseTime"], abs=2e-5)
    assert m.settling_time == pytest.approx(info["SettlingTime"], abs=2e-5)


def test_first_order_step_metrics_closed_forms_with_offset_and_negative_step():
    tau, t0 = 0.05, 0.1
    t = np.arange(0, 1.0, 1e-5)
    # from 2 down to -1 at t0: amplitude -3
    y = np.where(t < t0, 2.0, -1.0 + 3.0 * np.exp(-(t - t0) / tau))
    m = step_response_metrics(t, y, step_time=t0, final_value=-1.0)
    assert m.initial_value == 2.0
    assert m.rise_time == pytest.approx(tau * math.log(9.0), abs=2e-5)  # 10 % -> 90 %
    assert m.settling_time == pytest.approx(tau * math.log(50.0), abs=2e-5)  # 2 % band
    assert m.overshoot == 0.0 and m.undershoot == 0.0
    with pytest.raises(ControlError, match="non-zero"):
        step_response_metrics(t, np.zeros_like(t))
    unsettled = step_response_metrics(t, y, step_time=t0, final_value=-1.5)
    assert math.isnan(unsettled.settling_time)


def test_disturbance_metrics_closed_forms():
    # y = A t exp(-t/tau): peak A tau/e at t = tau, IE = -A tau^2, settles when below the band
    a, tau, dt = 4.0, 0.02, 1e-6
    t = np.arange(0, 0.5, dt)
    y = a * t * np.exp(-t / tau)
    m = disturbance_response_metrics(t, y, band=1e-3)
    assert m.peak_deviation == pytest.approx(a * tau / math.e, rel=1e-9)
    assert m.peak_time == pytest.approx(tau, abs=dt)
    assert m.integral_error == pytest.approx(-a * tau * tau, rel=1e-4)
    assert m.integral_absolute_error == pytest.approx(a * tau * tau, rel=1e-4)
    late = t[np.nonzero(np.abs(y) > 1e-3)[0][-1]]
    assert m.settling_time == pytest.approx(late, abs=dt)
    with pytest.raises(ControlError, match="band"):
        disturbance_response_metrics(t, y, band=0.0)
