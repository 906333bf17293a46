"""The multibody plant as a ``plant_sim`` backend: the bench file, the dial position, the status.

``plant_sim`` (``model.kind: multibody``) and the offline reference of its tests build the plant
here, so both run the same machine. The node's ``load_position`` is the position the operator
sets (the nominal scale of the design, 180-200 mm); the bench payload sits where the bench file
says relative to that: ``r_p = load_position + (bench payload_position - nominal
payload_position)``, i.e. the bench file's mounting error (``config/bench_arm.yaml``: +3.5 mm)
travels with the payload. No ROS here.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from flexarm_ros.errors import ConfigError
from flexarm_ros.multibody.parameters import BenchArmParameters, load_bench_arm
from flexarm_ros.multibody.plant import FAILED, MultibodyPlant, PlantReading

__all__ = ["MultibodyBackend", "bench_parameters_for"]


def bench_parameters_for(
    path: str | Path, *, sample_time: float, load_position: float,
    nominal_payload_position: float,
) -> tuple[BenchArmParameters, float]:
    """Read a bench file and place its payload for the dial position ``load_position`` [m].

    Returns
    -------
    tuple
        The parameters (payload at ``load_position`` + mounting offset) and the offset [m].

    Raises
    ------
    ConfigError
        If the file is invalid, its ``integrator.sample_time`` is not ``sample_time`` (the
        node's ``sample_rate``), or the placed payload is not on the arm (the message names the
        parameter).
    """
    params = load_bench_arm(path)
    if not math.isclose(params.integrator.sample_time, sample_time, rel_tol=1e-12):
        msg = (
            f"Bench-arm parameter 'sample_time' = {params.integrator.sample_time!r} s in "
            f"{str(path)!r} does not match the node's sample_rate ({1.0 / sample_time!r} Hz)."
        )
        raise ConfigError(msg)
    offset = params.stage.payload_position - nominal_payload_position
    stage = params.stage.replace(payload_position=load_position + offset)
    return dataclasses.replace(params, stage=stage), offset


class MultibodyBackend:
    """A :class:`MultibodyPlant` with the node-facing interface of ``PlantSimulator``.

    ``measure``/``apply``/``advance``/``validate_command``, ``step_index``, ``time``,
    ``rejected_commands``, ``command_limit`` (settable) and ``load_position`` (the dial value)
    are those of :class:`flexarm_ros.sim.PlantSimulator`; :meth:`status` adds the backend's own
    state (``failed`` with the reason after a Newton failure: the plant then applies zero torque
    and repeats its last finite reading).

    Parameters
    ----------
    params : BenchArmParameters
        The bench arm, its payload already at ``load_position + mounting_offset``
        (:func:`bench_parameters_for`).
    mounting_offset : float
        Bench payload position minus the dial position [m].
    command_limit : float
        Commands with ``|u|`` above this [N m] are rejected (counted; the last good one held).
    """

    kind = "multibody"

    def __init__(self, params: BenchArmParameters, *, mounting_offset: float = 0.0,
                 command_limit: float = math.inf) -> None:
        self.mounting_offset = float(mounting_offset)
        self.plant = MultibodyPlant(params, command_limit=command_limit)
        self.sample_time = self.plant.sample_time
        #: Accelerometer noise [m/s^2] (the Imu covariance).
        self.accel_noise_std = params.drive.accel_noise_std
        self._dial = params.stage.payload_position - self.mounting_offset

    @classmethod
    def from_file(cls, path: str | Path, *, sample_time: float, load_position: float,
                  nominal_payload_position: float,
                  command_limit: float = math.inf) -> MultibodyBackend:
        """Build from a bench file (see :func:`bench_parameters_for`)."""
        params, offset = bench_parameters_for(
            path, sample_time=sample_time, load_position=load_position,
            nominal_payload_position=nominal_payload_position)
        backend = cls(params, mounting_offset=offset, command_limit=command_limit)
        backend._dial = float(load_position)
        return backend

    # the per-sample interface -------------------------------------------------------
    def measure(self) -> PlantReading:
        """Readings of the current sample (always finite)."""
        return self.plant.measure()

    def apply(self, command: float) -> bool:
        """Set the command of the current sample (a rejected one is counted, the last held)."""
        return self.plant.apply(command)

    def advance(self) -> None:
        """Integrate over one sample (zero torque once failed)."""
        self.plant.advance()

    def validate_command(self, command: float) -> str | None:
        """Reason why ``command`` would be rejected, or None."""
        return self.plant.validate_command(command)

    def check_load_position(self, position: float) -> float:
        """Validate a dial position [m] for :meth:`set_load_position`; nothing changes.

        Returns the dial position as :meth:`set_load_position` would use it.

        Raises
        ------
        ConfigError
            If the payload would leave the arm.
        SimulationError
            If the payload has a rotary inertia (it cannot be moved live).
        """
        value = float(position) if isinstance(position, (int, float)) else math.nan
        try:
            self.plant.check_load_position(value + self.mounting_offset)
        except ConfigError as err:
            msg = (f"{err} (dial {position!r} m + mounting offset {self.mounting_offset!r} m)")
            raise ConfigError(msg) from err
        return value

    def stop_torque(self) -> None:
        """Hold a zero command from the current sample on (a drive's command-loss reaction).

        The next accepted :meth:`apply` replaces it; ``rejected_commands`` is unchanged.
        """
        self.plant.held_command = 0.0

    def set_load_position(self, position: float) -> None:
        """Move the payload to the dial position ``position`` [m] (plus the mounting offset).

        Raises
        ------
        ConfigError
            If the payload would leave the arm (nothing changes).
        """
        value = float(position) if isinstance(position, (int, float)) else math.nan
        self.plant.set_load_position(value + self.mounting_offset)
        self._dial = value

    @property
    def step_index(self) -> int:
        """Index of the current sample."""
        return self.plant.step_index

    @property
    def time(self) -> float:
        """Simulated time of the current sample [s]."""
        return self.plant.time

    @property
    def rejected_commands(self) -> int:
        """Commands rejected so far."""
        return self.plant.rejected_commands

    @rejected_commands.setter
    def rejected_commands(self, value: int) -> None:
        self.plant.rejected_commands = value

    @property
    def command_limit(self) -> float:
        """Rejection limit of the commands [N m]."""
        return self.plant.command_limit

    @command_limit.setter
    def command_limit(self, value: float) -> None:
        self.plant.command_limit = float(value)

    @property
    def load_position(self) -> float:
        """The dial position [m] (the payload sits ``mounting_offset`` from it)."""
        return self._dial

    @property
    def failed(self) -> bool:
        """True after a Newton failure (the plant is stopped)."""
        return self.plant.state == FAILED

    def status(self) -> dict[str, Any]:
        """Backend fields of the node's status (JSON-serialisable)."""
        s = self.plant.status()
        return {
            "backend": self.kind,
            "state": s["state"],
            "reason": s["reason"],
            "failed_steps": s["failed_steps"],
            "payload_position": self.plant.load_position,
            "elements": s["elements"],
            "steps_per_sample": s["steps_per_sample"],
            "exudyn_module": s["exudyn_module"],
        }
