"""Tests of ``flexarm model fea`` (flexarm_ros.cli.fea_cmd) through the ``flexarm`` entry point."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from flexarm_ros.cli.main import main
from flexarm_ros.model.modal import load_modal_data
from flexarm_ros.model.plant import load_plant

CCX = shutil.which(os.environ.get("FLEXARM_CCX", "ccx"))
needs_ccx = pytest.mark.skipif(
    CCX is None,
    reason="CalculiX 'ccx' is not on PATH: run scripts/install_calculix.sh (the CI installs it).",
)


def test_fea_is_a_model_subcommand(capsys):
    assert main(["model", "fea", "--help"]) == 0
    out = capsys.readouterr().out
    for option in ("--load-position", "--family", "--out", "--config", "--modes"):
        assert option in out


def test_fea_needs_a_position_or_the_family(tmp_path, capsys):
    assert main(["model", "fea", "--out", str(tmp_path)]) == 2
    assert "--load-position" in capsys.readouterr().err


@needs_ccx
def test_fea_writes_deck_log_modal_data_plant_and_summary(tmp_path, capsys):
    out = tmp_path / "fea"
    code = main(
        ["model", "fea", "--load-position", "0.19", "--out", str(out), "--modes", "30", "--json"]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    (member,) = summary["members"]
    job = member["jobname"]
    assert job == "arm_190.0mm"
    for suffix in (".inp", ".dat", ".frd", ".log", "_modal.npz", "_plant.npz"):
        assert (out / f"{job}{suffix}").is_file()
    assert json.loads((out / "summary.json").read_text()) == summary
    assert "Job finished" in (out / f"{job}.log").read_text()
    plant = load_plant(out / f"{job}_plant.npz")
    assert plant.input_names == ("torque",)
    assert "motor_velocity" in plant.output_names
    assert plant.metadata["source"] == "calculix"
    modal = load_modal_data(out / f"{job}_modal.npz")
    assert modal.n_modes == member["coupled_modes"]
    assert member["calculix_modes"] == 30
    # the summary's comparison: first two flexible modes within the clamp excess (< 2 %)
    fea = np.array(member["omega_calculix"][1:3])
    ana = np.array(member["omega_analytical"][1:3])
    assert np.all((fea / ana - 1 > 0) & (fea / ana - 1 < 0.02))
    assert member["rigid_body_inertia_calculix"] == pytest.approx(
        member["rigid_body_inertia_analytical"], rel=1e-4
    )
    assert len(member["kept_modes"]) == 12  # rigid + 11 flexible


def test_fea_reports_a_missing_solver(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FLEXARM_CCX", "no-such-ccx-binary")
    assert main(["model", "fea", "--load-position", "0.19", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ERROR: ")
    assert "install_calculix.sh" in err


def test_fea_rejects_what_the_deck_cannot_model(tmp_path, capsys):
    config = tmp_path / "arm.yaml"
    config.write_text("arm:\n  payload_inertia: 1.0e-4\n", encoding="utf-8")
    args = ["model", "fea", "--load-position", "0.19", "--out", str(tmp_path)]
    code = main([*args, "--config", str(config)])
    assert code == 2
    assert "payload_inertia" in capsys.readouterr().err
