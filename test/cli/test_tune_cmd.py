"""Tests of ``flexarm tune`` (flexarm_ros.cli.tune_cmd and tune_plots), run through main().

The plant set is the ROM family of config/plant_sim.yaml; results are checked against
independent computations: discrete closed-loop poles and sensitivity sweeps of the ZOH loop
(flexarm_ros.control.closed_loop), and the continuous design reached by two different F sources.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "control"))

from plantset import fixed_filter

from flexarm_ros.cli.main import main
from flexarm_ros.control import (
    closed_loop_poles,
    sensitivity_functions,
)
from flexarm_ros.control.tuning import (
    controller_design_from_parameters,
    family_plants,
    velocity_path,
)
from flexarm_ros.io.frf_file import FrfData, save_frf
from flexarm_ros.model.arm import read_ros_parameters
from flexarm_ros.model.plant import save_plant
from flexarm_ros.sim.discrete import DiscretePlant

CONFIG = Path(__file__).resolve().parents[2] / "config"
MS = 1.4


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["tune", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def _json(argv: list[str], capsys: pytest.CaptureFixture[str], code: int = 0) -> dict:
    got, out, err = _run([*argv, "--json"], capsys)
    assert got == code, err
    return json.loads(out)


@pytest.fixture(scope="module")
def members():
    return family_plants(CONFIG / "plant_sim.yaml")


@pytest.fixture(scope="module")
def design():
    return controller_design_from_parameters(
        read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller"))


def test_family_with_no_files_tunes_the_discrete_loop(capsys, members, design):
    data = _json(["--family"], capsys)
    assert data["applicable"] and data["feasible"] and data["verified"]
    assert data["discrete"] is True and data["sample_time"] == design.dt
    assert [p["name"] for p in data["plants"]] == ["180 mm", "185 mm", "190 mm", "195 mm",
                                                   "200 mm"]
    assert data["constraints"] == [{"kind": "S", "gamma": MS, "name": "S<1.4"}]
    norms = {n["plant"]: n["norm"] for n in data["norms"]}
    assert set(norms) == {p["name"] for p in data["plants"]}
    kp, ki = data["kp"], data["ki"]
    assert 0 < kp < 0.545 and ki > 0  # inside the P-only stability limit of the YAML's comment
    # independent: the ZOH loops with these gains are stable and meet Ms, one is active
    tuned = design.with_gains(kp, ki)
    omega = np.geomspace(0.05, 0.999999 * math.pi / design.dt, 60000)
    peaks = []
    for plant in members:
        dp = DiscretePlant(velocity_path(plant), design.dt)
        assert np.max(np.abs(closed_loop_poles(dp, tuned, include_hidden=True))) < 1.0
        peaks.append(np.max(np.abs(sensitivity_functions(dp, tuned, omega).S)))
    assert max(peaks) <= MS * (1 + 1e-6)
    assert max(peaks) >= MS * (1 - 2e-3)
    assert max(norms.values()) >= max(peaks) - 1e-9  # the refined norms are not below a sweep


def test_plot_writes_the_region_nyquist_and_sensitivity_figure(capsys, tmp_path):
    target = tmp_path / "fig" / "region.png"
    code, out, err = _run(["--family", "--plot", str(target)], capsys)
    assert code == 0, err
    assert "applicable" in out and "kp = " in out and f"figure: {target}" in out
    for name in ("180 mm", "185 mm", "190 mm", "195 mm", "200 mm"):
        assert name in out
    raw = target.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", raw[16:24])
    assert (width, height) == (1820, 1430)  # 14 x 11 in at 130 dpi
    assert len(raw) > 100_000  # four panels with curves, not an empty canvas


def test_continuous_design_is_the_same_from_a_fixed_file_and_from_the_config(
    capsys, tmp_path, members
):
    plants = []
    for p in members[::4]:
        plants += ["--plant", str(save_plant(tmp_path / f"p{p.metadata['load_position']}.npz",
                                             p))]
    f_file = save_plant(tmp_path / "filters.npz", fixed_filter())
    a = _json([*plants, "--fixed", str(f_file)], capsys)
    b = _json([*plants, "--config", str(CONFIG / "velocity_controller.yaml"), "--no-discrete"],
              capsys)
    assert a["discrete"] is False and b["discrete"] is False
    assert a["fixed"]["source"] == "state_space" and b["fixed"]["source"] == "design"
    assert a["applicable"] and b["applicable"]
    assert a["kp"] == pytest.approx(b["kp"], rel=1e-9)
    assert a["ki"] == pytest.approx(b["ki"], rel=1e-9)
    assert [p["name"] for p in a["plants"]] == ["180 mm", "200 mm"]


def test_frf_files_are_tuned_in_the_discrete_loop(capsys, tmp_path, members, design):
    paths = []
    omega = np.geomspace(0.05, 0.999 * math.pi / design.dt, 1500)
    for p in members[1::3]:
        resp = DiscretePlant(velocity_path(p), design.dt).frequency_response(omega)[0, 0]
        data = FrfData(omega=omega, frf=resp, variance=(0.02 * np.abs(resp)) ** 2, periods=4,
                       sample_rate=1.0 / design.dt, output_names=("motor_velocity",),
                       load_position=p.metadata["load_position"])
        paths += ["--frf", str(save_frf(tmp_path / f"f{p.metadata['load_position']}.npz", data))]
    nominal = _json(paths, capsys)
    robust = _json([*paths, "--robust", "--confidence", "0.99"], capsys)
    assert [p["name"] for p in nominal["plants"]] == ["185 mm FRF", "200 mm FRF"]
    assert [p["kind"] for p in nominal["plants"]] == ["frf", "frf"]
    assert nominal["applicable"] and robust["applicable"] and robust["robust"]
    assert robust["ki"] < nominal["ki"]


def test_a_design_binding_below_the_first_line_is_warned_about(capsys, tmp_path, members,
                                                               design):
    # the demo's grid (2 Hz lines from 2 Hz) of the 200 mm ROM: the low-frequency |S| peak of
    # the PI loop lies below the first line 12.57 rad/s
    member = next(p for p in members if p.metadata["load_position"] == 0.2)
    omega = 2.0 * math.pi * 2.0 * np.arange(1, 1246)
    resp = DiscretePlant(velocity_path(member), design.dt).frequency_response(omega)[0, 0]
    data = FrfData(omega=omega, frf=resp, variance=(1e-3 * np.abs(resp)) ** 2, periods=4,
                   sample_rate=1.0 / design.dt, output_names=("motor_velocity",),
                   load_position=0.2)
    path = str(save_frf(tmp_path / "frf_200mm.npz", data))
    for extra in (["--json"], []):
        code, out, err = _run(["--frf", path, *extra], capsys)
        assert code == 0, err
        assert "WARNING: 200 mm FRF: the S<1.4 peak" in err, err
        assert "below the first measured line (12.57 rad/s)" in err, err
    report = _json(["--frf", path], capsys)
    assert report["coverage_warnings"]
    low = [p for p in report["peak_coverage"] if p["frequency"] < omega[0]]
    assert low and all(not p["in_band"] and not p["covered"] for p in low)
    assert report["peak_coverage"][0]["band"] == [omega[0], omega[-1]]


def test_an_infeasible_constraint_exits_1_with_the_infeasibility_report(capsys):
    data = _json(["--family", "--constraint", "S:0.99"], capsys, code=1)
    assert data["feasible"] is False and data["applicable"] is False
    assert data["infeasibility"]["best_gammas"][0] >= 1.0  # Bode: max |S| >= 1
    assert "region is empty" in data["reason"]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        ([], ("No plant given",)),
        (["--family", "--constraint", "X:1"], ("kind must be one of",)),
        (["--family", "--constraint", "S"], ("KIND:GAMMA",)),
        (["--family", "--fixed", "f.npz", "--discrete"], ("--discrete designs against",)),
        (["--plant", "/nonexistent/p.npz"], ("/nonexistent/p.npz",)),
        (["--frf", "/nonexistent/f.npz"], ("/nonexistent/f.npz",)),
        (["--family", "--gain-margin", "0.5"], ("gain_margin_floor",)),
    ],
)
def test_bad_input_exits_2_with_an_error(capsys, argv, words):
    code, out, err = _run(argv, capsys)
    assert code == 2 and out == ""
    assert err.startswith("ERROR: ")
    for word in words:
        assert word in err, err


def test_fixed_and_config_are_mutually_exclusive(capsys):
    code, _, err = _run(["--family", "--fixed", "a.npz", "--config", "b.yaml"], capsys)
    assert code == 2 and "not allowed with argument" in err
