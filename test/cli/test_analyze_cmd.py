"""Tests of ``flexarm analyze`` and ``flexarm calibrate`` (flexarm_ros.cli.analyze_cmd)."""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
from _bagsim import (  # noqa: E402
    K0,
    POSITION,
    TRANSIENT,
    VEL_NOISE,
    simulate_session,
    write_flexarm_bag,
    write_mcap_ros2_bag,
)

from flexarm_ros.analysis import load_models, resonances  # noqa: E402
from flexarm_ros.cli.main import main  # noqa: E402
from flexarm_ros.ident import estimate_frf  # noqa: E402
from flexarm_ros.io import load_frf  # noqa: E402
from flexarm_ros.model import ModalData, build_rom, save_plant  # noqa: E402

LINE = re.compile(r"^\[analyze\] +\d+\.\d s  \S")


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def session():
    return simulate_session()


@pytest.fixture(scope="module")
def foreign(session, tmp_path_factory):
    """A bag written by the mcap library's ROS 2 writer, analysed by the command."""
    base = tmp_path_factory.mktemp("foreign")
    bag = write_mcap_ros2_bag(base / "ros2_bag", session)
    out = base / "out"
    code, stdout, stderr = run(["analyze", str(bag), "--out", str(out)])
    summary = json.loads((out / "analysis.json").read_text())
    return code, stdout, stderr, out, summary


def test_foreign_bag_is_analysed_with_progress_lines(foreign):
    code, stdout, stderr, out, summary = foreign
    assert code == 0, stderr
    assert summary["analysed"] is True and summary["issues"] == []
    assert [(e["id"], e["type"]) for e in summary["experiments"]] == [
        ("ident1", "identification"), ("step1", "step_reference"),
        ("step2", "step_disturbance")]
    lines = [ln for ln in stdout.splitlines() if ln.startswith("[analyze]")]
    assert len(lines) > 10 and all(LINE.match(ln) for ln in lines[:-1])
    for name in summary["files"]:
        assert (out / name).is_file(), name
    assert summary["sample_rate"] == 5000.0
    assert all(e["load_position"] == POSITION for e in summary["experiments"])


def test_foreign_bag_frf_equals_the_offline_estimate(foreign, session):
    out, summary = foreign[3], foreign[4]
    entry = summary["experiments"][0]
    frf = load_frf(out / entry["frf_file"])
    w = slice(K0, K0 + session.total)
    offline = estimate_frf(session.response.torque[w],
                           np.vstack([session.velocity[w], session.acceleration[w]]),
                           design=session.excitation, reference=session.excitation_value[w],
                           transient_periods=TRANSIENT)
    np.testing.assert_array_equal(frf.frf, offline.frf)
    np.testing.assert_array_equal(frf.variance, offline.variance)
    assert frf.load_position == POSITION
    assert frf.output_names == ("motor_velocity", "arm_acceleration")


def test_foreign_bag_fit_finds_the_roms_first_two_resonances(foreign):
    summary = foreign[4]
    fit = summary["experiments"][0]["fit"]
    w_rom, _ = resonances(load_models().rom_at(POSITION))
    fitted = [m["natural_frequency"] for m in fit["modes"]]
    for k in range(2):
        assert abs(fitted[k] / w_rom[k] - 1) < 0.005
        assert fit["modes"][k]["rom_frequency"] == pytest.approx(w_rom[k], rel=1e-12)


def test_foreign_bag_closed_loop_predictions_and_tuning(foreign):
    summary = foreign[4]
    for e in summary["experiments"][1:]:
        assert e["e_rms"] == pytest.approx(VEL_NOISE, rel=0.05)  # exact model: the noise
        assert e["e_pk_pk"] < 10 * VEL_NOISE
        assert {"overshoot", "settling_time", "measured", "predicted"} <= set(e)
    step = summary["experiments"][1]
    assert step["overshoot"] == pytest.approx(step["predicted"]["overshoot"], abs=2e-3)
    assert summary["experiments"][2]["overshoot"] is None  # disturbance step
    tuning = summary["tuning"]
    assert tuning["feasible"] is True
    assert tuning["ms"]["190 mm"] == pytest.approx(1.4, rel=1e-5)
    assert 0 < tuning["kp"] and 0 < tuning["ki"]
    assert tuning["recorded"] == {"kp": 0.15, "ki": 0.3, "feasible": False,
                                  "ms": tuning["recorded"]["ms"]}


def test_report_is_self_contained_and_links_every_file(foreign):
    out, summary = foreign[3], foreign[4]
    text = (out / "report.html").read_text()
    pngs = [f for f in summary["files"] if f.endswith(".png")]
    assert len(pngs) == 5
    assert text.count("src='data:image/png;base64,") == len(pngs)
    for name in summary["files"]:
        if name != "report.html":
            assert f"href='{name}'" in text, name
    assert not re.search(r"(src|href)=['\"]https?:", text)
    assert "<script" not in text
    assert "Problems found in the bag (0)" in text and "no problems found" in text
    assert "e_rms = " in text and "Resonances: fit vs models" in text


# ------------------------------------------------------------------------------ bad input
def _missing(s, path):
    return write_flexarm_bag(path, s, topics={"joint_states", "excitation/signal",
                                              "excitation/design", "velocity_controller/state"})


def _truncated(s, path):
    bag = write_flexarm_bag(path, simulate_session(steps=False), chunk_size=1 << 16)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(0.6 * len(data))])
    (bag / "metadata.yaml").unlink()
    return bag


def _disordered(s, path):
    return write_flexarm_bag(path, s, drop={"joint_states": np.arange(K0 + 3100, K0 + 3137)},
                             swap={"joint_states": np.array([K0 + 1200, K0 + 4000])})


def _no_design(s, path):
    return write_flexarm_bag(path, s, design=False)


@pytest.mark.parametrize(("build", "kinds", "ids"), [
    (_missing, {"missing_topic", "load_position_assumed"}, ["ident1", "step1", "step2"]),
    (_truncated, {"truncated", "truncated_run"}, ["ident1"]),
    (_disordered, {"out_of_order", "gaps"}, ["ident1", "step1", "step2"]),
    (_no_design, {"missing_topic", "no_design"}, ["step1", "step2"]),
], ids=["missing_topics", "truncated", "out_of_order_and_gaps", "no_design"])
def test_bad_bags_report_what_is_missing_and_what_was_analysed(session, tmp_path, build, kinds,
                                                                ids):
    bag = build(session, tmp_path / "bag")
    before = sorted(p.name for p in bag.iterdir())
    out = tmp_path / "out"
    code, stdout, stderr = run(["analyze", str(bag), "--out", str(out), "--fit-order", "11",
                                "--no-tuning"])
    assert code == 0, stderr
    summary = json.loads((out / "analysis.json").read_text())
    assert [e["id"] for e in summary["experiments"]] == ids
    assert kinds <= {i["kind"] for i in summary["issues"]}
    report = (out / "report.html").read_text()
    for issue in summary["issues"]:
        assert f"PROBLEM ({issue['kind']}): {issue['message']}" in stdout
        assert html.escape(issue["message"]) in report
    assert sorted(p.name for p in bag.iterdir()) == before  # the bag was not modified


def test_missing_accelerometer_leaves_the_velocity_frf(session, tmp_path):
    bag = _missing(session, tmp_path / "bag")
    out = tmp_path / "out"
    assert run(["analyze", str(bag), "--out", str(out), "--fit-order", "11", "--no-tuning"])[
        0] == 0
    summary = json.loads((out / "analysis.json").read_text())
    ident = summary["experiments"][0]
    assert [c["name"] for c in ident["channels"]] == ["motor_velocity"]
    (issue,) = [i for i in summary["issues"] if i["topic"] == "/accel"]
    assert "arm acceleration (its FRF is not estimated)" in issue["message"]
    assert load_frf(out / ident["frf_file"]).output_names == ("motor_velocity",)


def test_a_bag_with_nothing_to_analyse_exits_with_an_error(session, tmp_path):
    bag = write_flexarm_bag(tmp_path / "bag", session, topics={"accel", "plant_sim/status"})
    out = tmp_path / "out"
    code, stdout, stderr = run(["analyze", str(bag), "--out", str(out)])
    assert code == 2
    assert stderr.startswith("ERROR: nothing could be analysed")
    assert stderr.count("\n") == 1 and stderr.rstrip().endswith("report.html.")
    summary = json.loads((out / "analysis.json").read_text())
    assert summary["analysed"] is False and summary["experiments"] == []
    assert "sample rate is unknown" in summary["error"]
    assert "nothing could be analysed" in (out / "report.html").read_text()
    assert "PROBLEM (no_signals)" in stdout


def test_a_bag_without_design_and_state_finds_nothing_and_exits_2(session, tmp_path):
    # What a recorder of a launched graph with ~/state off holds: the loop topics only.
    bag = write_flexarm_bag(tmp_path / "bag", session, design=False,
                            topics={"joint_states", "accel", "excitation/signal",
                                    "plant_sim/status"})
    out = tmp_path / "out"
    code, stdout, stderr = run(["analyze", str(bag), "--out", str(out), "--no-tuning"])
    assert code == 2, stdout
    assert stderr.count("\n") == 1 and stderr.startswith("ERROR: nothing could be analysed: "
                                                         "no identification run or closed-loop")
    # one sentence: the reasons are clauses of it, it ends with the report's path
    assert stderr.rstrip().endswith(f"see {out / 'report.html'}.")
    assert ". " not in stderr.replace(f"{out / 'report.html'}.", "")
    assert "excitation/design" in stderr and "velocity_controller/state" in stderr
    summary = json.loads((out / "analysis.json").read_text())
    assert summary["analysed"] is False and summary["experiments"] == []


def test_an_unreadable_path_exits_with_an_error(tmp_path):
    code, _, stderr = run(["analyze", str(tmp_path / "absent"), "--out", str(tmp_path / "o")])
    assert code == 1 and "does not exist" in stderr


# ------------------------------------------------------------------------------ calibrate
def test_calibrate_command_updates_a_perturbed_rom_from_the_bags_frf(foreign, tmp_path):
    out = foreign[3]
    truth = load_models().family.at(POSITION)
    md = truth.modal
    start = build_rom(ModalData(md.omega * 1.03, md.actuator, md.sensors, md.sensor_names,
                                md.sensor_units, dict(md.metadata)),
                      damping=truth.damping * 1.5, actuator=truth.actuator,
                      kept=tuple(range(md.n_modes)))
    plant = save_plant(tmp_path / "start.npz", start.plant)
    cal = tmp_path / "cal"
    code, stdout, stderr = run(["calibrate", "--frf", str(out / "ident1_frf.npz"), "--plant",
                                str(plant), "--out", str(cal)])
    assert code == 0, stderr
    assert "[calibrate]" in stdout and "mode1.natural_frequency" in stdout
    summary = json.loads((cal / "calibration.json").read_text())
    for name in summary["files"]:
        assert (cal / name).is_file()
    params = {p["name"]: p for p in summary["parameters"]}
    for mode in (1, 2):
        w = params[f"mode{mode}.natural_frequency"]
        assert abs(w["value"] / md.omega[mode] - 1) < 1e-3
        assert abs(w["value"] - md.omega[mode]) < 3 * w["std"]
        z = params[f"mode{mode}.damping"]
        assert abs(z["value"] / truth.damping[mode] - 1) < 0.05


def test_calibrate_command_refuses_a_scale_without_the_analytical_model(foreign, tmp_path):
    plant = save_plant(tmp_path / "rom.npz", load_models().family.at(POSITION).plant)
    code, _, stderr = run(["calibrate", "--frf", str(foreign[3] / "ident1_frf.npz"), "--plant",
                           str(plant), "--scale", "mass", "--out", str(tmp_path / "cal")])
    assert code == 2 and stderr.startswith("ERROR:") and "family= and arm=" in stderr
