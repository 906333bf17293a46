"""Tests of the FEA path with the real solver (CalculiX 2.20 ``ccx``).

Skipped only when ``ccx`` is missing (``scripts/install_calculix.sh`` installs it; the CI does).

References, all independent of the code under test:

* mass normalisation: a spring-mass chain solved with ``scipy.linalg.eigh`` (M-orthonormal);
* the beam-only check: the Euler-Bernoulli cantilever ``omega_n = (beta_n L)^2 sqrt(EI/(rho S
  L^4))`` with the first-order Timoshenko (rotary inertia + shear) correction evaluated by a
  Rayleigh quotient on the Euler-Bernoulli mode shapes (:func:`timoshenko_drop`);
* the free hub: the analytical consistent beam model (flexarm_ros.model.beam) with 32 elements.

Tolerances (derived in the docstrings of the tests):

* one 20-node brick across the strip has a shear strain constant over the thickness, so it
  behaves like a Timoshenko beam with shear coefficient kappa = 1; with nu = 0 the bending
  frequencies then agree with Euler-Bernoulli x (1 - drop(kappa=1)) to the second-order rest
  of the expansion, < 0.02 % for the first four modes;
* with nu = 0.3 the clamp holds the root section rigid and suppresses its Poisson (anticlastic)
  contraction over a boundary layer of the order of the width b = 30 mm, which stiffens the
  root: the frequencies rise, bounded by the plate limit 1/sqrt(1-nu^2) - 1 = 4.8 %; a boundary
  layer of b/2 carrying the root's strain-energy density (4x the mean for every cantilever mode,
  phi''(0)^2 L / int phi''^2 = 4) predicts +nu^2/(1-nu^2) * 4 (b/2)/L / 2 = 1.3 %; one brick
  across gives +1.2 %, a converged section mesh +0.8 % (report of issue 9);
* the free-hub arm bends at the same clamp, so its first two flexible modes carry the same
  excess as the cantilever, within 0.3 percentage points (the mode shapes differ).
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from flexarm_ros.errors import PlantFileError
from flexarm_ros.fea import (
    DEFAULT_DAMPING,
    SUPPORTED_VERSIONS,
    FeaOptions,
    calculix_family,
    calculix_modal_data,
    calculix_rom,
    ccx_version,
    parse_dat,
    parse_frd,
    read_calculix_results,
    run_calculix,
    write_arm_deck,
    write_cantilever_deck,
)
from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.beam import assemble_beam, beam_modal_data
from flexarm_ros.model.family import DEFAULT_POSITIONS, build_family
from flexarm_ros.model.plant import Plant

CCX = shutil.which(os.environ.get("FLEXARM_CCX", "ccx"))
pytestmark = pytest.mark.skipif(
    CCX is None,
    reason="CalculiX 'ccx' is not on PATH: run scripts/install_calculix.sh (the CI installs it).",
)

S = 8.9274e-5
I = 6.5182e-11  # noqa: E741 - the paper's symbol
BETA_L = np.array([1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547])
PLATE_LIMIT = 1.0 / math.sqrt(1.0 - 0.3**2) - 1.0  # 4.83 %
PARAMS = ArmParameters(
    elements=32, rotor_inertia=1.5e-4, coupling_stiffness=982.5, payload_position=0.19
)


def euler_bernoulli(params: ArmParameters) -> np.ndarray:
    """Clamped-free Euler-Bernoulli frequencies [rad/s] of the bare arm (first four)."""
    length = params.arm_length
    return BETA_L**2 * math.sqrt(params.flexural_rigidity / (params.mass_per_length * length**4))


def timoshenko_drop(params: ArmParameters, *, nu: float, kappa: float) -> np.ndarray:
    """First-order relative drop of the cantilever frequencies by rotary inertia and shear.

    Rayleigh quotient on the Euler-Bernoulli shapes phi: ``d(omega^2)/omega^2 = -(I/S)
    int phi'^2 / int phi^2 - (E I/(kappa G S)) int phi'''^2 / int phi''^2``; the frequency drops
    by half of it.
    """
    length = params.arm_length
    x = np.linspace(0.0, length, 20_001)
    ratio_e_g = 2.0 * (1.0 + nu)  # E/G
    out = []
    for bl in BETA_L:
        b = bl / length
        sigma = (math.cosh(bl) + math.cos(bl)) / (math.sinh(bl) + math.sin(bl))
        bx = b * x

        def d(n: int, bx: np.ndarray = bx, b: float = b, sigma: float = sigma) -> np.ndarray:
            ch = np.cosh(bx) if n % 2 == 0 else np.sinh(bx)
            sh = np.sinh(bx) if n % 2 == 0 else np.cosh(bx)
            co = [np.cos(bx), -np.sin(bx), -np.cos(bx), np.sin(bx)][n % 4]
            si = [np.sin(bx), np.cos(bx), -np.sin(bx), -np.cos(bx)][n % 4]
            return b**n * (ch - co - sigma * (sh - si))

        rotary = (I / S) * np.trapezoid(d(1) ** 2, x) / np.trapezoid(d(0) ** 2, x)
        curvature = np.trapezoid(d(3) ** 2, x) / np.trapezoid(d(2) ** 2, x)
        shear = (I / S) * ratio_e_g / kappa * curvature
        out.append(0.5 * (rotary + shear))
    return np.array(out)


def in_plane(path: Path) -> np.ndarray:
    """Frequencies [rad/s] of the in-plane (y) bending modes of a cantilever job."""
    res = parse_dat(path)
    total_y = res.effective_mass[:, 1].sum()
    return res.omega[res.effective_mass[:, 1] > 1e-6 * total_y]


# ------------------------------------------------------------------------------------------
# Solver facts
# ------------------------------------------------------------------------------------------


def test_ccx_version_is_supported():
    assert ccx_version() in SUPPORTED_VERSIONS


def test_ccx_writes_mass_normalised_eigenvectors(tmp_path):
    """A chain of 12 point masses on springs: ccx's modes equal scipy's M-orthonormal ones."""
    n, k = 12, 1.0e4
    masses = np.linspace(1.0, 3.0, n)
    lines = ["*HEADING", "chain", "*NODE, NSET=NALL"]
    lines += [f"{i + 1}, {float(i)}, 0.0, 0.0" for i in range(n + 1)]
    for i in range(n):
        lines += [f"*ELEMENT, TYPE=MASS, ELSET=EM{i}", f"{i + 1}, {i + 1}"]
        lines += [f"*MASS, ELSET=EM{i}", f"{float(masses[i])!r}"]
    lines += ["*ELEMENT, TYPE=SPRINGA, ELSET=ES"]
    lines += [f"{100 + i}, {i + 1}, {i + 2}" for i in range(n)]
    lines += ["*SPRING, ELSET=ES", "", f"{k!r}", "*BOUNDARY", f"{n + 1}, 1, 3", "NALL, 2, 3"]
    lines += ["*STEP", "*FREQUENCY", "2", "*NODE PRINT, NSET=NALL", "U", "*NODE FILE", "U"]
    lines += ["*END STEP"]
    run = run_calculix("\n".join(lines) + "\n", tmp_path, jobname="chain")
    res = read_calculix_results(tmp_path, "chain", expected_modes=2, returncode=run.returncode)
    stiff = np.zeros((n + 1, n + 1))
    for i in range(n):
        stiff[np.ix_([i, i + 1], [i, i + 1])] += k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    lam, phi = scipy.linalg.eigh(stiff[:n, :n], np.diag(masses))
    np.testing.assert_allclose(res.eigenvalues, lam[:2], rtol=1e-6)
    shapes = np.array([res.displacements[i + 1][:, 0] for i in range(n)])  # (n, 2)
    for j in range(2):
        sign = np.sign(shapes[0, j] * phi[0, j])
        # 7 printed digits; phi^T M phi = 1 for CalculiX's vectors as for scipy's
        np.testing.assert_allclose(sign * shapes[:, j], phi[:, j], rtol=2e-6, atol=1e-7)
        assert shapes[:, j] @ (masses * shapes[:, j]) == pytest.approx(1.0, abs=1e-5)
    # participation factor x = phi^T M 1
    np.testing.assert_allclose(
        np.abs(res.participation[:, 0]), np.abs(phi[:, :2].T @ masses), rtol=1e-6
    )


# ------------------------------------------------------------------------------------------
# Beam-only check: the bare arm clamped at the axis
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cantilevers(tmp_path_factory) -> dict[tuple[str, float], np.ndarray]:
    out = {}
    root = tmp_path_factory.mktemp("cantilever")
    cases = [(e, nu, 40) for e in ("B32R", "C3D20") for nu in (0.0, 0.3)] + [("C3D20", 0.0, 80)]
    for element, nu, n in cases:
        opts = FeaOptions(element_type=element, poisson_ratio=nu, elements_along=n)
        job = f"{element}_{nu}_{n}"
        deck = write_cantilever_deck(PARAMS, options=opts, modes=12)
        run = run_calculix(deck, root, jobname=job)
        read_calculix_results(root, job, expected_modes=12, returncode=run.returncode)
        out[(element, nu) if n == 40 else (element, nu, n)] = in_plane(root / f"{job}.dat")[:4]
    return out


@pytest.mark.parametrize(
    ("key", "rtol"),
    [(("B32R", 0.0), 2e-4), (("C3D20", 0.0, 80), 2e-4), (("C3D20", 0.0), 1.5e-3)],
)
def test_cantilever_without_poisson_is_a_kappa_one_timoshenko_beam(cantilevers, key, rtol):
    """nu = 0: CalculiX = Euler-Bernoulli x (1 - Timoshenko drop with kappa = 1).

    To 0.02 % for B32R (CalculiX's C3D20RB) and for 80 C3D20 bricks; 40 fully integrated
    C3D20 bricks (l = 2 h) add a parasitic bending stiffness that converges as l^4 (mode 4:
    +0.11 % at 40, +0.009 % at 80 elements), hence 0.15 % for them.
    """
    reference = euler_bernoulli(PARAMS) * (1.0 - timoshenko_drop(PARAMS, nu=0.0, kappa=1.0))
    np.testing.assert_allclose(cantilevers[key], reference, rtol=rtol)


@pytest.mark.parametrize("key", [("B32R", 0.0), ("C3D20", 0.0, 80)])
def test_cantilever_shear_correction_is_resolved(cantilevers, key):
    """Euler-Bernoulli alone misses mode 4 by the 0.28 % Timoshenko drop (> 10x the 0.02 %)."""
    drop = timoshenko_drop(PARAMS, nu=0.0, kappa=1.0)
    assert drop[3] > 2.5e-3
    assert cantilevers[key][3] < euler_bernoulli(PARAMS)[3] * (1.0 - 2e-3)


@pytest.mark.parametrize("element", ["B32R", "C3D20"])
def test_cantilever_poisson_clamp_stiffening_is_bounded(cantilevers, element):
    """nu = 0.3: frequencies rise above the Timoshenko beam, below the plate limit (4.8 %)."""
    reference = euler_bernoulli(PARAMS) * (1.0 - timoshenko_drop(PARAMS, nu=0.3, kappa=1.0))
    excess = cantilevers[(element, 0.3)][:3] / reference[:3] - 1.0
    assert np.all(excess > 2e-3)
    assert np.all(excess < PLATE_LIMIT)
    # nearly mode-independent, as a boundary layer at the root predicts (same 4x energy density)
    assert excess.max() - excess.min() < 3e-3


def test_b32r_and_explicit_bricks_bend_alike(cantilevers):
    """CalculiX's own B32R expansion and the deck's C3D20 bricks bend alike.

    With nu = 0 to the C3D20 discretisation error (0.15 %, see above); with nu = 0.3 the clamp
    excess of the two differs by less than 0.1 %.
    """
    np.testing.assert_allclose(
        cantilevers[("B32R", 0.0)], cantilevers[("C3D20", 0.0)], rtol=1.5e-3
    )
    np.testing.assert_allclose(
        cantilevers[("B32R", 0.3)][:3] / cantilevers[("B32R", 0.0)][:3],
        cantilevers[("C3D20", 0.3)][:3] / cantilevers[("C3D20", 0.0)][:3],
        rtol=1e-3,
    )


# ------------------------------------------------------------------------------------------
# Free hub, payload at 190 mm: against the analytical consistent model
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def analytical():
    return beam_modal_data(assemble_beam(PARAMS))


@pytest.fixture(scope="module")
def free_hub(tmp_path_factory):
    root = tmp_path_factory.mktemp("free_hub")
    return {
        nu: calculix_modal_data(
            PARAMS, directory=root / f"nu{nu}", options=FeaOptions(poisson_ratio=nu)
        )
        for nu in (0.0, 0.3)
    }


def test_rigid_body_inertia_matches_the_analytical_model(free_hub, analytical):
    j_analytical = 1.0 / analytical.actuator[0] ** 2
    assert j_analytical == pytest.approx(PARAMS.rigid_body_inertia, rel=1e-12)
    for fea in free_hub.values():
        j_fea = fea.modal.metadata["rigid_body_inertia"]
        # required 1 %; the models differ only by the strip's thickness term rho S L h^2/12
        # (3e-6) and the printed digits (7)
        assert j_fea == pytest.approx(j_analytical, rel=1e-4)
        assert j_fea == pytest.approx(fea.layout.total_inertia, rel=1e-5)
        assert fea.modal.metadata["total_effective_inertia"] == pytest.approx(j_fea, rel=1e-5)
        checks = fea.modal.metadata["normalisation_checks"]
        assert checks["deck_inertia_times_shape_squared"] == pytest.approx(1.0, abs=1e-5)
        assert checks["rigid_participation_times_shape"] == pytest.approx(1.0, abs=1e-5)
        assert checks["flexible_participation_ratio"] < 1e-6


def test_first_flexible_modes_without_poisson_match_the_analytical_model(free_hub, analytical):
    """nu = 0: the first two flexible modes within 0.1 % (Timoshenko, kappa = 1: < 0.07 %)."""
    fea = free_hub[0.0].modal
    np.testing.assert_allclose(fea.omega[1:3], analytical.omega[1:3], rtol=1e-3)


def test_first_flexible_modes_carry_the_cantilevers_clamp_excess(
    free_hub, analytical, cantilevers
):
    """nu = 0.3: excess over the analytical model = the cantilever's excess +- 0.3 points."""
    fea = free_hub[0.3].modal
    excess = fea.omega[1:3] / analytical.omega[1:3] - 1.0
    cantilever = cantilevers[("C3D20", 0.3)][:2] / cantilevers[("C3D20", 0.0)][:2] - 1.0
    assert np.all(excess > 0.0)
    np.testing.assert_allclose(excess, cantilever, atol=3e-3)


def test_coupling_mode_and_mode_selection(free_hub, analytical):
    for fea in free_hub.values():
        modal = fea.modal
        # the rotor-hub coupling mode (2640 rad/s) hardly involves the arm's bending
        assert modal.omega[3] == pytest.approx(analytical.omega[3], rel=1e-4)
        # out-of-plane bending / torsion / axial modes are dropped, none of them coupled
        dropped = fea.modal_all.n_modes - modal.n_modes
        assert dropped >= 10
        kept = set(np.round(modal.omega, 6))
        others = [i for i, w in enumerate(np.round(fea.modal_all.omega, 6)) if w not in kept]
        peak = np.max(np.abs(fea.modal_all.actuator))
        assert np.all(np.abs(fea.modal_all.actuator[others]) <= 1e-6 * peak)


def test_sensor_node_is_the_mean_of_its_section(free_hub):
    fea = free_hub[0.3]
    nodes = fea.deck.text.split("*NODE, NSET=NARM\n", 1)[1].split("*", 1)[0].splitlines()
    tip = [
        int(row.split(",")[0]) for row in nodes if float(row.split(",")[1]) == PARAMS.arm_length
    ]
    frd = parse_frd(fea.run.path(".frd"), nodes=tuple(tip))
    mean_y = np.mean([frd.displacements[n][:, 1] for n in tip], axis=0)
    sensor = fea.results.dof(fea.layout.sensor_node, 2)
    np.testing.assert_allclose(mean_y, sensor, rtol=1e-4, atol=1e-5 * np.max(np.abs(sensor)))


def test_lever_and_rigid_body_hubs_agree(tmp_path):
    """The lumped inertias written two ways (lever equations, *RIGID BODY rings): same modes."""
    out = {}
    for model in ("lever", "rigid_body"):
        fea = calculix_modal_data(
            PARAMS, directory=tmp_path / model, modes=14, options=FeaOptions(hub_model=model)
        )
        out[model] = fea.modal
    np.testing.assert_allclose(out["lever"].omega, out["rigid_body"].omega, rtol=2e-6)
    np.testing.assert_allclose(out["lever"].actuator, out["rigid_body"].actuator, rtol=1e-5)


# ------------------------------------------------------------------------------------------
# Failed runs are rejected, the log is kept
# ------------------------------------------------------------------------------------------


def test_unknown_keyword_run_is_rejected_and_logged(tmp_path):
    # CalculiX 2.20 has no rotary-inertia element: the deck is refused
    deck = write_arm_deck(PARAMS, modes=5).text.replace(
        "TYPE=MASS, ELSET=EPAYLOAD", "TYPE=ROTARYI, ELSET=EPAYLOAD"
    )
    run = run_calculix(deck, tmp_path, jobname="bad")
    assert run.returncode != 0
    assert "ROTARYI" in run.log.read_text()
    with pytest.raises(PlantFileError, match=r"exit status .*\*ERROR reading \*ELEMENT"):
        read_calculix_results(tmp_path, "bad", returncode=run.returncode)


def test_eigensolver_failure_with_exit_status_zero_is_rejected(tmp_path):
    # three DOFs and three modes requested: ARPACK refuses (info=-3) but ccx exits with 0
    lines = ["*HEADING", "too small", "*NODE, NSET=NALL"]
    lines += [f"{i + 1}, {float(i)}, 0.0, 0.0" for i in range(4)]
    for i in range(3):
        lines += [f"*ELEMENT, TYPE=MASS, ELSET=EM{i}", f"{i + 1}, {i + 1}"]
        lines += [f"*MASS, ELSET=EM{i}", "1.0"]
    lines += ["*ELEMENT, TYPE=SPRINGA, ELSET=ES", "11, 1, 2", "12, 2, 3", "13, 3, 4"]
    lines += ["*SPRING, ELSET=ES", "", "1.0e4", "*BOUNDARY", "4, 1, 3", "NALL, 2, 3"]
    lines += ["*STEP", "*FREQUENCY", "3", "*NODE FILE", "U", "*END STEP"]
    run = run_calculix("\n".join(lines) + "\n", tmp_path, jobname="arpack")
    assert run.returncode == 0
    with pytest.raises(PlantFileError, match=r"d\[n,s\]aupd"):
        read_calculix_results(tmp_path, "arpack", returncode=run.returncode)


# ------------------------------------------------------------------------------------------
# ROM and family
# ------------------------------------------------------------------------------------------


def test_calculix_rom_plant(tmp_path):
    rom, fea = calculix_rom(PARAMS, directory=tmp_path, n_modes=6, damping=0.02)
    plant = rom.plant
    assert plant.output_names == ("motor_angle", "motor_velocity", "arm_acceleration")
    assert rom.modal.n_modes == 7  # rigid + 6 flexible
    assert plant.metadata["source"] == "calculix"
    assert plant.metadata["load_position"] == pytest.approx(0.19)
    # low-frequency motor velocity response = 1/(J s) of the rigid body
    w = np.array([1e-2])
    resp = plant.select(outputs=["motor_velocity"]).frequency_response(w)[0, 0, 0]
    j = fea.modal.metadata["rigid_body_inertia"]
    assert abs(resp) * j * w[0] == pytest.approx(1.0, rel=1e-3)


@pytest.fixture(scope="module")
def families(tmp_path_factory):
    params = PARAMS.replace(elements=8)
    family, runs = calculix_family(params, directory=tmp_path_factory.mktemp("family"), n_modes=11)
    return family, runs, build_family(params, n_modes=11, damping=DEFAULT_DAMPING)


def test_family_from_five_runs_is_comparable_with_the_analytical_family(families):
    family, runs, reference = families
    assert len(runs) == 5
    assert family.positions == DEFAULT_POSITIONS
    assert len({md.n_modes for md in family.modal}) == 1
    assert family.kept == reference.kept  # the same (lowest eleven) flexible modes are selected
    first = []
    for fea_md, an_md in zip(family.modal, reference.modal, strict=True):
        excess = fea_md.omega[1:3] / an_md.omega[1:3] - 1.0
        assert np.all(excess > 0.0)
        assert np.all(excess < 0.02)  # the clamp excess of the cantilever check, < 2 %
        assert fea_md.omega[3] == pytest.approx(an_md.omega[3], rel=1e-4)
        first.append(fea_md.omega[1])
    assert np.all(np.diff(first) < 0.0)  # the payload moving out lowers the first mode
    between = family.modal_at(0.1925).omega[1]
    assert first[3] < between < first[2]
    for fea in runs:
        assert fea.run.log.is_file()


def _velocity_plant(plant: Plant) -> Plant:
    """``torque -> motor_velocity`` without the rigid-body angle (unobservable pole at 0)."""
    ps = plant.select(outputs=["motor_velocity"])
    a, b, c = ps.A, ps.B, ps.C
    keep = [i for i in range(a.shape[0]) if np.any(a[:, i] != 0.0) or np.any(c[:, i] != 0.0)]
    return Plant(a[np.ix_(keep, keep)], b[keep], c[:, keep], ps.D)


def test_hinf_tuner_runs_on_the_calculix_family(families):
    """Eq. (48): max ki with ||S|| < 1.4 over the five members, CalculiX vs analytical family.

    The optimum is bound by the low-frequency sensitivity (a few rad/s), set by the rigid-body
    inertia, which both families share to 1e-5: the gains agree to 0.1 %.
    """
    hinf = pytest.importorskip("flexarm_ros.control.hinf_region")
    from flexarm_ros.control.velocity_controller import ControllerDesign
    from flexarm_ros.control.verification import verify_optimum

    family, _, reference = families
    design = ControllerDesign(kp=0.0, ki=0.0)
    gains = []
    for fam in (family, reference):
        plants = [_velocity_plant(rom.plant) for rom in fam.members()]
        assert plants[0].n_states == 25  # the paper's order (eq. 46)
        problem = hinf.RegionProblem(
            plants,
            [hinf.Constraint("S", 1.4)],
            fixed=lambda w: design.fixed_response(w, discrete=False),
        )
        opt = hinf.find_optimum(problem)
        assert opt.feasible
        assert verify_optimum(problem, opt).feasible
        gains.append((opt.kp, opt.ki))
    np.testing.assert_allclose(gains[0], gains[1], rtol=1e-3)
