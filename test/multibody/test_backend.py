"""The multibody plant as plant_sim's backend (flexarm_ros.multibody.backend), offline."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flexarm_ros.errors import ConfigError
from flexarm_ros.multibody import MultibodyBackend, MultibodyPlant, bench_parameters_for

REPO = Path(__file__).resolve().parents[2]


def _four_elements(tmp_path: Path) -> Path:
    data = yaml.safe_load((REPO / "config" / "bench_arm.yaml").read_text())
    data["/**"]["ros__parameters"]["arm"]["elements"] = 4
    path = tmp_path / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_dial_position_carries_the_mounting_offset(tmp_path: Path) -> None:
    path = _four_elements(tmp_path)
    backend = MultibodyBackend.from_file(path, sample_time=2e-4, load_position=0.185,
                                         nominal_payload_position=0.19, command_limit=28.8)
    assert backend.mounting_offset == pytest.approx(0.0035, abs=1e-15)
    assert backend.load_position == 0.185
    assert backend.plant.load_position == pytest.approx(0.1885, abs=1e-15)
    # it runs the plant of bench_parameters_for, sample for sample
    params, _ = bench_parameters_for(path, sample_time=2e-4, load_position=0.185,
                                     nominal_payload_position=0.19)
    plant = MultibodyPlant(params, command_limit=28.8)
    u = np.r_[np.full(20, 0.4), np.zeros(20), [math.nan], np.full(9, -0.2)]
    for value in u:
        a, b = backend.measure(), plant.measure()
        assert (a.position, a.velocity, a.effort, a.acceleration) == (
            b.position, b.velocity, b.effort, b.acceleration)
        backend.apply(float(value))
        plant.apply(float(value))
        backend.advance()
        plant.advance()
    assert backend.rejected_commands == 1 and backend.step_index == 50
    # live: the dial moves, the payload follows with the offset; beyond the arm is rejected
    backend.set_load_position(0.2)
    assert backend.load_position == 0.2
    assert backend.status()["payload_position"] == pytest.approx(0.2035, abs=1e-15)
    with pytest.raises(ConfigError, match="payload_position"):
        backend.set_load_position(0.233)  # 0.2365 m > L = 0.235 m
    assert backend.load_position == 0.2 and backend.status()["state"] == "running"


def test_sample_time_must_match_the_node_rate(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="'sample_time'.*sample_rate"):
        bench_parameters_for(_four_elements(tmp_path), sample_time=1e-4, load_position=0.19,
                             nominal_payload_position=0.19)


def test_load_position_check_changes_nothing_and_stop_torque_holds_zero(tmp_path: Path) -> None:
    """The node validates a whole parameter request first (check) and applies it after; its
    real-time command watchdog holds zero torque until the next accepted command."""
    backend = MultibodyBackend.from_file(_four_elements(tmp_path), sample_time=2e-4,
                                         load_position=0.19, nominal_payload_position=0.19,
                                         command_limit=28.8)
    assert backend.check_load_position(0.2) == 0.2
    with pytest.raises(ConfigError, match="dial 0.233 m"):
        backend.check_load_position(0.233)
    assert backend.load_position == 0.19
    assert backend.plant.load_position == pytest.approx(0.1935, abs=1e-15)
    backend.apply(2.0)
    backend.stop_torque()
    for _ in range(5):
        backend.advance()
    assert backend.plant.held_command == 0.0
    assert backend.rejected_commands == 0
    backend.apply(1.0)
    assert backend.plant.held_command == 1.0
