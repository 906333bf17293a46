"""Tests of the H-infinity region of a PI controller (flexarm_ros.control.hinf_region).

The reference numbers come from independent computations: a brute-force (kp, ki) grid on a
dense frequency grid (test/control/plantset.py), the Hamiltonian/sweep verification, discrete
closed-loop poles assembled by hand, and closed-form sensitivities at single frequencies.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

sys.path.insert(0, str(Path(__file__).parent))

from plantset import (  # noqa: E402
    brute_force_max_ki,
    closed_loop_stable,
    dense_omega,
    filter_response,
    fixed_filter,
    plant_set,
    sensitivity_peaks,
)

from flexarm_ros.control import hinf_region as hr  # noqa: E402
from flexarm_ros.control.hinf_region import (  # noqa: E402
    Constraint,
    FrfPlant,
    RegionProblem,
    compute_region,
    find_optimum,
    tustin_integrator,
)
from flexarm_ros.control.verification import verify_controller, verify_optimum  # noqa: E402
from flexarm_ros.errors import ControlError  # noqa: E402
from flexarm_ros.model.plant import Plant, evaluate_state_space  # noqa: E402

MS = 1.4


@pytest.fixture(scope="module")
def plants() -> tuple[Plant, ...]:
    return plant_set()


@pytest.fixture(scope="module")
def filt() -> Plant:
    return fixed_filter()


@pytest.fixture(scope="module")
def problem(plants, filt) -> RegionProblem:
    return RegionProblem(plants, [Constraint("S", MS)], fixed=filt)


@pytest.fixture(scope="module")
def optimum(problem):
    return find_optimum(problem)


def _skogestad_weight(wb: float, m: float = 2.0, a: float = 1e-4) -> Plant:
    """Second-order performance weight ((s/sqrt(M) + wb) / (s + wb sqrt(A)))^2 as a Plant."""
    num = np.polymul([1 / math.sqrt(m), wb], [1 / math.sqrt(m), wb])
    den = np.polymul([1, wb * math.sqrt(a)], [1, wb * math.sqrt(a)])
    a_, b_, c_, d_ = scipy.signal.tf2ss(num, den)
    return Plant(a_, b_, c_, d_)


# ------------------------------------------------------------------------------------------
# Geometry at one frequency (closed forms)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["S", "T", "PS", "CS"])
def test_forbidden_interval_ends_have_weighted_sensitivity_gamma(kind):
    # One frequency, one kp line: the ends of the forbidden ki interval(s) of the quadratic
    # (conic) condition are exactly where |W S_*| = gamma; inside it is >= gamma.
    rng = np.random.default_rng(3)
    omega = np.array([150.0, 900.0, 2500.0])
    p = np.array([0.02 - 0.09j, -0.004 - 0.01j, 0.0008 + 0.002j])
    f = np.array([0.97 - 0.05j, 0.6 - 0.5j, 0.1 - 0.2j])
    w = np.array([1.3 + 0.2j, 0.8 - 0.1j, 2.0 + 0.0j])
    gamma = {"S": 1.4, "T": 1.2, "PS": 0.05, "CS": 40.0}[kind]
    integ = 1.0 / (1j * omega)
    for kp in rng.uniform(1.0, 30.0, size=4):
        b0, b1, c1 = hr._kind_coefficients(kind, np.abs(w), p, f, np.zeros(3))
        b = b0 + b1 / gamma
        c = c1 / gamma
        e0 = 1.0 + kp * f * p
        e1 = integ * f * p
        a2 = np.abs(e1) ** 2 - b**2 * np.abs(integ) ** 2
        a1 = 2 * np.real(np.conj(e1) * e0) - 2 * b**2 * np.real(np.conj(integ) * kp)
        a0 = np.abs(e0) ** 2 - b**2 * kp**2 - c**2
        lo, hi = hr._quadratic_slots(a2[None], a1[None], a0[None], np.abs(e1)[None] ** 2)
        for k in range(3):
            ends = [v for v in (*lo[0, k], *hi[0, k]) if np.isfinite(v)]
            for ki in ends:
                cr = (kp + ki * integ[k]) * f[k]
                s_star = {
                    "S": 1 / (1 + cr * p[k]),
                    "T": cr * p[k] / (1 + cr * p[k]),
                    "PS": p[k] / (1 + cr * p[k]),
                    "CS": cr / (1 + cr * p[k]),
                }[kind]
                assert abs(abs(w[k] * s_star) - gamma) < 1e-9 * gamma
            for j in range(lo.shape[2]):
                if np.isfinite(lo[0, k, j]) and np.isfinite(hi[0, k, j]):
                    mid = 0.5 * (lo[0, k, j] + hi[0, k, j])
                    cr = (kp + mid * integ[k]) * f[k]
                    val = hr._ratios(Constraint(kind, gamma), kp, mid, p[k:k + 1], f[k:k + 1],
                                     integ[k:k + 1], w[k:k + 1], np.zeros(1))[0]
                    assert val >= 1.0 - 1e-12


def test_sensitivity_ellipse_is_axis_aligned_with_notes_centre_and_axes():
    # The S condition at omega is the ellipse centred at (-Re 1/P~, omega Im 1/P~) with
    # semi-axes rho and omega rho, rho = |W| / (gamma |P~|) (notes, hinf-region-math.md).
    omega, pt, gamma = 700.0, 0.013 - 0.021j, 1.4
    rho = 1.0 / (gamma * abs(pt))
    u0, v0 = -(1 / pt).real, omega * (1 / pt).imag
    integ = np.array([1 / (1j * omega)])
    for kp in np.linspace(u0 - 0.9 * rho, u0 + 0.9 * rho, 7):
        e0 = np.array([1 + kp * pt])
        e1 = integ * pt
        lo, hi = hr._quadratic_slots(
            np.abs(e1)[None] ** 2,
            (2 * np.real(np.conj(e1) * e0))[None],
            (np.abs(e0) ** 2 - 1 / gamma**2)[None],
            np.abs(e1)[None] ** 2,
        )
        half = omega * rho * math.sqrt(1 - ((kp - u0) / rho) ** 2)
        assert lo[0, 0, 0] == pytest.approx(v0 - half, rel=1e-10, abs=1e-8)
        assert hi[0, 0, 0] == pytest.approx(v0 + half, rel=1e-10, abs=1e-8)


def test_robust_interval_ends_are_worst_case_over_the_disc():
    # Robust S and PS use the quartic; at the ends the worst case over |P - P_hat| <= r equals
    # gamma, checked by sampling the disc boundary densely (independent of the formula).
    omega = np.array([400.0])
    p = np.array([0.011 - 0.018j])
    f = np.array([0.9 - 0.2j])
    r = np.array([0.15 * abs(p[0])])
    integ = 1 / (1j * omega)
    theta = np.linspace(0, 2 * np.pi, 20001)
    for kind, gamma in (("S", 1.4), ("PS", 0.02)):
        b0, b1, c1 = hr._kind_coefficients(kind, np.ones(1), p, f, r)
        b, c = b0 + b1 / gamma, c1 / gamma
        for kp in (5.0, 12.0, 20.0):
            e0 = 1 + kp * f * p
            lo, hi = hr._quartic_slots(e0, integ * f * p, np.array([kp + 0j]), integ, b, c)
            # ends of the union of the slots (adjacent violating segments merge)
            slots = sorted((a, z) for a, z in zip(lo[0], hi[0], strict=True) if z > a)
            merged: list[list[float]] = []
            for a, z in slots:
                if merged and a <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], z)
                else:
                    merged.append([a, z])
            ends = [v for iv in merged for v in iv if np.isfinite(v)]
            assert ends, "the line must cut the robust forbidden set"
            for ki in ends:
                cr = (kp + ki * integ[0]) * f[0]
                pp = p[0] + r[0] * np.exp(1j * theta)
                worst_s = np.max(np.abs(1 / (1 + cr * pp)))
                if kind == "S":
                    assert worst_s == pytest.approx(gamma, rel=1e-6)
                else:
                    # PS uses the bound |P|max * |S|max (sufficient condition)
                    bound = (abs(p[0]) + r[0]) * worst_s
                    assert bound == pytest.approx(gamma, rel=1e-6)


# ------------------------------------------------------------------------------------------
# The paper-like five-plant set (eqs. 46-48)
# ------------------------------------------------------------------------------------------


def test_max_ki_optimum_agrees_with_brute_force_grid(plants, filt, optimum):
    bf = brute_force_max_ki(plants, filt, MS, (0.2, 15.0), (1.0, 2500.0), n_grid=31, keep=2)
    assert optimum.feasible
    assert optimum.criterion == "max_ki"
    assert abs(optimum.kp - bf.kp) / bf.kp < 5e-3
    assert abs(optimum.ki - bf.ki) / bf.ki < 5e-3
    # the grid point is admissible, so the exact maximum cannot be below it
    assert optimum.ki >= bf.ki * (1 - 1e-6)


def test_max_ki_optimum_verifies_with_ms_and_an_active_plant(problem, optimum):
    report = verify_optimum(problem, optimum)
    assert report.feasible
    norms = [n.norm for n in report.norms]
    assert max(norms) <= MS + 1e-4
    assert max(norms) >= MS - 1e-3
    assert all(s.stable for s in report.stability)
    # the load at 200 mm is the most detrimental case (sec. 3.7)
    assert report.binding_plant == "l=200mm"
    assert optimum.binding_plant == "l=200mm"
    assert any(a.plant == "l=200mm" for a in optimum.active)
    # the region's binding sample is at one of the verified peaks of that plant
    assert min(abs(optimum.binding_frequency - f) / f for f in (189.7, 1221.6)) < 5e-3


def test_max_ki_is_the_top_of_the_region_and_region_is_open_above(problem, optimum, plants, filt):
    omega = dense_omega(plants)
    fr = filt.frequency_response(omega)[0, 0]
    pts = [p.frequency_response(omega)[0, 0] * fr for p in plants]

    def worst(kp: float, ki: float) -> float:
        return max(float(sensitivity_peaks(pt, omega, np.array(kp), np.array(ki))) for pt in pts)

    assert worst(optimum.kp, optimum.ki * (1 - 1e-3)) < MS
    assert worst(optimum.kp, optimum.ki * (1 + 1e-3)) > MS
    # moving kp either way at the same ki leaves the region (a corner of two peaks)
    assert worst(optimum.kp * (1 - 2e-3), optimum.ki) > MS
    assert worst(optimum.kp * (1 + 2e-3), optimum.ki) > MS


def test_region_intervals_are_level_sets_and_contain_the_optimum(problem, optimum, plants, filt):
    region = compute_region(problem, n_kp=41)
    assert not region.is_empty
    kp, low, high = region.envelope()
    assert np.nanmax(high) <= optimum.ki * (1 + 1e-6)
    assert np.nanmax(high) >= optimum.ki * (1 - 0.05)
    omega = dense_omega(plants)
    fr = filt.frequency_response(omega)[0, 0]
    pts = [p.frequency_response(omega)[0, 0] * fr for p in plants]
    checked = 0
    for j in range(0, kp.size, 5):
        for lo_j, hi_j in region.intersection[j]:
            if hi_j < 20.0:
                continue
            peak = max(
                float(sensitivity_peaks(pt, omega, np.array(kp[j]), np.array(hi_j))) for pt in pts
            )
            assert peak == pytest.approx(MS, rel=3e-3)
            mid = 0.5 * (lo_j + hi_j)
            assert all(closed_loop_stable(p, filt, kp[j], mid) for p in plants)
            checked += 1
    assert checked >= 3
    # per plant regions contain the intersection; the 200 mm plant's region is the smallest
    areas = [np.nansum(region.envelope(k)[2] - region.envelope(k)[1]) for k in range(5)]
    assert int(np.argmin(areas)) == 4
    json.dumps(region.to_dict(), allow_nan=False)


def test_frf_data_give_the_model_result_within_sampling_error(plants, filt, optimum):
    omega = np.geomspace(1.0, 1e5, 6000)
    frfs = [
        FrfPlant(omega, p.frequency_response(omega)[0, 0], integrators=1, name=f"frf{k}")
        for k, p in enumerate(plants)
    ]
    opt = find_optimum(RegionProblem(frfs, [Constraint("S", MS)], fixed=filt))
    assert opt.feasible
    assert opt.binding_plant == "frf4"
    assert abs(opt.kp - optimum.kp) / optimum.kp < 2e-3
    assert abs(opt.ki - optimum.ki) / optimum.ki < 2e-3
    # sampled constraints are fewer, so the sampled optimum is not below the exact one
    assert opt.ki >= optimum.ki * (1 - 1e-6)


def test_callable_fixed_part_and_nyquist_test_give_the_state_space_result(plants, optimum):
    opt = find_optimum(RegionProblem(plants, [Constraint("S", MS)], fixed=filter_response))
    assert opt.kp == pytest.approx(optimum.kp, rel=1e-6)
    assert opt.ki == pytest.approx(optimum.ki, rel=1e-6)


def test_multi_sensor_plants_with_a_hidden_angle_state_give_the_same_optimum(filt, optimum):
    # the motor angle is unobservable from the velocity: a closed-loop pole at 0 that feedback
    # cannot move and that is not part of S; the velocity channel is selected by name
    plants = plant_set(with_angle=True)
    assert plants[0].output_names == ("motor_angle", "motor_velocity")
    problem = RegionProblem(plants, [Constraint("S", MS)], fixed=filt)
    opt = find_optimum(problem)
    assert opt.kp == pytest.approx(optimum.kp, rel=1e-7)
    assert opt.ki == pytest.approx(optimum.ki, rel=1e-7)
    report = verify_optimum(problem, opt)
    assert report.feasible
    assert all(len(s.poles) == plants[0].n_states - 1 + filt.n_states + 1
               for s in report.stability)


def test_optimum_to_dict_is_json(optimum):
    text = json.dumps(optimum.to_dict(), allow_nan=False)
    back = json.loads(text)
    assert back["kp"] == pytest.approx(optimum.kp)
    assert back["binding_plant"] == optimum.binding_plant


def test_twenty_fifth_order_plants_keep_the_structure(filt):
    # the paper's order (25): seven more high modes barely move the optimum
    plants25 = plant_set(n_extra_modes=7)
    assert plants25[0].n_states == 25
    problem = RegionProblem(plants25, [Constraint("S", MS)], fixed=filt)
    opt = find_optimum(problem)
    report = verify_optimum(problem, opt)
    assert report.feasible
    assert MS - 1e-3 <= report.max_ratio * MS <= MS + 1e-4


# ------------------------------------------------------------------------------------------
# Other criteria and constraint kinds
# ------------------------------------------------------------------------------------------


def test_gain_margin_floor_is_met_and_active(problem, optimum):
    floor = 9.0
    opt = find_optimum(problem, criterion="max_ki_gain_margin", gain_margin_floor=floor)
    report = verify_optimum(problem, opt)
    margins = [m.gain_margin for m in report.margins]
    assert min(margins) >= floor * (1 - 1e-4)
    assert min(margins) <= floor * (1 + 1e-3)
    assert report.feasible
    assert opt.ki < optimum.ki
    assert opt.gain_margin_floor == floor


def test_center_is_deep_inside_the_region(problem, plants, filt, optimum):
    opt = find_optimum(problem, criterion="center")
    assert opt.criterion == "center"
    assert 0.05 < opt.distance < 0.5
    report = verify_optimum(problem, opt)
    assert report.feasible
    assert report.max_ratio < 0.98
    # a ring of the found radius (in the scaled plane) stays admissible; a larger one does not
    region = compute_region(problem, n_kp=61)
    _, low, high = region.envelope()
    ok = np.isfinite(high)
    sx = region.kp[ok][-1] - region.kp[ok][0]
    sy = np.nanmax(high) - np.nanmin(low)
    omega = dense_omega(plants)
    fr = filt.frequency_response(omega)[0, 0]
    pts = [p.frequency_response(omega)[0, 0] * fr for p in plants]
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)

    def admissible(radius: float) -> np.ndarray:
        kps = opt.kp + radius * sx * np.cos(angles)
        kis = opt.ki + radius * sy * np.sin(angles)
        peak = np.max([sensitivity_peaks(pt, omega, kps, kis) for pt in pts], axis=0)
        return (peak < MS) & (kis > 0)

    assert np.all(admissible(0.9 * opt.distance))
    assert not np.all(admissible(1.3 * opt.distance))


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        # |W_T| = 6 |s| / |s + 5000| exceeds gamma at high frequency: the T conic forbids the
        # complement of an interval there (a2 < 0); the controller-effort bound CS binds
        ([Constraint("T", 1.0, weight=Plant([[-5000.0]], [[1.0]], [[-30000.0]], [[6.0]]),
                     name="WT"), Constraint("CS", 16.0)], "CS<16"),
        ([Constraint("T", 1.3)], "T<1.3"),
    ],
)
def test_mixed_constraints_hold_at_the_optimum(plants, filt, optimum, extra, expected):
    problem = RegionProblem(plants, [Constraint("S", MS), *extra], fixed=filt)
    opt = find_optimum(problem)
    report = verify_optimum(problem, opt)
    assert report.feasible
    assert report.max_ratio <= 1 + 1e-6
    assert report.max_ratio >= 1 - 1e-3
    assert report.binding_constraint == expected
    assert opt.binding_constraint == expected or any(
        a.constraint == expected for a in opt.active
    )
    assert opt.ki < optimum.ki


def test_empty_region_reports_emptying_pair_and_best_gamma(plants, filt):
    perf = Constraint("S", 1.0, weight=_skogestad_weight(150.0), name="perf")
    cons = [Constraint("S", MS), perf]
    problem = RegionProblem(plants, cons, fixed=filt)
    opt = find_optimum(problem)
    assert not opt.feasible
    info = opt.infeasibility
    assert info is not None
    assert info.emptying_plant == "l=200mm"
    assert info.emptying_constraint in ("perf", "S<1.4")
    assert info.individually_empty == ()
    tau = info.best_gamma_scale
    assert 1.0 < tau < 1.5
    assert info.best_gammas[0] == pytest.approx(MS * tau)
    # independent check at the reported point: the worst ratio is tau
    report = verify_controller(plants, cons, info.best_kp, info.best_ki, fixed=filt)
    assert report.max_ratio == pytest.approx(tau, rel=2e-4)
    assert all(s.stable for s in report.stability)
    # a brute-force grid around the point (dense frequency grid) finds nothing better than tau
    omega = dense_omega(plants)
    fr = filt.frequency_response(omega)[0, 0]
    wperf = np.abs(cons[1].weight_response(omega))
    kk, ii = np.meshgrid(
        info.best_kp * (1 + np.linspace(-0.05, 0.05, 21)),
        info.best_ki * (1 + np.linspace(-0.05, 0.05, 21)),
        indexing="ij",
    )
    worst = np.zeros(kk.shape)
    for p in plants:
        pt = p.frequency_response(omega)[0, 0] * fr
        for kp_, ki_, idx in zip(kk.ravel(), ii.ravel(), np.ndindex(kk.shape), strict=True):
            s_abs = 1 / np.abs(1 + (kp_ + ki_ / (1j * omega)) * pt)
            worst[idx] = max(worst[idx], np.max(s_abs) / MS, np.max(wperf * s_abs))
    assert np.min(worst) >= tau * (1 - 1e-4)
    # relaxing the gammas by slightly more than tau makes the region non-empty
    relaxed = [Constraint(c.kind, c.gamma * tau * 1.003, c.weight, c.name) for c in cons]
    assert find_optimum(RegionProblem(plants, relaxed, fixed=filt)).feasible
    json.dumps(opt.to_dict(), allow_nan=False)


# ------------------------------------------------------------------------------------------
# Discrete implementation: Tustin PI and filter, ZOH plant
# ------------------------------------------------------------------------------------------


def test_tustin_integrator_matches_its_definition():
    t = 1e-4
    omega = np.array([10.0, 1000.0, 20000.0])
    z = np.exp(1j * omega * t)
    assert np.allclose(tustin_integrator(t)(omega), t / 2 * (z + 1) / (z - 1), rtol=1e-12)


def test_discrete_controller_and_zoh_plants(plants, filt):
    t = 1e-4
    omega = np.geomspace(1.0, math.pi / t, 5000)
    zgrid = np.exp(1j * omega * t)
    frfs, disc = [], []
    for k, p in enumerate(plants[::2]):
        ad, bd, cd, dd, _ = scipy.signal.cont2discrete((p.A, p.B, p.C, p.D), t, method="zoh")
        resp = evaluate_state_space(ad, bd, cd, dd, zgrid)[0, 0]
        frfs.append(FrfPlant(omega, resp, integrators=1, sample_time=t, name=f"zoh{k}"))
        disc.append((ad, bd, cd))
    af, bf, cf, df, _ = scipy.signal.cont2discrete(
        (filt.A, filt.B, filt.C, filt.D), t, method="bilinear"
    )

    def fd(w):
        return evaluate_state_space(af, bf, cf, df, np.exp(1j * np.asarray(w) * t))[0, 0]

    problem = RegionProblem(
        frfs, [Constraint("S", MS)], fixed=fd, integrator_response=tustin_integrator(t)
    )
    opt = find_optimum(problem)
    assert opt.feasible
    # independent discrete closed loop: plant ZOH, PI Tustin (A=1, B=1, C=ki T, D=kp+ki T/2)
    kp, ki = opt.kp, opt.ki
    ac = np.block([[np.ones((1, 1)), np.zeros((1, 4))], [bf * (ki * t), af]])
    bc = np.vstack([[[1.0]], bf * (kp + ki * t / 2)])
    cc = np.hstack([df * (ki * t), cf])
    dc = df * (kp + ki * t / 2)
    w_dense = np.geomspace(1.0, math.pi / t, 40000)
    peaks = []
    for ad, bd, cd in disc:
        acl = np.block([[ad - bd @ dc @ cd, bd @ cc], [-bc @ cd, ac]])
        assert np.max(np.abs(np.linalg.eigvals(acl))) < 1.0
        zz = np.exp(1j * w_dense * t)
        p_resp = evaluate_state_space(ad, bd, cd, np.zeros((1, 1)), zz)[0, 0]
        c_resp = (kp + ki * t / 2 * (zz + 1) / (zz - 1)) * fd(w_dense)
        peaks.append(np.max(1 / np.abs(1 + c_resp * p_resp)))
    assert max(peaks) <= MS * (1 + 1e-3)
    assert max(peaks) >= MS * (1 - 3e-3)


# ------------------------------------------------------------------------------------------
# Robust FRF design
# ------------------------------------------------------------------------------------------


def test_robust_frf_design_holds_for_every_plant_in_the_discs(plants, filt):
    omega = np.geomspace(1.0, 1e5, 2500)
    sel = (plants[0], plants[4])
    frfs = []
    for k, p in enumerate(sel):
        resp = p.frequency_response(omega)[0, 0]
        frfs.append(FrfPlant(omega, resp, radius=0.03 * np.abs(resp), integrators=1,
                             name=f"m{k}"))
    nominal = find_optimum(RegionProblem(frfs, [Constraint("S", MS)], fixed=filt))
    problem = RegionProblem(frfs, [Constraint("S", MS)], fixed=filt, robust=True)
    robust = find_optimum(problem)
    assert robust.ki < nominal.ki * 0.98
    report = verify_optimum(problem, robust)
    assert report.feasible
    assert report.max_ratio == pytest.approx(1.0, abs=1e-3)
    # the worst plant inside the discs, built line by line, reaches Ms and no more
    c_resp = (robust.kp + robust.ki / (1j * omega)) * filt.frequency_response(omega)[0, 0]
    worst = 0.0
    for frf in frfs:
        one = 1 + c_resp * frf.response
        delta = -frf.radius * (one / np.abs(one)) / (c_resp / np.abs(c_resp))
        worst = max(worst, np.max(1 / np.abs(1 + c_resp * (frf.response + delta))))
    assert worst == pytest.approx(MS, rel=1e-3)
    assert worst <= MS * (1 + 1e-6)


def test_from_variance_radius():
    omega = np.array([1.0, 2.0, 3.0])
    frf = FrfPlant.from_variance(omega, np.ones(3), np.array([4.0, 1.0, 0.0]), confidence=0.95)
    assert frf.radius is not None
    assert np.allclose(frf.radius, np.array([2.0, 1.0, 0.0]) * math.sqrt(-math.log(0.05)))


def test_unstable_plant_frf_nyquist_agrees_with_poles():
    # P = 1 / ((s - 1)(s/50 + 1)): PI needs kp > 1; FRF (Nyquist, 1 unstable pole) vs model.
    plant = Plant([[1.0, 1.0], [0.0, -50.0]], [[0.0], [50.0]], [[1.0, 0.0]], [[0.0]])
    omega = np.geomspace(1e-3, 1e5, 8000)
    frf = FrfPlant(omega, plant.frequency_response(omega)[0, 0], unstable_poles=1)
    cons = [Constraint("S", 2.0)]
    a = compute_region(RegionProblem([plant], cons), kp_range=(0.2, 20.0), n_kp=12)
    b = compute_region(RegionProblem([frf], cons), kp_range=(0.2, 20.0), n_kp=12)
    for ia, ib, kp in zip(a.intersection, b.intersection, a.kp, strict=True):
        assert len(ia) == len(ib)
        if kp < 1.0:
            assert ia == ()
        for (lo_a, hi_a), (lo_b, hi_b) in zip(ia, ib, strict=True):
            assert lo_b == pytest.approx(lo_a, rel=1e-3, abs=1e-6)
            assert hi_b == pytest.approx(hi_a, rel=1e-3)


# ------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Constraint("X", 1.4), "kind"),  # type: ignore[arg-type]
        (lambda: Constraint("S", 0.0), "gamma"),
        (lambda: Constraint("S", math.inf), "gamma"),
        (lambda: Constraint("S", 1.4, weight=3.0), "weight"),  # type: ignore[arg-type]
        (lambda: FrfPlant([1.0, 3.0, 2.0], [1, 1, 1]), "increasing"),
        (lambda: FrfPlant([1.0, 2.0, 3.0], [1, 1]), "shape"),
        (lambda: FrfPlant([1.0, 2.0, 3.0], [1, 1, 1], radius=[-1, 0, 0]), "radius"),
        (lambda: FrfPlant([1.0, 2.0, 4.0], [1, 1, 1], sample_time=1.0), "Nyquist"),
        (lambda: RegionProblem([], [Constraint("S", 1.4)]), "at least one plant"),
        (lambda: RegionProblem([FrfPlant([1.0, 2, 3], [1, 1, 1])], []), "constraints"),
        (lambda: RegionProblem([FrfPlant([1.0, 2, 3], [1, 1, 1])], [Constraint("S", 2)],
                               ki_range=(5.0, 1.0)), "ki_range"),
        (lambda: RegionProblem([FrfPlant([1.0, 2, 3], [1, 1, 1])], [Constraint("S", 2)],
                               robust=True), "radius"),
        (lambda: tustin_integrator(-1.0), "sample_time"),
    ],
)
def test_invalid_inputs_raise(build, match):
    with pytest.raises(ControlError, match=match):
        build()


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"criterion": "best"}, "criterion"),
        ({"criterion": "max_ki_gain_margin"}, "gain_margin_floor"),
        ({"gain_margin_floor": 0.5}, "gain_margin_floor"),
        ({"kp_range": (3.0, 1.0)}, "kp_range"),
        ({"n_kp": 2}, "n_kp"),
    ],
)
def test_invalid_search_options_raise(problem, options, match):
    with pytest.raises(ControlError, match=match):
        find_optimum(problem, **options)
