"""Tests of the exact ZOH discretisation and its two runners (flexarm_ros.sim.discrete)."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from flexarm_ros.errors import SimulationError
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant, zoh_discretise

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
DT = 2e-4  # the paper's 5 kHz


@pytest.fixture(scope="module")
def rom_plant() -> Plant:
    """The paper-like ROM at 0.19 m: rigid + 11 flexible modes + actuator = 26 states."""
    family = build_family(
        load_arm_parameters(CONFIG), n_modes=11, damping=0.015,
        actuator=ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7),
    )
    plant = family.at(0.19).plant
    assert plant.n_states == 26
    return plant


def _stable_two_input() -> Plant:
    """4 states, 2 inputs, 2 outputs, D != 0, damped poles (|z| < 0.99 at DT = 1e-3)."""
    a = np.array(
        [[0.0, 1.0, 0.0, 0.0], [-400.0, -8.0, 50.0, 0.0], [0.0, 0.0, 0.0, 1.0],
         [30.0, 0.0, -2500.0, -25.0]]
    )
    b = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 0.0], [-0.5, 2.0]])
    c = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 0.3, 0.0, 1.0]])
    d = np.array([[0.1, 0.0], [-0.2, 0.05]])
    return Plant(a, b, c, d)


def _biased_prbs(n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 0.4 + np.where(rng.random(n) < 0.5, -1.0, 1.0)  # mean 0.4 N m: the angle grows


def _steps(dp: DiscretePlant, u: np.ndarray) -> np.ndarray:
    return np.array([dp.step(float(v) if np.ndim(v) == 0 else v).copy() for v in u])


def _assert_rel(got: np.ndarray, ref: np.ndarray, rtol: float) -> None:
    """Column-wise relative error, scaled by each output's largest magnitude."""
    scale = np.max(np.abs(ref), axis=0, keepdims=True)
    assert np.all(scale > 0.0)
    err = np.max(np.abs(got - ref) / scale)
    assert err <= rtol, f"relative error {err:.3e} > {rtol:.1e}"


# -------------------------------------------------------------------------- ZOH matrices


def test_zoh_matrices_equal_scipy_cont2discrete(rom_plant: Plant) -> None:
    for plant, dt in ((rom_plant, DT), (_stable_two_input(), 1e-3)):
        ad, bd = zoh_discretise(plant, dt)
        ref = scipy.signal.cont2discrete((plant.A, plant.B, plant.C, plant.D), dt, method="zoh")
        np.testing.assert_allclose(ad, ref[0], rtol=0, atol=1e-12 * np.abs(ref[0]).max())
        np.testing.assert_allclose(bd, ref[1], rtol=0, atol=1e-12 * np.abs(ref[1]).max())
        dp = DiscretePlant(plant, dt)
        np.testing.assert_array_equal(dp.Ad, ad)
        np.testing.assert_array_equal(dp.Cd, plant.C)
        np.testing.assert_array_equal(dp.Dd, plant.D)


def test_zoh_of_double_integrator_is_exact() -> None:
    # J theta'' = tau: Ad = [[1, T], [0, 1]], Bd = [T^2 / (2J), T / J].
    j, t = 0.0435, 2e-4
    plant = Plant([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / j]], [[1.0, 0.0]], [[0.0]])
    ad, bd = zoh_discretise(plant, t)
    np.testing.assert_allclose(ad, [[1.0, t], [0.0, 1.0]], rtol=1e-15, atol=0)
    np.testing.assert_allclose(bd[:, 0], [t**2 / (2 * j), t / j], rtol=1e-14)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf])
def test_bad_sample_time_is_rejected(dt: float) -> None:
    with pytest.raises(SimulationError, match="Sample time dt must be a positive finite"):
        DiscretePlant(_stable_two_input(), dt)


# ------------------------------------------------------------------- batch versus steps


@pytest.mark.parametrize("n", [64 * 40, 64 * 31 + 17, 50])
def test_simulate_equals_steps_with_growing_angle(rom_plant: Plant, n: int) -> None:
    u = _biased_prbs(n)
    batch = DiscretePlant(rom_plant, DT).simulate(u)
    stepper = DiscretePlant(rom_plant, DT)
    ref = _steps(stepper, u)
    assert batch.shape == (n, 3)
    i_angle = rom_plant.output_index("motor_angle")
    if n > 1000:
        assert ref[-1, i_angle] > 10 * abs(ref[n // 10, i_angle])  # ever-growing angle
    _assert_rel(batch, ref, 1e-10)


def test_simulate_with_x0_and_small_chunks_leaves_the_final_state(rom_plant: Plant) -> None:
    rng = np.random.default_rng(3)
    x0 = rng.standard_normal(rom_plant.n_states) * 1e-3
    u = _biased_prbs(64 * 9 + 5, seed=11)
    batch_plant = DiscretePlant(rom_plant, DT)
    batch = batch_plant.simulate(u, x0=x0, chunk_blocks=2)  # 5 chunks of 2 blocks (last 1)
    stepper = DiscretePlant(rom_plant, DT, x0=x0)
    ref = _steps(stepper, u)
    _assert_rel(batch, ref, 1e-10)
    np.testing.assert_allclose(
        batch_plant.state, stepper.state, rtol=0, atol=1e-10 * np.abs(stepper.state).max()
    )
    # Continuing: a second call starts from the state the first one left.
    more = _biased_prbs(300, seed=12)
    _assert_rel(batch_plant.simulate(more), _steps(stepper, more), 1e-10)


def test_simulate_two_inputs_with_feedthrough() -> None:
    plant = _stable_two_input()
    dt = 1e-3
    rng = np.random.default_rng(5)
    u = np.column_stack([_biased_prbs(64 * 12 + 33), rng.standard_normal(64 * 12 + 33)])
    x0 = np.array([0.1, -0.2, 0.05, 0.0])
    batch = DiscretePlant(plant, dt).simulate(u, x0=x0)
    ref = _steps(DiscretePlant(plant, dt, x0=x0), u)
    _assert_rel(batch, ref, 1e-10)
    # y[0] = C x0 + D u[0]: the feedthrough acts in the same sample.
    np.testing.assert_allclose(batch[0], plant.C @ x0 + plant.D @ u[0], rtol=1e-14)


def test_simulate_equals_scipy_dlsim(rom_plant: Plant) -> None:
    n = 64 * 50 + 9
    u = _biased_prbs(n, seed=21)
    rng = np.random.default_rng(8)
    x0 = rng.standard_normal(rom_plant.n_states) * 1e-4
    dp = DiscretePlant(rom_plant, DT)
    got = dp.simulate(u, x0=x0)
    system = (dp.Ad, dp.Bd, dp.Cd, dp.Dd, DT)
    _, ref, _ = scipy.signal.dlsim(system, u, x0=x0)
    _assert_rel(got, ref, 1e-10)
    two = _stable_two_input()
    dp2 = DiscretePlant(two, 1e-3)
    u2 = rng.standard_normal((1000, 2))
    _, ref2, _ = scipy.signal.dlsim((dp2.Ad, dp2.Bd, dp2.Cd, dp2.Dd, 1e-3), u2)
    _assert_rel(dp2.simulate(u2), ref2, 1e-10)


def test_step_accepts_scalars_and_length_one_arrays(rom_plant: Plant) -> None:
    a, b, c = (DiscretePlant(rom_plant, DT) for _ in range(3))
    for v in (1.0, -0.5, 2.0):
        ya = a.step(v).copy()
        yb = b.step(np.array([v])).copy()
        yc = c.step(np.float64(v)).copy()
        np.testing.assert_array_equal(ya, yb)
        np.testing.assert_array_equal(ya, yc)


def test_output_does_not_advance(rom_plant: Plant) -> None:
    dp = DiscretePlant(rom_plant, DT)
    dp.simulate(np.ones(100))
    x = dp.state
    y = dp.output()
    np.testing.assert_array_equal(dp.state, x)
    np.testing.assert_allclose(y, rom_plant.C @ x, rtol=1e-14)
    np.testing.assert_allclose(dp.step(0.0), y, rtol=1e-14)


# ------------------------------------------------------------------- frequency response


def test_frequency_response_equals_dft_of_impulse_response() -> None:
    plant = _stable_two_input()
    dt = 1e-3
    dp = DiscretePlant(plant, dt)
    n = 8192  # slowest pole |z| = exp(-4 * 1e-3) -> |z|^n ~ 6e-15
    impulse_out = np.empty((n, 2, 2))
    for j in range(2):
        u = np.zeros((n, 2))
        u[0, j] = 1.0
        impulse_out[:, :, j] = dp.simulate(u, x0=np.zeros(4))
    omega = np.linspace(0.0, math.pi / dt, 57)
    k = np.arange(n)
    kernel = np.exp(-1j * np.outer(omega * dt, k))  # (w, n)
    ref = np.einsum("wn,npm->pmw", kernel, impulse_out)
    got = dp.frequency_response(omega)
    assert got.shape == (2, 2, omega.size)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def _exact_response(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, z: complex
) -> np.ndarray:
    """``C (z I - A)^-1 B + D`` in exact rational arithmetic (the float entries taken as exact).

    Gauss-Jordan elimination over complex rationals (pairs of Fractions), rounded once at the
    end: the reference for the floating-point evaluation, free of any rounding on the way.
    """
    n, m = b.shape

    Pair = tuple[Fraction, Fraction]

    def mul(x: Pair, y: Pair) -> Pair:
        return (x[0] * y[0] - x[1] * y[1], x[0] * y[1] + x[1] * y[0])

    zr, zi = Fraction(z.real), Fraction(z.imag)
    rows = []
    for i in range(n):
        row = [
            ((zr if i == j else Fraction(0)) - Fraction(a[i, j]), zi if i == j else Fraction(0))
            for j in range(n)
        ]
        rows.append(row + [(Fraction(b[i, k]), Fraction(0)) for k in range(m)])
    for col in range(n):
        piv = max(
            range(col, n),
            key=lambda r: abs(float(rows[r][col][0])) + abs(float(rows[r][col][1])),
        )
        rows[col], rows[piv] = rows[piv], rows[col]
        pr, pi = rows[col][col]
        den = pr * pr + pi * pi
        inv = (pr / den, -pi / den)
        rows[col] = [mul(v, inv) for v in rows[col]]
        for r in range(n):
            f = rows[r][col]
            if r != col and (f[0] or f[1]):
                rows[r] = [
                    (v[0] - g[0], v[1] - g[1])
                    for v, g in zip(rows[r], (mul(f, w) for w in rows[col]))
                ]
    out = np.empty((c.shape[0], m), dtype=complex)
    for i in range(c.shape[0]):
        for k in range(m):
            acc_r, acc_i = Fraction(d[i, k]), Fraction(0)
            for j in range(n):
                cij = Fraction(c[i, j])
                acc_r += cij * rows[j][n + k][0]
                acc_i += cij * rows[j][n + k][1]
            out[i, k] = complex(float(acc_r), float(acc_i))
    return out


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")
def test_frequency_response_equals_dlti_freqresp() -> None:
    plant = _stable_two_input()
    dt = 1e-3
    dp = DiscretePlant(plant, dt)
    omega = np.linspace(1.0, math.pi / dt, 61)
    got = dp.frequency_response(omega)
    for i in range(2):
        for j in range(2):
            dlti = scipy.signal.dlti(dp.Ad, dp.Bd[:, [j]], dp.Cd[[i]], dp.Dd[[i]][:, [j]], dt=dt)
            _, ref = scipy.signal.dfreqresp(dlti, w=omega * dt)
            # scipy's dlti evaluates through zeros and poles (polynomial roots), which near
            # z = 1 is itself only good to ~1e-7: where the two differ most, the exact value
            # decides (ours to 1e-12).
            err = np.abs(got[i, j] - ref) / np.abs(ref)
            assert err.max() < 1e-6
            k = int(np.argmax(err))
            z = complex(np.exp(1j * omega[k] * dt))
            exact = _exact_response(dp.Ad, dp.Bd, dp.Cd, dp.Dd, z)
            assert abs(got[i, j, k] - exact[i, j]) <= 1e-12 * abs(exact[i, j])
            if err.max() > 1e-9:
                assert abs(ref[k] - exact[i, j]) > 1e3 * abs(got[i, j, k] - exact[i, j])


@pytest.mark.parametrize("omega", [0.01, 1.0, 1000.0, 15000.0])
def test_rom_frequency_response_equals_exact_arithmetic(rom_plant: Plant, omega: float) -> None:
    # Near z = 1 (low frequency) the rigid-body double pole makes the evaluation delicate: the
    # acceleration output cancels terms of size 1/|z - 1|^2. Exact rational reference.
    dp = DiscretePlant(rom_plant, DT)
    z = complex(np.exp(1j * omega * DT))
    ref = _exact_response(dp.Ad, dp.Bd, dp.Cd, dp.Dd, z)
    got = dp.frequency_response([omega])[:, :, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    cont = rom_plant.frequency_response([omega])[:, :, 0]
    ref_c = _exact_response(rom_plant.A, rom_plant.B, rom_plant.C, rom_plant.D, 1j * omega)
    np.testing.assert_allclose(cont, ref_c, rtol=1e-12)


def test_rom_frequency_response_follows_the_continuous_one(rom_plant: Plant) -> None:
    # Well below the first (anti-)resonance (~60 rad/s for the motor velocity) the ZOH model is
    # the continuous one times the half-sample delay e^{-j w T / 2}, up to O((w T)^2) < 2e-5
    # and the modes' aliasing: 1e-3.
    dp = DiscretePlant(rom_plant, DT)
    omega = np.logspace(0.0, 1.3, 20)
    got = dp.frequency_response(omega)
    cont = rom_plant.frequency_response(omega)
    delay = np.exp(-0.5j * omega * DT)
    for name in ("motor_angle", "motor_velocity", "arm_acceleration"):
        i = rom_plant.output_index(name)
        np.testing.assert_allclose(got[i, 0], cont[i, 0] * delay, rtol=1e-3, err_msg=name)


# -------------------------------------------------------------------------------- errors


def test_input_errors(rom_plant: Plant) -> None:
    dp = DiscretePlant(rom_plant, DT)
    with pytest.raises(SimulationError, match=r"Input sequence expected shape \(N, 1\)"):
        dp.simulate(np.zeros((10, 2)))
    with pytest.raises(SimulationError, match=r"Input sequence expected shape \(N, 1\)"):
        dp.simulate(np.zeros((2, 3, 1)))
    u = np.zeros(200)
    u[150] = math.nan
    with pytest.raises(SimulationError, match="Input sequence contains NaN or infinite"):
        dp.simulate(u)
    u[150] = math.inf
    with pytest.raises(SimulationError, match="NaN or infinite"):
        dp.simulate(u)
    np.testing.assert_array_equal(dp.state, 0.0)  # nothing ran
    with pytest.raises(SimulationError, match=r"Initial state expected shape \(26,\)"):
        dp.reset(np.zeros(25))
    x = np.zeros(26)
    x[3] = math.nan
    with pytest.raises(SimulationError, match="Initial state contains NaN"):
        dp.simulate(np.zeros(5), x0=x)
    two = DiscretePlant(_stable_two_input(), 1e-3)
    with pytest.raises(SimulationError, match=r"expected shape \(N, 2\)"):
        two.simulate(np.zeros(10))


def test_output_with_feedthrough_for_scalar_and_array_inputs() -> None:
    plant = _stable_two_input()
    single = Plant(plant.A, plant.B[:, [1]], plant.C, plant.D[:, [1]])  # D != 0, one input
    dp = DiscretePlant(single, 1e-3, x0=[0.1, -0.2, 0.05, 0.3])
    x = dp.state
    ref = single.C @ x + single.D[:, 0] * 0.7
    np.testing.assert_allclose(dp.output(0.7), ref, rtol=1e-15)
    np.testing.assert_array_equal(dp.output(0.7), dp.output(np.array([0.7])))
    np.testing.assert_array_equal(dp.output(0.7), dp.output(np.float64(0.7)))
    np.testing.assert_array_equal(dp.state, x)
