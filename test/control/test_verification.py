"""Tests of the independent controller verification (flexarm_ros.control.verification)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import control
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from plantset import dense_omega, fixed_filter, plant_set, sensitivity_peaks  # noqa: E402

from flexarm_ros.control.hinf_region import Constraint, FrfPlant  # noqa: E402
from flexarm_ros.control.verification import hinf_norm, verify_controller  # noqa: E402
from flexarm_ros.errors import ControlError  # noqa: E402
from flexarm_ros.model.plant import Plant  # noqa: E402

KP, KI = 10.0, 1200.0


@pytest.fixture(scope="module")
def plants() -> tuple[Plant, ...]:
    return plant_set()


@pytest.fixture(scope="module")
def filt() -> Plant:
    return fixed_filter()


@pytest.mark.parametrize("zeta", [0.5, 0.1, 0.01])
def test_hinf_norm_of_second_order_system_matches_closed_form(zeta):
    wn = 300.0
    a = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    b = np.array([[0.0], [wn**2]])
    c = np.array([[1.0, 0.0]])
    d = np.zeros((1, 1))
    norm, freq = hinf_norm(a, b, c, d, rtol=1e-12)
    assert norm == pytest.approx(1 / (2 * zeta * math.sqrt(1 - zeta**2)), rel=1e-9)
    assert freq == pytest.approx(wn * math.sqrt(1 - 2 * zeta**2), rel=1e-4)


def test_hinf_norm_of_a_low_pass_peaks_at_dc():
    norm, freq = hinf_norm([[-2.0]], [[1.0]], [[3.0]], [[0.0]])
    assert norm == pytest.approx(1.5, rel=1e-9)
    assert freq == pytest.approx(0.0, abs=1e-9)


def test_hinf_norm_refuses_unstable_systems():
    with pytest.raises(ControlError, match="stable"):
        hinf_norm([[1.0]], [[1.0]], [[1.0]], [[0.0]])


def test_hamiltonian_sweep_and_slycot_agree_on_the_plant_set(plants, filt):
    cons = [Constraint("S", 1.4), Constraint("T", 1.3), Constraint("CS", 20.0),
            Constraint("PS", 0.1)]
    report = verify_controller(plants, cons, KP, KI, fixed=filt)
    assert len(report.norms) == 20
    for item in report.norms:
        assert item.method == "hamiltonian"
        assert item.hamiltonian_norm == pytest.approx(item.sweep_norm, rel=1e-7)
    # slycot (SLICOT AB13DD) on python-control's loop for the sensitivities
    for k, plant in enumerate(plants):
        p_ss = control.ss(plant.A, plant.B, plant.C, plant.D)
        c_ss = control.series(control.tf([KP, KI], [1, 0]), control.ss(filt.A, filt.B, filt.C,
                                                                        filt.D))
        s_ss = control.feedback(1, control.series(control.ss(c_ss), p_ss))
        ref = control.norm(s_ss, p="inf", method="slycot")
        assert report.norms[4 * k].norm == pytest.approx(ref, rel=1e-6)


def test_sensitivity_norm_matches_the_dense_reference_sweep(plants, filt):
    report = verify_controller(plants, [Constraint("S", 1.4)], KP, KI, fixed=filt)
    omega = dense_omega(plants)
    fr = filt.frequency_response(omega)[0, 0]
    for item, plant in zip(report.norms, plants, strict=True):
        pt = plant.frequency_response(omega)[0, 0] * fr
        ref = float(sensitivity_peaks(pt, omega, np.array(KP), np.array(KI)))
        assert item.norm >= ref * (1 - 1e-12)
        assert item.norm == pytest.approx(ref, rel=1e-4)
    assert report.binding_plant == "l=200mm"
    assert all(s.stable and s.method == "poles" for s in report.stability)
    assert all(s.max_real_part < 0 for s in report.stability)


def test_weighted_norm_includes_the_weight(plants, filt):
    w = Plant([[-100.0]], [[1.0]], [[100.0 * 2.0]], [[0.0]])  # 2 * 100 / (s + 100)
    report = verify_controller(plants[:1], [Constraint("S", 1.0, weight=w)], KP, KI, fixed=filt)
    omega = np.geomspace(1e-2, 1e5, 200000)
    s_abs = 1 / np.abs(1 + (KP + KI / (1j * omega)) * filt.frequency_response(omega)[0, 0]
                       * plants[0].frequency_response(omega)[0, 0])
    ref = np.max(np.abs(200.0 / (1j * omega + 100.0)) * s_abs)
    assert report.norms[0].norm == pytest.approx(ref, rel=1e-5)
    assert report.norms[0].norm >= ref * (1 - 1e-12)


def test_gain_margin_of_a_third_order_loop():
    # L = kp / ((s + 1)(s + 2)(s + 3)): phase crossover at sqrt(11), GM = 60 / kp
    plant = Plant(
        [[-1.0, 1.0, 0.0], [0.0, -2.0, 1.0], [0.0, 0.0, -3.0]],
        [[0.0], [0.0], [1.0]],
        [[1.0, 0.0, 0.0]],
        [[0.0]],
    )
    report = verify_controller([plant], [Constraint("S", 10.0)], 12.0, 0.0)
    assert report.margins[0].gain_margin == pytest.approx(5.0, rel=1e-4)
    assert report.stability[0].stable
    unstable = verify_controller([plant], [Constraint("S", 10.0)], 70.0, 0.0)
    assert not unstable.stability[0].stable
    assert not unstable.feasible
    assert unstable.stability[0].unstable_count == 2


def test_nyquist_count_for_an_open_loop_unstable_frf():
    # P = 1 / (s - 1): proportional control stabilises iff kp > 1
    omega = np.geomspace(1e-3, 1e4, 4000)
    frf = FrfPlant(omega, 1 / (1j * omega - 1), unstable_poles=1, name="unstable")
    cons = [Constraint("S", 10.0)]
    good = verify_controller([frf], cons, 2.0, 0.0)
    bad = verify_controller([frf], cons, 0.5, 0.0)
    assert good.stability[0].stable and good.stability[0].method == "nyquist"
    assert not bad.stability[0].stable
    assert bad.stability[0].unstable_count == 1
    # |S| = |s - 1| / |s + kp - 1| peaks at omega -> 0 with value 1 / (kp - 1) for kp = 1.5
    mid = verify_controller([frf], cons, 1.5, 0.0)
    assert mid.norms[0].norm == pytest.approx(2.0, rel=1e-4)


def test_frf_and_model_verification_agree(plants, filt):
    omega = np.geomspace(1.0, 1e5, 30000)
    frfs = [FrfPlant(omega, p.frequency_response(omega)[0, 0], integrators=1) for p in plants]
    model = verify_controller(plants, [Constraint("S", 1.4)], KP, KI, fixed=filt)
    data = verify_controller(frfs, [Constraint("S", 1.4)], KP, KI, fixed=filt)
    assert all(s.stable for s in data.stability)
    for a, b in zip(model.norms, data.norms, strict=True):
        assert b.norm <= a.norm * (1 + 1e-9)
        assert b.norm == pytest.approx(a.norm, rel=1e-3)


def test_robust_worst_case_matches_disc_sampling(plants, filt):
    omega = np.geomspace(50.0, 5000.0, 1500)
    resp = plants[4].frequency_response(omega)[0, 0]
    radius = 0.05 * np.abs(resp)
    frf = FrfPlant(omega, resp, radius=radius, integrators=1)
    # the FRF band does not reach down to the integrators: compare norms only (no Nyquist)
    c_resp = (KP + KI / (1j * omega)) * filt.frequency_response(omega)[0, 0]
    theta = np.linspace(0, 2 * np.pi, 721)
    pp = resp[:, None] + radius[:, None] * np.exp(1j * theta)[None, :]
    cr = c_resp[:, None]
    sampled = {
        "S": np.max(np.abs(1 / (1 + cr * pp))),
        "T": np.max(np.abs(cr * pp / (1 + cr * pp))),
        "PS": np.max(np.abs(pp / (1 + cr * pp))),
        "CS": np.max(np.abs(cr / (1 + cr * pp))),
    }
    from flexarm_ros.control import verification as ver

    for kind, ref in sampled.items():
        worst = np.max(ver._worst_abs(kind, c_resp, resp, radius))
        assert worst >= ref * (1 - 1e-9)
        assert worst == pytest.approx(ref, rel=1e-4)
    assert frf.radius is not None


def test_report_to_dict_is_json(plants, filt):
    report = verify_controller(plants[:2], [Constraint("S", 1.4)], KP, KI, fixed=filt)
    text = json.dumps(report.to_dict(), allow_nan=False)
    back = json.loads(text)
    assert back["binding_plant"] == report.binding_plant
    assert len(back["stability"][0]["poles"]) == plants[0].n_states + filt.n_states + 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "fast"}, "method"),
        ({"kp": math.nan}, "finite"),
    ],
)
def test_invalid_verification_options_raise(plants, filt, kwargs, match):
    args = {"kp": KP, "ki": KI}
    args.update({k: v for k, v in kwargs.items() if k in args})
    options = {k: v for k, v in kwargs.items() if k not in args}
    with pytest.raises(ControlError, match=match):
        verify_controller(plants[:1], [Constraint("S", 1.4)], args["kp"], args["ki"],
                          fixed=filt, **options)
