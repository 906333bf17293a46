"""Tests of the tuning glue (flexarm_ros.control.tuning) on OUR ROM family.

The plant set is the analytical ROM family of config/arm.yaml and the model block of
config/plant_sim.yaml (five members, 180...200 mm), built here independently with build_family;
the controller filters come from config/velocity_controller.yaml. References are independent of
the region code and of the w-plane mapping: a multi-level brute-force (kp, ki) grid on the
discrete loop C(e^{jwT}) P_ZOH(e^{jwT}) (DiscretePlant.frequency_response and
ControllerDesign.frequency_response), discrete closed-loop poles, closed-form filters, Bode's
sensitivity integral and the per-line worst case over a confidence disc.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from plantset import fixed_filter

from flexarm_ros.control import (
    ControllerDesign,
    closed_loop_poles,
    sensitivity_functions,
    tuning,
)
from flexarm_ros.control.tuning import (
    controller_design_from_parameters,
    family_plants,
    fixed_part,
    frf_plant,
    load_frf_plants,
    parse_constraint,
    physical_frequency,
    tune,
    velocity_path,
    w_frequency,
    w_plane_state_space,
)
from flexarm_ros.errors import ConfigError, ControlError
from flexarm_ros.io.frf_file import FrfData, save_frf
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant, evaluate_state_space
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
MS = 1.4


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def members() -> tuple[Plant, ...]:
    """The ROM family as plant_sim builds it (independently of tuning.family_plants)."""
    model = read_ros_parameters(CONFIG / "plant_sim.yaml", "plant_sim")["model"]
    family = build_family(
        load_arm_parameters(CONFIG / "arm.yaml"),
        tuple(model["positions"]),
        n_modes=int(model["n_modes"]),
        cutoff=float(model["cutoff"]),
        damping=float(model["damping"]),
        actuator=ActuatorModel(bandwidth=float(model["actuator_bandwidth"]),
                               damping=float(model["actuator_damping"])),
    )
    return tuple(rom.plant for rom in family.members())


@pytest.fixture(scope="module")
def design() -> ControllerDesign:
    """The controller of config/velocity_controller.yaml, built field by field."""
    cfg = read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller")
    return ControllerDesign(
        kp=cfg["gains"]["p"], ki=cfg["gains"]["i"], dt=1.0 / cfg["sample_rate"],
        notch_frequency=cfg["notch"]["frequency"],
        notch_zero_damping=cfg["notch"]["zero_damping"],
        notch_pole_damping=cfg["notch"]["pole_damping"],
        lowpass_frequency=cfg["lowpass"]["frequency"],
        u_clamp_min=cfg["gains"]["u_clamp_min"], u_clamp_max=cfg["gains"]["u_clamp_max"],
        antiwindup_strategy=cfg["gains"]["antiwindup_strategy"],
        tracking_time_constant=cfg["gains"]["tracking_time_constant"],
    )


@pytest.fixture(scope="module")
def result(members, design) -> tuning.TuningResult:
    return tune(members, ["S:1.4"], design=design)


class _DiscreteLoops:
    """|S(e^{jwT})| of the five ZOH loops on a dense grid, for arrays of gains (brute force)."""

    def __init__(self, members, design) -> None:
        self.design = design
        self.dps = [DiscretePlant(velocity_path(p), design.dt) for p in members]
        nyq = math.pi / design.dt
        parts = [np.geomspace(0.05, nyq * (1 - 1e-9), 3000)]
        for dp in self.dps:  # dense around every lightly damped (aliased) pole of the plants
            for z in np.linalg.eigvals(dp.Ad):
                s = np.log(z) / design.dt
                if 1.0 < abs(s.imag) < nyq:
                    zeta = max(-s.real / abs(s), 1e-3)
                    parts.append(abs(s.imag) * (1 + zeta * np.linspace(-8, 8, 161)))
        omega = np.unique(np.concatenate(parts))
        self.omega = omega[omega < nyq]
        p = np.array([dp.frequency_response(self.omega)[0, 0] for dp in self.dps])
        self.pf = p * design.fixed_response(self.omega)  # (5, K), discrete filters
        self.integ = design.integrator_response(self.omega)  # Tustin

    @staticmethod
    def _max_s(kp, ki, integ, pf):
        out = np.empty(kp.size)
        for s in range(0, kp.size, 64):
            c = kp[s:s + 64, None] + ki[s:s + 64, None] * integ[None, :]
            out[s:s + 64] = np.max(1 / np.abs(1 + c[:, None, :] * pf[None, :, :]), axis=(1, 2))
        return out

    def max_s(self, kp, ki, gamma):
        """max_k max_w |S_k| (exact on the grid where it is below gamma)."""
        out = self._max_s(kp, ki, self.integ[::8], self.pf[:, ::8])  # a lower bound first
        idx = np.flatnonzero(out < gamma)
        out[idx] = self._max_s(kp[idx], ki[idx], self.integ, self.pf)
        return out

    def stable(self, kp, ki):
        d = self.design.with_gains(kp, ki)
        return all(np.max(np.abs(closed_loop_poles(dp, d, include_hidden=True))) < 1.0
                   for dp in self.dps)

    def refined_norm(self, k, kp, ki):
        """||S_k||_inf: the grid maximum refined by local re-sampling (golden zoom)."""
        d = self.design.with_gains(kp, ki)
        s = np.abs(sensitivity_functions(self.dps[k], d, self.omega).S)
        best = float(np.max(s))
        for i in np.argsort(-s)[:5]:
            lo, hi = self.omega[max(i - 1, 0)], self.omega[min(i + 1, self.omega.size - 1)]
            for _ in range(6):
                w = np.linspace(lo, hi, 41)
                v = np.abs(sensitivity_functions(self.dps[k], d, w).S)
                j = int(np.argmax(v))
                best = max(best, float(v[j]))
                step = (hi - lo) / 40
                lo, hi = w[j] - 2 * step, w[j] + 2 * step
        return best


def _brute_force(loops: _DiscreteLoops, gamma: float, n: int = 21, levels: int = 5):
    """Largest-ki stable grid point with max |S| < gamma: a global grid, then zoomed grids."""
    def best(kpa, kia, keep=3):
        kk, ii = (a.ravel() for a in np.meshgrid(kpa, kia, indexing="ij"))
        ok = np.flatnonzero((loops.max_s(kk, ii, gamma) < gamma) & (kk > 0) & (ii > 0))
        found, cols = [], set()
        for i in ok[np.argsort(-ii[ok])]:
            if kk[i] not in cols and loops.stable(kk[i], ii[i]):
                found.append((float(kk[i]), float(ii[i])))
                cols.add(kk[i])
                if len(found) >= keep:
                    break
        return found

    kpa, kia = np.linspace(0.005, 0.5, n), np.linspace(0.01, 3.0, n)
    dkp, dki = kpa[1] - kpa[0], kia[1] - kia[0]
    cands = best(kpa, kia)
    for _ in range(levels):
        new = []
        for kp0, ki0 in cands:
            new += best(np.linspace(kp0 - 2 * dkp, kp0 + 2 * dkp, n),
                        np.linspace(ki0 - 2 * dki, ki0 + 2 * dki, n))
        cands = sorted(set(cands) | set(new), key=lambda t: -t[1])[:3]
        dkp, dki = 4 * dkp / (n - 1), 4 * dki / (n - 1)
    return cands[0]


# ------------------------------------------------------------------------- the w-plane
def test_w_plane_models_reproduce_the_discrete_loop_exactly(members, design):
    t = design.dt
    omega = np.geomspace(0.1, 0.999 * math.pi / t, 3000)
    nu = w_frequency(omega, t)
    np.testing.assert_allclose(physical_frequency(nu, t), omega, rtol=1e-13)
    dp = DiscretePlant(velocity_path(members[2]), t)
    pw = Plant(*w_plane_state_space(dp.Ad, dp.Bd, dp.Cd, dp.Dd, t))
    ref = dp.frequency_response(omega)[0, 0]
    got = pw.frequency_response(nu)[0, 0]
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-9
    fw = Plant(*w_plane_state_space(*fixed_part(design, discrete=True), t))
    np.testing.assert_allclose(fw.frequency_response(nu)[0, 0],
                               design.fixed_response(omega, discrete=True), rtol=0, atol=1e-12)
    # the Tustin integrator is exactly 1/w, so kp and ki keep their meaning
    np.testing.assert_allclose(1 / (1j * nu), design.integrator_response(omega), rtol=1e-10)
    # the unit disc maps onto the left half plane; z = 1 (rigid body) onto w = 0
    zp = np.linalg.eigvals(dp.Ad)
    wp = np.linalg.eigvals(pw.A)
    assert np.sort(np.abs(zp)).max() == pytest.approx(1.0, abs=1e-12)
    assert np.max(wp.real) == pytest.approx(0.0, abs=1e-6)
    mapped = (1 + wp * t / 2) / (1 - wp * t / 2)
    np.testing.assert_allclose(np.sort(np.abs(mapped)), np.sort(np.abs(zp)), rtol=1e-9)


def test_w_plane_keeps_the_lock_step_feedthrough_delay():
    # a plant with feedthrough: the lock-step output uses Dd tau[k-1] (sensitivity_functions)
    plant = Plant(np.array([[-50.0]]), np.array([[50.0]]), np.array([[1.0]]), np.array([[0.3]]),
                  input_names=("torque",), output_names=("motor_velocity",))
    design = ControllerDesign(kp=0.4, ki=3.0)
    _, ss = tuning._discrete_lockstep(plant, design.dt)
    pw = Plant(*w_plane_state_space(*ss, design.dt))
    omega = np.geomspace(1.0, 0.99 * math.pi / design.dt, 500)
    ref = sensitivity_functions(plant, design, omega).plant
    got = pw.frequency_response(w_frequency(omega, design.dt))[0, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-9)


def test_fixed_part_equals_the_closed_form_filters(design):
    omega = np.geomspace(1.0, 1.5e4, 400)
    a, b, c, d = fixed_part(design, discrete=False)
    got = evaluate_state_space(a, b, c, d, 1j * omega)[0, 0]
    s = 1j * omega
    wn, zz, zp, wf = 2640.0, 0.05, 0.5, 4750.0
    ref = (s**2 + 2 * zz * wn * s + wn**2) / (s**2 + 2 * zp * wn * s + wn**2) * wf**2 / (
        s**2 + math.sqrt(2) * wf * s + wf**2)
    np.testing.assert_allclose(got, ref, rtol=1e-11)
    a, b, c, d = fixed_part(design, discrete=True)
    got = evaluate_state_space(a, b, c, d, np.exp(1j * omega * design.dt))[0, 0]
    np.testing.assert_allclose(got, design.fixed_response(omega), rtol=1e-11)
    assert fixed_part(ControllerDesign(kp=1.0, ki=0.0, notch_frequency=None,
                                       lowpass_frequency=None), discrete=True) is None


def test_controller_design_from_the_yaml_equals_the_field_by_field_design(design):
    cfg = read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller")
    assert controller_design_from_parameters(cfg) == design
    flat = {"sample_rate": 20000, "gains.p": 1, "notch.frequency": 0.0}
    got = controller_design_from_parameters(flat)
    assert (got.dt, got.kp, got.notch_frequency) == (5e-5, 1.0, None)
    with pytest.raises(ConfigError, match="notch_zero_damping"):
        controller_design_from_parameters({"notch": {"zero_damping": 0.9}})


# ---------------------------------------------------------------------- the main result
def test_family_optimum_agrees_with_an_independent_brute_force(members, design, result):
    loops = _DiscreteLoops(members, design)
    kp_bf, ki_bf = _brute_force(loops, MS)
    assert result.applicable, result.reason
    assert result.discrete and result.sample_time == design.dt
    assert result.plant_names == ("180 mm", "185 mm", "190 mm", "195 mm", "200 mm")
    assert abs(result.kp / kp_bf - 1) < 5e-3, (result.kp, kp_bf)
    assert abs(result.ki / ki_bf - 1) < 5e-3, (result.ki, ki_bf)
    # the brute-force point is admissible, so max ki cannot be below it by more than the grid
    assert result.ki >= ki_bf * (1 - 1e-3)
    norms = [loops.refined_norm(k, result.kp, result.ki) for k in range(5)]
    assert max(norms) <= MS + 1e-4, norms
    assert max(norms) >= MS - 1e-3, norms  # one plant is active
    assert loops.stable(result.kp, result.ki)
    # the report's norms are those norms; the binding pair is one of the active ones
    reported = [n.norm for n in result.verification.norms]
    np.testing.assert_allclose(reported, norms, rtol=2e-6)
    assert result.optimum.binding_plant in {a.plant for a in result.optimum.active}
    assert all(c.passed and c.max_pole_radius < 1.0 for c in result.discrete_checks)


def test_region_contains_the_optimum_and_stops_above_it(result):
    kp, low, high = result.region.envelope()
    i = int(np.nanargmax(high))
    assert high[i] <= result.ki * (1 + 1e-3)  # no grid kp beats the optimum
    assert high[i] >= result.ki * (1 - 2e-2)  # the grid comes close to the corner
    assert abs(kp[i] - result.kp) <= 2 * (kp[1] - kp[0])
    for k in range(5):  # the intersection lies inside every plant's region
        _, lo_k, hi_k = result.region.envelope(k)
        ok = np.isfinite(high)
        assert np.all(hi_k[ok] >= high[ok] - 1e-12) and np.all(lo_k[ok] <= low[ok] + 1e-12)


def test_result_is_strict_json_with_per_plant_norms(result):
    data = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert data["kp"] == result.kp and data["ki"] == result.ki
    assert data["feasible"] is True and data["applicable"] is True
    assert [n["plant"] for n in data["norms"]] == list(result.plant_names)
    assert all(n["norm"] <= MS * (1 + 1e-6) for n in data["norms"])
    assert all(0 < n["frequency"] < math.pi / result.sample_time for n in data["norms"])
    assert [p["load_position"] for p in data["plants"]] == [0.18, 0.185, 0.19, 0.195, 0.2]
    assert len(data["region"]["kp"]) == len(data["region"]["ki_high"]) == 201
    assert data["fixed"]["notch_frequency"] == 2640.0


def test_continuous_design_with_the_filters_as_a_state_space_fixed_part(members, design):
    # tuning.fixed_part(design) against the independent state space of test/control/plantset.py
    a = tune(members, ["S:1.4"], design=design, discrete=False, region=False)
    b = tune(members, ["S:1.4"], fixed=fixed_filter(), region=False)
    assert not a.discrete and not b.discrete
    assert a.applicable and b.applicable
    assert a.kp == pytest.approx(b.kp, rel=1e-9) and a.ki == pytest.approx(b.ki, rel=1e-9)
    # the discrete loop (5 kHz, ZOH) costs phase: its gains are clearly lower
    assert a.kp > 1.5 * 0.0901 and a.ki > 3 * 0.281


# ---------------------------------------------------------------------- FRF plants
def _frf_files(members, design, folder: Path, n_lines: int, radius_fraction: float = 0.0):
    paths = []
    omega = np.geomspace(0.05, 0.999 * math.pi / design.dt, n_lines)
    for p in members:
        resp = DiscretePlant(velocity_path(p), design.dt).frequency_response(omega)[0, 0]
        # variance so that the 95 % disc radius is radius_fraction |P|
        var = (radius_fraction * np.abs(resp)) ** 2 / -math.log(0.05)
        data = FrfData(omega=omega, frf=resp, variance=var, periods=4,
                       sample_rate=1.0 / design.dt, output_names=("motor_velocity",),
                       load_position=p.metadata["load_position"])
        paths.append(save_frf(folder / f"frf_{p.metadata['load_position']}.npz", data))
    return paths


def test_frf_files_give_the_model_result_within_sampling_error(
    members, design, result, tmp_path
):
    paths = _frf_files(members, design, tmp_path, 8000)
    frfs = load_frf_plants(paths)
    assert [f.name for f in frfs] == ["180 mm FRF", "185 mm FRF", "190 mm FRF", "195 mm FRF",
                                      "200 mm FRF"]
    got = tune(frfs, ["S:1.4"], design=design, region=False)
    assert got.applicable, got.reason
    assert abs(got.kp / result.kp - 1) < 3e-3, (got.kp, result.kp)
    assert abs(got.ki / result.ki - 1) < 3e-3, (got.ki, result.ki)
    # on the models, the FRF-tuned gains meet Ms up to the sampling error of the lines
    loops = _DiscreteLoops(members, design)
    assert max(loops.refined_norm(k, got.kp, got.ki) for k in range(5)) <= MS * (1 + 3e-3)
    # an FRF measured at another rate is refused for the discrete design
    other = FrfData(omega=np.geomspace(1, 100, 50), frf=np.ones(50), variance=np.zeros(50),
                    periods=1, sample_rate=1000.0, output_names=("motor_velocity",))
    with pytest.raises(ControlError, match=r"measured at 1000\.0 Hz"):
        tune([frf_plant(other)], design=design)


def test_robust_design_meets_ms_for_every_plant_in_the_confidence_discs(
    members, design, tmp_path
):
    paths = _frf_files(members[::4], design, tmp_path, 2500, radius_fraction=0.05)
    frfs = load_frf_plants(paths)
    nominal = tune(frfs, ["S:1.4"], design=design, region=False)
    robust = tune(frfs, ["S:1.4"], design=design, robust=True, region=False)
    assert nominal.applicable and robust.applicable, robust.reason
    assert robust.ki < 0.97 * nominal.ki
    peaks = []
    for f in frfs:  # the exact worst case over each line's disc, from the gains directly
        c = design.with_gains(robust.kp, robust.ki).frequency_response(f.omega)
        assert np.all(np.abs(1 + c * f.response) > np.abs(c) * f.radius)
        peaks.append(np.max(1 / (np.abs(1 + c * f.response) - np.abs(c) * f.radius)))
    assert max(peaks) <= MS * (1 + 1e-6)
    assert max(peaks) >= MS * (1 - 1e-6)  # active on the lines themselves


# ---------------------------------------------------------------------- safety
def test_sensitivity_below_one_is_an_empty_region_with_the_best_gamma(members, design):
    got = tune(members, ["S:0.99"], design=design, region=False)
    assert not got.feasible and not got.applicable and got.verification is None
    rep = got.optimum.infeasibility
    # Bode's discrete sensitivity integral: max |S| >= 1 for every stabilising controller,
    # and the best achievable is just above 1 (vanishing gains)
    assert 1.0 <= rep.best_gammas[0] <= 1.01
    assert rep.best_gamma_scale == pytest.approx(rep.best_gammas[0] / 0.99, rel=1e-12)
    assert {p for p, _ in rep.individually_empty} == set(got.plant_names)
    assert "empty" in got.reason and rep.emptying_plant in got.reason
    assert f"{rep.best_gammas[0]:.6g}" in got.reason


def test_gains_that_fail_verification_are_not_applicable(members, design):
    # ||T||_inf >= |T(1)| = 1 with integral action (T(z = 1) = 1): T < 0.95 has no solution.
    # Whatever the region reports, the result must not be applicable.
    got = tune(members, ["S:1.4", "T:0.95"], design=design, region=False)
    assert not got.applicable
    if got.feasible:
        assert not got.verified
        t_norms = [n.norm for n in got.verification.norms if n.kind == "T"]
        assert max(t_norms) > 0.95
        assert "failed verification" in got.reason


def test_gain_margin_floor_is_met(members, design, result):
    base = min(m.gain_margin for m in result.verification.margins)
    floor = 1.3 * base
    got = tune(members, ["S:1.4"], design=design, gain_margin_floor=floor, region=False)
    assert got.criterion == "max_ki_gain_margin" and got.applicable, got.reason
    margins = [m.gain_margin for m in got.verification.margins]
    assert min(margins) >= floor * (1 - 1e-3)
    assert min(margins) <= floor * (1 + 2e-2)  # the floor is active
    assert got.ki < result.ki


@pytest.mark.parametrize(
    ("text", "match"),
    [("S", "KIND:GAMMA"), ("Q:1.4", "kind must be one of"), ("S:abc", "must be a number"),
     ("S:-1", "positive finite"), ("S:1:2", "KIND:GAMMA")],
)
def test_invalid_constraints_are_rejected(text, match):
    with pytest.raises(ControlError, match=match):
        parse_constraint(text)


def test_parse_constraint_reads_kind_and_gamma():
    c = parse_constraint(" ps : 0.05 ")
    assert (c.kind, c.gamma, c.weight) == ("PS", 0.05, None)


def test_inconsistent_options_are_rejected(members, design):
    with pytest.raises(ControlError, match="discrete design needs"):
        tune(members[:1], fixed=fixed_filter(), discrete=True)
    with pytest.raises(ControlError, match="discrete design needs"):
        tune(members[:1], discrete=True)
    with pytest.raises(ControlError, match="criterion must be one of"):
        tune(members[:1], design=design, criterion="best")  # type: ignore[arg-type]
    with pytest.raises(ControlError, match="at least one plant"):
        tune([], design=design)
    with pytest.raises(ControlError, match="robust=True needs"):
        tune(members[:1], design=design, robust=True)


def test_family_plants_reads_the_plant_sim_model_block(members):
    got = family_plants(CONFIG / "plant_sim.yaml")
    assert len(got) == 5
    for a, b in zip(got, members, strict=True):
        np.testing.assert_array_equal(a.A, b.A)
        assert a.metadata["load_position"] == b.metadata["load_position"]


# ------------------------------------------------ peaks of the design vs the measured band
def _lorentz(omega: np.ndarray, centre: float, zeta: float) -> np.ndarray:
    """|W S| / gamma of a resonance peak of height 1 on a floor 0.5 (half-power width 2 zeta w)."""
    return 0.5 + 0.5 / np.sqrt(1.0 + ((omega - centre) / (zeta * centre)) ** 2)


def test_a_peak_below_the_first_measured_line_is_flagged() -> None:
    omega = np.linspace(1.0, 100.0, 9901)  # the data grid: extrapolated below 20 rad/s
    ratio = _lorentz(omega, 5.0, 0.2)
    (peak,) = tuning.peak_coverage(omega, ratio, omega[omega >= 20.0], plant="P", constraint="S")
    assert peak.frequency == pytest.approx(5.0, abs=0.01)
    assert not peak.in_band and not peak.resolved and not peak.covered
    assert peak.line_spacing is None
    assert "below the first measured line (20 rad/s)" in peak.warning()


def test_a_peak_inside_the_band_on_fine_lines_is_covered_and_on_coarse_lines_is_not() -> None:
    # half-power width 2 zeta w = 2 rad/s; lines 0.1 or 0.5 rad/s apart resolve it, 2.5 do not
    dense = np.linspace(1.0, 100.0, 99001)
    for step, resolved in ((0.1, True), (0.5, True), (2.5, False), (5.0, False)):
        lines = np.arange(1.0, 100.0, step) + 0.013  # the peak falls between lines
        ratio = _lorentz(lines, 50.0, 0.02)
        ratio /= ratio.max()  # the design binds at the highest line
        peaks = tuning.peak_coverage(lines, ratio, lines, plant="P", constraint="S")
        assert len(peaks) == 1, (step, peaks)
        peak = peaks[0]
        assert peak.in_band
        assert peak.line_spacing == pytest.approx(step, rel=1e-9)
        assert peak.resolved is resolved, (step, peak)
        assert peak.covered is resolved
        assert (peak.warning() == "") is resolved
        if step == 0.1:
            assert peak.width == pytest.approx(2.0, rel=0.02)  # the half-power bandwidth
    (peak,) = tuning.peak_coverage(dense, _lorentz(dense, 50.0, 0.02), dense)
    # (the grid ends where the bump's tail is 2 % of its height: the floor is there)
    assert peak.width == pytest.approx(1.966, rel=1e-3) and peak.covered
    # only binding or near-binding peaks (ratio >= 1 - NEAR_BINDING) are checked
    low = 0.98 * _lorentz(dense, 50.0, 0.02)
    assert tuning.peak_coverage(dense, low, dense) == ()


def _rom_frf_data(member: Plant, dt: float, omega: np.ndarray) -> FrfData:
    resp = DiscretePlant(velocity_path(member), dt).frequency_response(omega)[0, 0]
    return FrfData(omega=omega, frf=resp, variance=(1e-3 * np.abs(resp)) ** 2, periods=4,
                   sample_rate=1.0 / dt, output_names=("motor_velocity",),
                   load_position=float(member.metadata["load_position"]))


def test_the_result_says_where_the_design_binds_outside_the_measured_lines(
    members, design
) -> None:
    # The demo's grid: 2 Hz lines from 2 Hz. The low-frequency |S| peak of the PI loop lies
    # below 12.57 rad/s: the design rests on the integrator extrapolation there.
    member = next(p for p in members if p.metadata["load_position"] == 0.2)
    lines = 2.0 * math.pi * 2.0 * np.arange(1, 1246)
    coarse = tune([frf_plant(_rom_frf_data(member, design.dt, lines))], ["S:1.4"],
                  design=design, region=False)
    assert coarse.applicable
    low = [p for p in coarse.peak_coverage if p.frequency < lines[0]]
    assert low and not any(p.in_band for p in low), coarse.peak_coverage
    assert max(p.ratio for p in coarse.peak_coverage) >= 1.0 - 1e-6  # the binding one is there
    assert any("below the first measured line" in w for w in coarse.coverage_warnings)
    report = json.loads(json.dumps(coarse.to_dict()))
    assert report["coverage_warnings"] == list(coarse.coverage_warnings)
    assert any(not p["in_band"] for p in report["peak_coverage"])

    # lines from 0.05 rad/s, 0.2 % apart: every binding/near-binding peak is measured and
    # resolved
    fine = np.geomspace(0.05, 0.999 * math.pi / design.dt, 4000)
    result = tune([frf_plant(_rom_frf_data(member, design.dt, fine))], ["S:1.4"],
                  design=design, region=False)
    assert result.applicable and result.peak_coverage
    assert all(p.covered for p in result.peak_coverage), result.peak_coverage
    assert result.coverage_warnings == ()
    # model plants have no measured band: nothing to check
    assert tune([member], ["S:1.4"], design=design, region=False).peak_coverage == ()


def test_a_sharp_peak_between_coarse_lines_is_not_taken_as_resolved() -> None:
    # |S| of a closed-loop pole pair, zeta 0.29 at 3.07 rad/s (peak 1.78, half-power width
    # ~1.8 rad/s), seen on lines 2.51 rad/s apart (the demo's first low-frequency grid): the
    # sampled curve looks wide; the damping estimate w / M says it is not resolved.
    def sens(w: np.ndarray) -> np.ndarray:
        s = 1j * w
        return np.abs(s**2 / (s**2 + 2 * 0.29 * 3.07 * s + 3.07**2))

    lines = 0.8 * math.pi * np.arange(1, 11)
    grid = np.concatenate([np.geomspace(lines[0] * 1e-3, lines[0], 61)[:-1], lines])
    gamma = float(sens(lines).max())  # the design binds on the highest line
    peaks = tuning.peak_coverage(grid, sens(grid) / gamma, lines, gamma=gamma)
    assert [p.in_band for p in peaks] == [True]
    assert not peaks[0].resolved and "between lines 2.513 rad/s apart" in peaks[0].warning()
    fine = np.arange(0.05, 20.0, 0.05)
    gamma = float(sens(fine).max())
    (peak,) = tuning.peak_coverage(fine, sens(fine) / gamma, fine, gamma=gamma)
    assert peak.resolved and peak.frequency == pytest.approx(3.07 / math.sqrt(1 - 2 * 0.29**2),
                                                             rel=0.02)
