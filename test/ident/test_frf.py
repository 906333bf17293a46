"""Tests of the periodic FRF estimation, eqs. (21)-(28), on a simulated plant with known truth."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from _arm_system import SAMPLE_RATE, discrete_arm, discrete_response, pi_loop, simulate_dt

from flexarm_ros.errors import IdentificationError
from flexarm_ros.ident import (
    FrfFlag,
    MultisineDesign,
    StreamingFrf,
    design_multisine,
    estimate_frf,
)

OUTPUTS = ("motor_velocity", "arm_acceleration")
N = 500  # samples per period: 10 Hz grid at 5 kHz
TRANSIENT = 40  # periods discarded (4 s: the slowest pole, 40 Hz at 3 %, decays to 1e-13)
PERIODS = 8  # averaged periods
KP, KI = 20.0, 400.0  # PI velocity loop of the closed-loop tests


@functools.lru_cache(maxsize=1)
def _design() -> MultisineDesign:
    return design_multisine(sample_rate=SAMPLE_RATE, period_samples=N, band_hz=(10.0, 2400.0),
                            rms=0.5)


@functools.lru_cache(maxsize=1)
def _open_loop() -> tuple[np.ndarray, np.ndarray]:
    """Torque record and noiseless outputs (K, 2) from rest."""
    u = np.tile(_design().samples(), TRANSIENT + PERIODS)
    y = discrete_arm(11).simulate(u, x0=np.zeros(25))
    return u, y


@functools.lru_cache(maxsize=1)
def _closed_loop_matrices() -> tuple[np.ndarray, ...]:
    return pi_loop(discrete_arm(11), KP, KI)


@functools.lru_cache(maxsize=1)
def _closed_loop() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference r, plant input u and noiseless outputs (2, K) of the PI loop."""
    r = np.tile(_design().samples(), TRANSIENT + PERIODS)
    a, b, c, d = _closed_loop_matrices()
    out = simulate_dt(a, b, c, d, np.stack([r, np.zeros_like(r)], axis=1))
    return r, out[:, 0], out[:, 1:3].T


def _truth(omega: np.ndarray) -> np.ndarray:
    return discrete_response(discrete_arm(11), omega)


def test_noiseless_frf_equals_the_zoh_response_at_the_lines() -> None:
    u, y = _open_loop()
    est = estimate_frf(u, y.T, design=_design(), transient_periods=TRANSIENT,
                       output_names=OUTPUTS)
    truth = _truth(est.omega)
    assert est.frf.shape == (2, len(_design().lines))
    assert est.periods == PERIODS
    rel = np.abs(est.frf - truth) / np.abs(truth)
    assert np.max(rel) < 1e-9
    assert np.all(est.flags == 0)
    assert np.all(est.leakage_output < 1e-12)
    # The averaged input spectrum is the design's (amplitude convention |X| = A).
    np.testing.assert_allclose(np.abs(est.input_mean), _design().amplitudes, rtol=1e-12)


def test_transient_not_discarded_is_flagged() -> None:
    u, y = _open_loop()
    est = estimate_frf(u, y.T, design=_design(), transient_periods=0, output_names=OUTPUTS)
    settled = estimate_frf(u, y.T, design=_design(), transient_periods=TRANSIENT)
    truth = _truth(est.omega)
    wrong = np.abs(est.frf - truth) / np.abs(truth) > 1e-6
    flagged = (est.flags & FrfFlag.TRANSIENT) != 0
    # Every line whose value is off by more than 1e-6 is flagged.
    assert np.all(flagged[wrong])
    assert np.mean(flagged) > 0.5
    assert np.all(est.leakage_output > 1e3 * settled.leakage_output)
    # The per-period deviations point at the first periods (the transient).
    dev = est.period_deviation_output
    assert np.all(dev[:, :3] > 1e6 * np.median(dev[:, -10:], axis=1, keepdims=True))
    assert not np.any(settled.flags & FrfFlag.TRANSIENT)


def _open_loop_noisy(rng: np.random.Generator, sigma: np.ndarray) -> np.ndarray:
    _, y = _open_loop()
    return (y + rng.standard_normal(y.shape) * sigma).T


def test_noisy_open_loop_confidence_bounds_and_variance() -> None:
    u, _ = _open_loop()
    sigma = np.array([2e-3, 0.3])  # rad/s, m/s^2
    rng = np.random.default_rng(11)
    runs = 40
    frfs, variances = [], []
    truth = _truth(_design().omega)
    for _ in range(runs):
        est = estimate_frf(u, _open_loop_noisy(rng, sigma), design=_design(),
                           transient_periods=TRANSIENT)
        inside = np.abs(est.frf - truth) <= est.confidence_radius(0.95)
        assert np.mean(inside[0]) >= 0.90
        assert np.mean(inside[1]) >= 0.90
        assert not np.any(est.flags)  # no false TRANSIENT / LOW_INPUT_SNR alarms
        lower, upper = est.magnitude_bounds(0.95)
        assert np.mean((lower <= np.abs(truth)) & (np.abs(truth) <= upper)) >= 0.90
        frfs.append(est.frf)
        variances.append(est.variance)
    frfs_a = np.array(frfs)
    observed = np.sum(np.abs(frfs_a - frfs_a.mean(axis=0)) ** 2, axis=0) / (runs - 1)
    predicted = np.mean(variances, axis=0)
    ratio = np.mean(observed / predicted, axis=1)
    np.testing.assert_allclose(ratio, 1.0, atol=0.2)
    # Output noise only: sigma_P^2 = sigma_Y^2 / (M |U|^2) per line, with sigma_Y^2 of the DFT
    # (2/N scaling) of white noise = 4 sigma^2 / N.
    expected = 4 * sigma[:, None] ** 2 / N / (PERIODS * np.abs(est.input_mean[None, :]) ** 2)
    np.testing.assert_allclose(np.mean(predicted / expected, axis=1), 1.0, atol=0.1)


def test_closed_loop_with_reference_recovers_the_plant_not_the_loop() -> None:
    r, u, y = _closed_loop()
    est = estimate_frf(u, y, design=_design(), reference=r, transient_periods=TRANSIENT,
                       output_names=OUTPUTS)
    truth = _truth(est.omega)
    assert est.reference_used
    assert np.max(np.abs(est.frf - truth) / np.abs(truth)) < 1e-9
    # The loop's response y/r differs from the plant by far more than that at low frequency.
    r_spec = np.fft.rfft(r[:N])[_design().line_array] * 2 / N
    loop = est.output_mean[0] / r_spec
    low = est.omega < 2 * np.pi * 60
    assert np.min(np.abs(loop[low] - truth[0, low]) / np.abs(truth[0, low])) > 0.3


def test_closed_loop_noise_variance_matches_scatter() -> None:
    r, u0, y0 = _closed_loop()
    a, b, c, d = _closed_loop_matrices()
    runs = 30
    rng = np.random.default_rng(5)
    sigma_v, sigma_a = 2e-3, 0.3
    noise_v = rng.standard_normal((r.size, runs)) * sigma_v  # encoder noise, fed back
    # Response of the loop to the fed-back velocity noise, all runs at once: (K, 5, runs).
    resp = simulate_dt(a, b, c, d, np.stack([np.zeros_like(noise_v), noise_v], axis=1))
    truth = _truth(_design().omega)
    frfs, variances = [], []
    for k in range(runs):
        u = u0 + resp[:, 0, k]
        y_meas = np.vstack([
            y0[0] + resp[:, 3, k],  # measured velocity = true velocity + noise
            y0[1] + resp[:, 2, k] + rng.standard_normal(r.size) * sigma_a,
        ])
        est = estimate_frf(u, y_meas, design=_design(), reference=r,
                           transient_periods=TRANSIENT)
        inside = np.abs(est.frf - truth) <= est.confidence_radius(0.95)
        assert np.mean(inside) >= 0.90
        frfs.append(est.frf)
        variances.append(est.variance)
    # The input noise is correlated with the output noise through the loop: eq. (24) matters.
    assert np.median(np.abs(est.covariance[0])
                     / np.sqrt(est.input_variance * est.output_variance[0])) > 0.5
    frfs_a = np.array(frfs)
    observed = np.sum(np.abs(frfs_a - frfs_a.mean(axis=0)) ** 2, axis=0) / (runs - 1)
    predicted = np.mean(variances, axis=0)
    ratio = observed / predicted
    np.testing.assert_allclose(np.mean(ratio, axis=1), 1.0, atol=0.2)
    # Tighter on the median over 240 lines (about 2 % sampling scatter): dropping the
    # covariance term of eq. (28) would put it near 0.88.
    np.testing.assert_allclose(np.median(ratio, axis=1), 1.0, atol=0.07)


def test_streaming_equals_batch() -> None:
    r, u, y = _closed_loop()
    rng = np.random.default_rng(2)
    y_noisy = y + rng.standard_normal(y.shape) * np.array([[2e-3], [0.3]])
    u_noisy = u + rng.standard_normal(u.shape) * 1e-3
    batch = estimate_frf(u_noisy, y_noisy, design=_design(), reference=r,
                         transient_periods=TRANSIENT, output_names=OUTPUTS)
    # Block by block with random block lengths and sample indices.
    blocks = StreamingFrf.from_design(_design(), output_names=OUTPUTS,
                                      transient_periods=TRANSIENT, use_reference=True)
    pos = 0
    completed = 0
    while pos < u.size:
        k = int(rng.integers(1, 1700))
        completed += blocks.push(u_noisy[pos : pos + k], y_noisy[:, pos : pos + k],
                                 r[pos : pos + k], sample_index=pos)
        pos += k
    assert completed == TRANSIENT + PERIODS
    # Sample by sample.
    single = StreamingFrf.from_design(_design(), output_names=OUTPUTS,
                                      transient_periods=TRANSIENT, use_reference=True)
    for i in range(u.size):
        single.push(u_noisy[i], y_noisy[:, i], r[i])
    for stream in (blocks.estimate(), single.estimate()):
        assert stream.periods == batch.periods
        np.testing.assert_allclose(stream.frf, batch.frf, rtol=1e-12, atol=0)
        np.testing.assert_allclose(stream.variance, batch.variance, rtol=1e-9, atol=0)
        np.testing.assert_allclose(stream.covariance, batch.covariance, rtol=1e-9, atol=1e-300)
        np.testing.assert_allclose(stream.transient_output, batch.transient_output, rtol=1e-9)
        np.testing.assert_allclose(stream.period_deviation_output, batch.period_deviation_output,
                                   rtol=1e-9)
        np.testing.assert_allclose(stream.drift_output, batch.drift_output, rtol=1e-6)
        np.testing.assert_allclose(stream.leakage_output, batch.leakage_output, rtol=1e-9)
        np.testing.assert_array_equal(stream.flags, batch.flags)


def test_streaming_updates_after_every_period_and_aligns_to_the_index() -> None:
    u, y = _open_loop()
    offset = 123  # the record starts at excitation index 123
    stream = StreamingFrf.from_design(_design(), n_outputs=2, transient_periods=TRANSIENT)
    estimates = []
    for start in range(offset, u.size, N):
        stream.push(u[start : start + N], y[start : start + N].T, sample_index=start)
        if stream.periods_averaged >= 2:
            estimates.append(stream.estimate())
    # Aligned to k mod N = 0, so the first partial period is skipped.
    assert stream.periods_completed == TRANSIENT + PERIODS - 1
    assert [e.periods for e in estimates] == list(range(2, PERIODS))
    batch = estimate_frf(u[offset:], y[offset:].T, design=_design(),
                         sample_index=np.arange(offset, u.size), transient_periods=TRANSIENT)
    np.testing.assert_allclose(estimates[-1].frf, batch.frf, rtol=1e-12)
    np.testing.assert_allclose(np.abs(batch.input_mean), _design().amplitudes, rtol=1e-12)
    # The phase of the input spectrum is the design's (periods start at k mod N = 0).
    np.testing.assert_allclose(np.angle(batch.input_mean * np.exp(-1j * np.array(
        _design().phases))), 0.0, atol=1e-9)


def test_low_input_snr_is_flagged() -> None:
    amp = np.ones(24)
    amp[5] = 1e-3  # one weak line
    design = design_multisine(sample_rate=SAMPLE_RATE, period_samples=N, band_hz=(10.0, 240.0),
                              amplitude=amp, phases="schroeder", rms=0.5)
    u = np.tile(design.samples(), 6)
    rng = np.random.default_rng(0)
    u_meas = u + rng.standard_normal(u.size) * 0.05  # noisy torque measurement
    y = np.cumsum(u) * 1e-3
    est = estimate_frf(u_meas, y, design=design, transient_periods=0)
    low = (est.flags[0] & FrfFlag.LOW_INPUT_SNR) != 0
    assert low[5]
    assert not np.any(np.delete(low, 5))


# --------------------------------------------------------------------------- bad input
def test_line_without_excitation_is_flagged_and_nan() -> None:
    u, y = _open_loop()
    lines = np.concatenate([_design().line_array[:10], [N // 2 - 1]])  # bin 249 not excited
    est = estimate_frf(u, y.T, lines=np.unique(lines), period_samples=N,
                       sample_rate=SAMPLE_RATE, transient_periods=TRANSIENT)
    idx = int(np.flatnonzero(est.lines == N // 2 - 1)[0]) if (N // 2 - 1) in est.lines else None
    assert idx is not None
    assert np.all(est.flags[:, idx] & FrfFlag.NO_EXCITATION)
    assert np.all(np.isnan(est.frf[:, idx]))
    assert not np.any(est.valid[:, idx])
    assert np.all(est.valid[:, :idx])
    assert np.all(np.isfinite(est.frf[:, :idx]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lines": [1, 2, 250], "period_samples": N, "sample_rate": SAMPLE_RATE}, "Nyquist"),
        ({"lines": [1, 2, 300], "period_samples": N, "sample_rate": SAMPLE_RATE}, "Nyquist"),
        ({"lines": [1, 2, 3], "period_samples": 500.5, "sample_rate": SAMPLE_RATE},
         "integer number of samples"),
        ({"lines": [1.5, 2, 3], "period_samples": N, "sample_rate": SAMPLE_RATE}, "integer"),
        ({"design": "design"}, "MultisineDesign"),
    ],
)
def test_invalid_grid_raises(kwargs: dict, match: str) -> None:
    u, y = _open_loop()
    with pytest.raises(IdentificationError, match=match):
        estimate_frf(u, y.T, **kwargs)


def test_nan_samples_raise() -> None:
    u, y = _open_loop()
    y_bad = y.T.copy()
    y_bad[1, 5000] = np.nan
    with pytest.raises(IdentificationError,
                       match="non-finite sample \\(nan\\) at index 5000 \\(row 1\\)"):
        estimate_frf(u, y_bad, design=_design())
    stream = StreamingFrf.from_design(_design(), n_outputs=2)
    stream.push(u[:100], y[:100].T)
    with pytest.raises(IdentificationError, match="non-finite"):
        stream.push(u[100:200], y_bad[:, 100:200] * np.nan)
    with pytest.raises(IdentificationError, match="sample 100 is non-finite"):
        stream.push(0.5, [np.nan, 0.0])  # the per-sample path


def test_dropped_samples_raise() -> None:
    r, u, y = _closed_loop()
    keep = np.ones(u.size, dtype=bool)
    keep[7000] = False  # one sample lost
    index = np.arange(u.size)[keep]
    with pytest.raises(IdentificationError, match="1 sample\\(s\\) dropped"):
        estimate_frf(u[keep], y[:, keep], design=_design(), sample_index=index)
    with pytest.raises(IdentificationError, match="dropped"):
        estimate_frf(u[keep], y[:, keep], design=_design(), timestamps=index / SAMPLE_RATE)
    # Without indices, the reference reveals the drop (it is no longer periodic).
    with pytest.raises(IdentificationError, match="not periodic"):
        estimate_frf(u[keep], y[:, keep], design=_design(), reference=r[keep],
                     transient_periods=0)
    stream = StreamingFrf.from_design(_design(), n_outputs=2, use_reference=True)
    stream.push(u[:6000], y[:, :6000], r[:6000], sample_index=0)
    with pytest.raises(IdentificationError, match="jumps from 5999 to 6001"):
        stream.push(u[6001:7000], y[:, 6001:7000], r[6001:7000], sample_index=6001)


def test_wrong_period_is_detected_with_the_reference() -> None:
    r, u, y = _closed_loop()
    with pytest.raises(IdentificationError, match="not periodic"):
        estimate_frf(u, y, lines=_design().line_array[:50], period_samples=N - 1,
                     sample_rate=SAMPLE_RATE, reference=r, transient_periods=0)


def test_too_few_periods_raise() -> None:
    u, y = _open_loop()
    with pytest.raises(IdentificationError, match="at least 2 must remain"):
        estimate_frf(u, y.T, design=_design(), transient_periods=TRANSIENT + PERIODS - 1)
    stream = StreamingFrf.from_design(_design(), n_outputs=2, transient_periods=1)
    stream.push(u[: 2 * N], y[: 2 * N].T)
    with pytest.raises(IdentificationError, match="at least 2 are needed"):
        stream.estimate()


def test_real_time_gaps_drop_the_periods_they_touch_and_keep_the_others() -> None:
    """``on_gap='skip_period'``: the FRF of a record with gaps is the FRF of its gap-free
    periods (the batch estimate on those periods alone), and the lost periods are counted."""
    r, u, y = _closed_loop()
    noise = np.random.default_rng(9)
    y = y + noise.standard_normal(y.shape) * np.array([[2e-3], [0.3]])
    u = u + noise.standard_normal(u.shape) * 1e-3
    n_total = u.size  # (TRANSIENT + PERIODS) periods
    lost = np.zeros(n_total, dtype=bool)
    lost[(TRANSIENT + 2) * N + 17 : (TRANSIENT + 2) * N + 20] = True  # 3 samples of period 2
    lost[(TRANSIENT + 5) * N - 1 : (TRANSIENT + 6) * N + 1] = True  # end of 4, all 5, start of 6
    keep = ~lost
    index = np.arange(n_total)[keep]
    stream = StreamingFrf.from_design(_design(), output_names=OUTPUTS,
                                      transient_periods=TRANSIENT, use_reference=True,
                                      on_gap="skip_period")
    rng = np.random.default_rng(5)
    pos = 0
    while pos < index.size:  # blocks of random length, gaps inside and between blocks
        k = int(rng.integers(1, 900))
        sel = index[pos : pos + k]
        stream.push(u[sel], y[:, sel], r[sel], sample_index=sel)
        pos += k
    # periods (after the transient) 2, 4, 5, 6 are touched by the gaps: 8 - 4 = 4 averaged
    assert (stream.periods_skipped, stream.periods_averaged) == (4, 4)
    assert stream.periods_completed == TRANSIENT + PERIODS
    good = [0, 1, 3, 7]
    sel = np.concatenate([np.arange((TRANSIENT + p) * N, (TRANSIENT + p + 1) * N) for p in good])
    est = stream.estimate()
    # the estimate equals the batch estimate on exactly those four (steady-state) periods
    batch = estimate_frf(u[sel], y[:, sel], design=_design(), reference=r[sel],
                         transient_periods=0, output_names=OUTPUTS)
    assert est.periods == batch.periods == 4
    np.testing.assert_allclose(est.frf, batch.frf, rtol=1e-12, atol=0)
    np.testing.assert_allclose(est.variance, batch.variance, rtol=1e-9, atol=0)
    # the strict mode still refuses the same record
    strict = StreamingFrf.from_design(_design(), output_names=OUTPUTS,
                                      transient_periods=TRANSIENT, use_reference=True)
    with pytest.raises(IdentificationError, match="3 sample\\(s\\) dropped"):
        strict.push(u[keep], y[:, keep], r[keep], sample_index=index)
    with pytest.raises(IdentificationError, match="on_gap must be"):
        StreamingFrf.from_design(_design(), n_outputs=2, on_gap="ignore")
