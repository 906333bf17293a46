"""Tests of ``flexarm model poles`` (flexarm_ros.cli.model_cmd) and the config path helper."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.cli import model_cmd
from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import ConfigError
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.beam import assemble_beam, beam_poles

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
PAPER_POLES = np.array(
    [339.07, 1281.10, 4174.98, 8709.23, 16372.05, 26653.93, 42495.65, 63216.13]
)
# shared/notes/paper-model-notes.md item 1: consistent model, Table 2, payload at the tip, n = 4
REDERIVED_POLES = np.array(
    [254.42, 1211.41, 3810.71, 8046.21, 15096.59, 24601.88, 39273.02, 56857.76]
)

TABLE2_RIGID_YAML = """\
/**:
  ros__parameters:
    arm:
      hub_inertia: 0.0024
      arm_length: 0.235
      mass_per_length: 0.71687022
      flexural_rigidity: 12.40382832879559
      payload_mass: 1.049
      payload_position: 0.19
      sensor_position: 0.235
      elements: 8
      rotor_inertia: 0.0
      coupling_stiffness: .inf
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexarm")
    sub = parser.add_subparsers(dest="command", required=True)
    model_cmd.add_parser(sub)
    return parser


def _call(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    args = _parser().parse_args(argv)
    code = args.func(args)
    out, err = capsys.readouterr()
    return code, out, err


def _json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    code, out, err = _call([*argv, "--json"], capsys)
    assert code == 0, err
    return json.loads(out)


def _flexible(pairs: list[list[float]]) -> np.ndarray:
    poles = np.array([complex(re, im) for re, im in pairs])
    return np.sort(poles.imag[poles.imag > 0.0])


def test_bare_published_command_prints_the_paper_poles(capsys: pytest.CaptureFixture[str]) -> None:
    summary = _json(["model", "poles", "--formulation", "published"], capsys)
    assert summary["formulation"] == "published"
    assert summary["elements"] == 4
    assert summary["payload_position"] == 0.19
    assert summary["config"] is None  # PUBLISHED_PARAMETERS, not the config file
    assert len(summary["poles"]) == 18
    assert sum(1 for re, im in summary["poles"] if re == 0.0 and im == 0.0) == 2
    np.testing.assert_allclose(_flexible(summary["poles"]), PAPER_POLES, rtol=1e-5)
    np.testing.assert_allclose(summary["natural_frequencies"][1:], PAPER_POLES, rtol=1e-5)


def test_text_output_lists_the_poles_in_rad_per_s(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _call(["model", "poles", "--formulation", "published"], capsys)
    assert code == 0
    assert err == ""
    lines = out.splitlines()
    assert lines[0].startswith("Poles of the published beam model (4 elements")
    assert lines[0].endswith("[rad/s]:")
    poles = np.array([complex(line.replace(" ", "")) for line in lines[1:]])
    assert poles.size == 18
    # printed with 2 decimals: within 0.01 rad/s of the model, and within 1e-5 of the paper
    np.testing.assert_allclose(np.sort(poles.imag[poles.imag > 0]), PAPER_POLES, rtol=1e-5)


def test_default_uses_the_package_config_with_the_coupling_mode(
    capsys: pytest.CaptureFixture[str],
) -> None:
    summary = _json(["model", "poles"], capsys)
    assert summary["formulation"] == "consistent"
    assert Path(summary["config"]) == REPO_CONFIG
    params = load_arm_parameters(REPO_CONFIG)
    assert summary["elements"] == params.elements == 8
    assert summary["payload_position"] == params.payload_position == 0.19
    expected = beam_poles(assemble_beam(params))
    assert len(summary["poles"]) == expected.size == 2 * (2 * 8 + 2)  # rotor DOF included
    np.testing.assert_allclose(
        _flexible(summary["poles"]), np.sort(expected.imag[expected.imag > 0]), rtol=1e-12
    )
    # the config's coupling stiffness puts a mode at the paper's notch frequency (2640 rad/s)
    assert np.min(np.abs(_flexible(summary["poles"]) / 2640.0 - 1.0)) < 1e-3


def test_overrides_and_config_reproduce_the_table2_rederivation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "table2.yaml"
    config.write_text(TABLE2_RIGID_YAML, encoding="utf-8")
    argv = ["model", "poles", "--config", str(config), "--elements", "4"]
    summary = _json([*argv, "--payload-position", "0.235"], capsys)
    assert summary["elements"] == 4
    assert summary["payload_position"] == 0.235
    assert summary["config"] == str(config)
    np.testing.assert_allclose(_flexible(summary["poles"]), REDERIVED_POLES, rtol=1e-4)
    # moving the payload inwards raises the first frequency
    inward = _json([*argv, "--payload-position", "0.18"], capsys)
    assert _flexible(inward["poles"])[0] > 1.05 * REDERIVED_POLES[0]


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--formulation", "published", "--payload-position", "0.1"], "must sit at the tip"),
        (["--formulation", "published", "--config", "CONFIG"], "coupling_stiffness must be inf"),
        (["--config", "/nonexistent/arm.yaml"], "does not exist"),
        (["--elements", "0"], "'elements' must be an integer >= 1"),
        (["--payload-position", "0.5"], "'payload_position' must lie on the arm"),
    ],
)
def test_errors_print_error_and_return_2(
    argv: list[str], match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [str(REPO_CONFIG) if a == "CONFIG" else a for a in argv]
    code, out, err = _call(["model", "poles", *argv], capsys)
    assert code == 2
    assert out == ""
    assert err.startswith("ERROR: ")
    assert match in err


def test_run_dispatches_to_the_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    args = argparse.Namespace(
        model_command="poles",
        formulation="published",
        config=None,
        elements=None,
        payload_position=None,
        json=True,
    )
    assert model_cmd.run(args) == 0
    summary = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(_flexible(summary["poles"]), PAPER_POLES, rtol=1e-5)
    args.model_command = "zeros"
    assert model_cmd.run(args) == 2
    assert capsys.readouterr().err.startswith("ERROR: Unknown 'model' subcommand 'zeros'")


def test_model_requires_a_subcommand() -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["model"])


def test_default_config_path_prefers_the_source_checkout() -> None:
    assert default_config_path("arm.yaml") == REPO_CONFIG


def test_default_config_path_falls_back_to_the_installed_share_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    marker = tmp_path / "share" / "ament_index" / "resource_index" / "packages" / "flexarm_ros"
    marker.parent.mkdir(parents=True)
    marker.write_text("", encoding="utf-8")
    installed = tmp_path / "share" / "flexarm_ros" / "config" / "only_installed.yaml"
    installed.parent.mkdir(parents=True)
    installed.write_text("arm: {}\n", encoding="utf-8")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    assert default_config_path("only_installed.yaml") == installed
    with pytest.raises(ConfigError, match="'missing.yaml' was not found"):
        default_config_path("missing.yaml")
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    with pytest.raises(ConfigError, match="not in AMENT_PREFIX_PATH"):
        default_config_path("only_installed.yaml")
