"""Tests of the CalculiX result parser (flexarm_ros.fea.parser) on synthetic result files.

The files are written here in CalculiX 2.20's layout (Fortran reals such as ``0.1234567E+01``
and ``0.1234567-100``) from an independent two-DOF model solved with scipy: a hub (inertia J_h,
angle theta) carrying a point mass m at radius r on a tangential spring k (deflection w). Its
mass-normalised modes, participation factors and effective masses are known in closed form, so
every number the parser returns can be checked; then each way a run can go wrong is planted in
the files and must be rejected with a message that names it. The real format is exercised in
test_calculix.py with the solver.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from flexarm_ros.errors import PlantFileError
from flexarm_ros.fea import parser
from flexarm_ros.fea.deck import DeckLayout
from flexarm_ros.fea.parser import (
    HUB_ANGLE,
    check_log,
    coupled_modes,
    modal_data_from_results,
    parse_dat,
    parse_frd,
    read_calculix_results,
)
from flexarm_ros.model.modal import ARM_DISPLACEMENT, MOTOR_ANGLE, ModalData

J_H, M_TIP, R_TIP, K_TIP = 0.0024, 1.049, 0.19, 5000.0
R_LEVER = 0.03
HUB_NODE, SENSOR_NODE, DECOUPLED_NODE = 100_031, 100_301, 7
JOB = "job"


def _fortran(value: float, digits: int = 7) -> str:
    """A real as CalculiX prints it: 0.ddddddE+xx (three-digit exponents without the E)."""
    if value == 0.0:
        return f"0.{'0' * digits}E+00"
    sign = "-" if value < 0 else ""
    v = abs(value)
    exp = math.floor(math.log10(v)) + 1
    mant = round(v / 10.0**exp, digits)
    if mant >= 1.0:
        mant /= 10.0
        exp += 1
    body = f"{mant:.{digits}f}"
    if abs(exp) >= 100:
        return f"{sign}{body}{exp:+04d}"
    return f"{sign}{body}E{exp:+03d}"


def two_dof_modes() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues, mass-normalised modes (theta, w), mass matrix, rigid rotation vector."""
    m = np.array([[J_H + M_TIP * R_TIP**2, M_TIP * R_TIP], [M_TIP * R_TIP, M_TIP]])
    k = np.diag([0.0, K_TIP])
    lam, phi = scipy.linalg.eigh(k, m)
    lam[0] = 0.0
    return lam, phi, m, np.array([1.0, 0.0])


def write_job(
    directory: Path,
    *,
    scale: float = 1.0,
    eigen_shift: float = 0.0,
    version: str = "2.20",
    log_extra: str = "",
    finished: bool = True,
    drop_last_mode: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Write <job>.dat/.frd/.log of the two-DOF model plus a decoupled (z-only) third mode."""
    lam, phi, m, r_z = two_dof_modes()
    lam = np.append(lam, 4.0e8)  # third mode: a decoupled out-of-plane mode (z only)
    lam[0] += eigen_shift
    k = lam.size - (1 if drop_last_mode else 0)
    participation = np.zeros((3, 6))
    participation[:2, 5] = phi.T @ m @ r_z  # z-rotation P = phi^T M R_z
    participation[:2, 1] = phi.T @ m @ np.array([0.0, 1.0]) * 0.0 + 1e-101  # tiny, 3-digit exp
    participation[2, 2] = 0.8  # the decoupled mode translates in z
    hub = np.append(R_LEVER * phi[0], 0.0) * scale  # lever DOF 2 = R theta
    sensor = np.append(R_TIP * phi[0] + phi[1], 0.0) * scale
    decoupled_z = np.array([0.0, 0.0, 0.5]) * scale

    omega = np.sqrt(np.abs(lam))
    lines = ["", "     E I G E N V A L U E   O U T P U T", "", " MODE NO    EIGENVALUE"]
    lines += ["                           (RAD/TIME)      (CYCLES/TIME     (RAD/TIME)", ""]
    for i in range(k):
        real = omega[i] if lam[i] >= 0 else 0.0
        imag = omega[i] if lam[i] < 0 else 0.0
        vals = [lam[i], real, real / (2 * math.pi), imag]
        lines.append(f"{i + 1:7d}" + "".join(f"   {_fortran(v)}" for v in vals))
    head = "MODE NO.   X-COMPONENT     Y-COMPONENT     Z-COMPONENT     X-ROTATION      Y-ROTATION"
    for title, table in (
        ("P A R T I C I P A T I O N   F A C T O R S", participation),
        ("E F F E C T I V E   M O D A L   M A S S", participation**2),
    ):
        lines += ["", f"     {title}", "", head + "      Z-ROTATION", ""]
        lines += [f"{i + 1:7d}" + "".join(f"  {_fortran(v)}" for v in table[i]) for i in range(k)]
    lines += ["", "     T O T A L   E F F E C T I V E   M A S S", ""]
    lines += [head + "      Z-ROTATION", ""]
    total = np.array([0.0, M_TIP, M_TIP, 0.0, 0.0, r_z @ m @ r_z])
    lines.append("          " + "  ".join(_fortran(v) for v in total))
    for i in range(k):
        lines += ["", f"                    E I G E N V A L U E    N U M B E R{i + 1:6d}", ""]
        lines += [" displacements (vx,vy,vz) for set NOUT and time  0.1000000E+01", ""]
        for node, vec in (
            (DECOUPLED_NODE, [0.0, 0.0, decoupled_z[i]]),
            (HUB_NODE, [0.0, hub[i], 0.0]),
            (SENSOR_NODE, [0.0, sensor[i], 0.0]),
        ):
            lines.append(f"{node:10d}" + "".join(f"  {_fortran(v, 6)}" for v in vec))
    (directory / f"{JOB}.dat").write_text("\n".join(lines) + "\n", encoding="utf-8")

    frd = ["    1C", f"    1UVERSION           Version {version}"]
    for i in range(k):
        freq = omega[i] / (2 * math.pi) if lam[i] >= 0 else 0.0
        frd += [f"    1PMODE{i + 1:23d}", f"  100CL  {101 + i:3d}{freq:12.5E}           3"]
        frd += [" -4  DISP        4    1"]
        frd.append(f" -1{HUB_NODE:10d}{0.0:12.5E}{hub[i]:12.5E}{0.0:12.5E}")
        frd.append(f" -1{DECOUPLED_NODE:10d}{0.0:12.5E}{0.0:12.5E}{decoupled_z[i]:12.5E}")
        frd.append(" -3")
    frd.append(" 9999")
    (directory / f"{JOB}.frd").write_text("\n".join(frd) + "\n", encoding="utf-8")

    log = [f"CalculiX Version {version}, Copyright(C) 1998-2022 Guido Dhondt", log_extra]
    if finished:
        log += ["", " Job finished", ""]
    (directory / f"{JOB}.log").write_text("\n".join(log) + "\n", encoding="utf-8")
    return lam, phi


def layout(expected_rigid: int = 1) -> DeckLayout:
    return DeckLayout(
        motor_dof=(HUB_NODE, 2, 1.0 / R_LEVER),
        hub_dof=(HUB_NODE, 2, 1.0 / R_LEVER),
        sensor_node=SENSOR_NODE,
        payload_node=0,
        hub="free",
        expected_rigid_modes=expected_rigid,
        modes=3,
        output_set="NOUT",
        arm_nodes=1,
        arm_elements=1,
        stations=(0.0, R_TIP),
        total_inertia=J_H + M_TIP * R_TIP**2,
    )


def test_fortran_reals_are_read_back():
    values = [0.0, 1.0, -0.5, 3.017142e-12, 1e-101, -2.5e105, 9.99999999e3]
    text = " ".join(_fortran(v) for v in values)
    assert "0.1000000-100" in text  # the three-digit exponent form without 'E'
    np.testing.assert_allclose(parser._floats(text), values, rtol=1e-6)
    # adjacent fields without a blank, as in .frd lines
    assert parser._floats("0.00000E+00-1.48000E-03") == [0.0, -1.48e-3]


def test_parse_dat_returns_the_two_dof_numbers(tmp_path):
    lam, phi = write_job(tmp_path)
    res = parse_dat(tmp_path / f"{JOB}.dat")
    assert res.n_modes == 3
    np.testing.assert_allclose(res.eigenvalues[1], lam[1], rtol=1e-6)
    np.testing.assert_allclose(res.omega[1], math.sqrt(lam[1]), rtol=1e-6)
    np.testing.assert_allclose(res.frequencies_hz[1], math.sqrt(lam[1]) / (2 * math.pi), rtol=1e-6)
    _, _, m, r_z = two_dof_modes()
    np.testing.assert_allclose(res.participation[:2, 5], phi.T @ m @ r_z, rtol=1e-6, atol=1e-12)
    assert res.participation[0, 1] == pytest.approx(1e-101, rel=1e-6)  # three-digit exponent
    np.testing.assert_allclose(res.effective_mass[:2, 5], (phi.T @ m @ r_z) ** 2, rtol=1e-5)
    assert res.total_effective_mass[5] == pytest.approx(r_z @ m @ r_z, rel=1e-6)
    np.testing.assert_allclose(res.dof(HUB_NODE, 2)[:2], R_LEVER * phi[0], rtol=1e-5)
    np.testing.assert_allclose(res.dof(DECOUPLED_NODE, 3), [0.0, 0.0, 0.5], atol=1e-12)
    with pytest.raises(PlantFileError, match="no displacements of node 42"):
        res.dof(42, 1)


def test_parse_frd_reads_version_frequencies_and_displacements(tmp_path):
    lam, phi = write_job(tmp_path)
    frd = parse_frd(tmp_path / f"{JOB}.frd", nodes=(HUB_NODE,))
    assert frd.version == "2.20"
    np.testing.assert_allclose(frd.frequencies_hz[1], math.sqrt(lam[1]) / (2 * math.pi), rtol=1e-5)
    np.testing.assert_allclose(frd.displacements[HUB_NODE][:2, 1], R_LEVER * phi[0], rtol=1e-4)


def test_modal_data_is_mass_normalised_with_the_rigid_inertia(tmp_path):
    _, phi = write_job(tmp_path)
    res = read_calculix_results(
        tmp_path, JOB, expected_modes=3, returncode=0, check_nodes=(HUB_NODE,)
    )
    assert res.version == "2.20"
    md = modal_data_from_results(res, layout())
    assert md.sensor_names == (MOTOR_ANGLE, ARM_DISPLACEMENT, HUB_ANGLE)
    assert md.omega[0] == 0.0
    j_total = J_H + M_TIP * R_TIP**2
    assert md.metadata["rigid_body_inertia"] == pytest.approx(j_total, rel=1e-5)
    # 7 significant digits are printed: relative resolution ~5e-6 at worst
    assert md.actuator[0] == pytest.approx(1 / math.sqrt(j_total), rel=1e-5)
    np.testing.assert_allclose(np.abs(md.actuator[:2]), np.abs(phi[0]), rtol=1e-5)
    checks = md.metadata["normalisation_checks"]
    assert checks["deck_inertia_times_shape_squared"] == pytest.approx(1.0, abs=1e-5)
    assert checks["rigid_participation_times_shape"] == pytest.approx(1.0, abs=1e-5)
    assert checks["flexible_participation_ratio"] < 1e-5
    # the decoupled third mode is dropped, the two coupled ones kept
    coupled = coupled_modes(md)
    assert coupled.n_modes == 2
    assert coupled.metadata["dropped_decoupled_modes"] == 1
    assert coupled.metadata["calculix_mode_numbers"] == [1, 2]


@pytest.mark.parametrize(
    ("kwargs", "call", "match"),
    [
        ({"log_extra": " *ERROR in d[n,s]aupd: info=-3"}, {}, r"error.*d\[n,s\]aupd"),
        ({"finished": False}, {}, "did not finish"),
        ({"version": "2.19"}, {}, "version '2.19'"),
        ({"drop_last_mode": True}, {"expected_modes": 3}, "2 modes, 3 were requested"),
        ({}, {"returncode": -6}, "signal 6"),
        ({}, {"returncode": 201}, "exit status 201"),
    ],
)
def test_read_rejects_failed_or_unknown_runs(tmp_path, kwargs, call, match):
    write_job(tmp_path, **kwargs)
    with pytest.raises(PlantFileError, match=match):
        read_calculix_results(tmp_path, JOB, **call)


def test_read_rejects_frd_that_disagrees_with_dat(tmp_path):
    write_job(tmp_path)
    lines = (tmp_path / f"{JOB}.frd").read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(f" -1{HUB_NODE:10d}") and k > 8)
    lines[i] = f" -1{HUB_NODE:10d}{0.0:12.5E}{1.0:12.5E}{0.0:12.5E}"
    (tmp_path / f"{JOB}.frd").write_text("\n".join(lines) + "\n")
    with pytest.raises(PlantFileError, match="disagree"):
        read_calculix_results(tmp_path, JOB, check_nodes=(HUB_NODE,))


def test_parse_dat_rejects_missing_and_malformed_tables(tmp_path):
    write_job(tmp_path)
    path = tmp_path / f"{JOB}.dat"
    good = path.read_text()
    path.write_text(good.replace("P A R T I C I P A T I O N", "X X X"))
    with pytest.raises(PlantFileError, match="P A R T I C I P A T I O N"):
        parse_dat(path)
    path.write_text(good.replace("\n      2   ", "\n      5   ", 1))
    with pytest.raises(PlantFileError, match=r"modes \[1, 5, 3\]"):
        parse_dat(path)
    path.write_text("")
    with pytest.raises(PlantFileError, match="empty"):
        parse_dat(path)
    with pytest.raises(PlantFileError, match="cannot be read"):
        parse_dat(tmp_path / "missing.dat")


def test_modal_data_rejects_wrong_normalisation(tmp_path):
    write_job(tmp_path, scale=2.0)  # eigenvectors twice as long: phi^T M phi = 4
    res = read_calculix_results(tmp_path, JOB)
    with pytest.raises(PlantFileError, match="not mass-normalised"):
        modal_data_from_results(res, layout())


def test_modal_data_rejects_negative_eigenvalues_and_mechanisms(tmp_path):
    write_job(tmp_path, eigen_shift=-1.0e6)  # the rigid mode becomes omega = 1000j
    res = read_calculix_results(tmp_path, JOB)
    with pytest.raises(PlantFileError, match="negative eigenvalue"):
        modal_data_from_results(res, layout())
    write_job(tmp_path)
    res = read_calculix_results(tmp_path, JOB)
    lam, _, _, _ = two_dof_modes()
    with pytest.raises(PlantFileError, match="2 rigid-body mode"):
        modal_data_from_results(res, layout(), rigid_tolerance=math.sqrt(lam[1]) * 1.01)
    with pytest.raises(PlantFileError, match="should have 0"):
        modal_data_from_results(res, layout(expected_rigid=0))


def test_check_log_quotes_the_first_error(tmp_path):
    log = tmp_path / "x.log"
    log.write_text("CalculiX Version 2.20\n *ERROR reading *ELEMENT:\n *ERROR again\n")
    with pytest.raises(PlantFileError, match=r"'\*ERROR reading \*ELEMENT:' \(and 1 more\)"):
        check_log(log)
    log.write_text("CalculiX Version 2.20\n Job finished\n")
    assert check_log(log) == "2.20"


def test_coupled_modes_keeps_rigid_and_threshold():
    md = ModalData(
        [0.0, 10.0, 20.0, 30.0],
        [1.0, 1e-9, 0.5, 0.0],
        [[1.0, 1e-9, 0.5, 0.0], [0.1, 1e-12, 0.0, 2e-6]],
        (MOTOR_ANGLE, ARM_DISPLACEMENT),
    )
    kept = coupled_modes(md, rtol=1e-6)
    np.testing.assert_array_equal(kept.omega, [0.0, 20.0, 30.0])  # mode 3 seen by the sensor only
    with pytest.raises(PlantFileError, match="rtol"):
        coupled_modes(md, rtol=0.0)
