"""The ROM simulator's core: a ROM family stepped sample by sample, with sensor and drive realism.

This is everything the ``plant_sim`` node does apart from ROS: the node only turns parameters and
messages into calls of :class:`PlantSimulator`. The plant is stepped by
:class:`flexarm_ros.sim.DiscretePlant` (exact ZOH), so a run of the simulator with every realism
feature off equals :meth:`DiscretePlant.simulate` on the applied torque sequence.

Sample timing (also what the node publishes): at step k the simulator *measures*
``y[k] = C x[k] + D u[k-1]`` (the held command; D is zero for a ROM with actuator), then a command
``u[k]`` is *applied* and held over ``[kT, (k+1)T)`` while the state *advances* to ``x[k+1]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flexarm_ros.errors import ModelError, SimulationError
from flexarm_ros.model.family import RomFamily, state_transfer
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.rom import Rom
from flexarm_ros.sim.discrete import DiscretePlant

__all__ = [
    "GRAVITY",
    "Measurement",
    "PlantSimulator",
    "Realism",
]

#: Standard gravity [m/s^2], for accelerometer ranges given in g.
GRAVITY = 9.80665


@dataclass(frozen=True)
class Realism:
    """Sensor and drive non-idealities, all off by default.

    Parameters
    ----------
    encoder_bits : int
        Encoder resolution in bits per revolution (20 on the paper's drive); 0 = no quantisation.
    position_noise_std : float
        White noise on the encoder angle [rad] (before quantisation).
    velocity_noise_std : float
        White noise on the velocity measurement [rad/s].
    accel_noise_std : float
        White noise on the accelerometer [m/s^2].
    accel_range : float
        Accelerometer full-scale [m/s^2] (50 g on the paper's sensor); readings clip there.
    torque_limit : float
        Drive peak torque [N m] (14.4 N m); commands saturate there.
    coulomb_friction : float
        Coulomb friction torque [N m] opposing the motor velocity.
    viscous_friction : float
        Viscous friction coefficient [N m s/rad].
    seed : int
        Seed of the noise generator (same seed, same noise).
    """

    encoder_bits: int = 0
    position_noise_std: float = 0.0
    velocity_noise_std: float = 0.0
    accel_noise_std: float = 0.0
    accel_range: float = math.inf
    torque_limit: float = math.inf
    coulomb_friction: float = 0.0
    viscous_friction: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.encoder_bits, int) and 0 <= self.encoder_bits <= 40):
            msg = f"encoder_bits must be an integer in [0, 40], got {self.encoder_bits!r}."
            raise SimulationError(msg)
        for name in (
            "position_noise_std",
            "velocity_noise_std",
            "accel_noise_std",
            "coulomb_friction",
            "viscous_friction",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f"{name} must be a finite number >= 0, got {value!r}."
                raise SimulationError(msg)
        for name in ("accel_range", "torque_limit"):
            value = getattr(self, name)
            if not (value > 0.0) or math.isnan(value):
                msg = f"{name} must be > 0 (inf for none), got {value!r}."
                raise SimulationError(msg)

    @classmethod
    def paper(cls, seed: int = 0) -> Realism:
        """The paper's hardware (Table 1): 20-bit encoder, ±50 g accelerometer, 14.4 N m peak."""
        return cls(encoder_bits=20, accel_range=50.0 * GRAVITY, torque_limit=14.4, seed=seed)

    @property
    def noisy(self) -> bool:
        """True when any noise is enabled."""
        return bool(self.position_noise_std or self.velocity_noise_std or self.accel_noise_std)


@dataclass(frozen=True)
class Measurement:
    """One sample of the sensors (SI units)."""

    step: int
    time: float  # [s]
    position: float  # motor angle [rad]
    velocity: float  # motor velocity [rad/s]
    effort: float  # torque applied over the previous sample [N m]
    acceleration: float  # tangential arm acceleration at the accelerometer [m/s^2]


class PlantSimulator:
    """Step a ROM (or a fixed plant) sample by sample, with realism and live load position.

    Parameters
    ----------
    model : RomFamily or Plant
        A ROM family (the load position is then live) or one fixed plant with outputs
        ``motor_angle``, ``motor_velocity`` and optionally ``arm_acceleration``.
    sample_time : float
        Sample time [s].
    load_position : float, optional
        Initial load position [m] (family only; default: the middle grid point).
    realism : Realism, optional
        Sensor and drive non-idealities.
    command_limit : float
        Commands with ``|u|`` above this [N m] are rejected (counted; the last good one is held).
    """

    def __init__(
        self,
        model: RomFamily | Plant,
        sample_time: float,
        *,
        load_position: float | None = None,
        realism: Realism | None = None,
        command_limit: float = math.inf,
    ) -> None:
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            msg = f"sample_time must be a positive number of seconds, got {sample_time!r}."
            raise SimulationError(msg)
        if not (command_limit > 0.0):
            msg = f"command_limit must be > 0 N m, got {command_limit!r}."
            raise SimulationError(msg)
        self.sample_time = float(sample_time)
        self.realism = realism or Realism()
        self.command_limit = float(command_limit)
        self._family: RomFamily | None = model if isinstance(model, RomFamily) else None
        self._rom: Rom | None = None
        if self._family is not None:
            lo, hi = self._family.range
            position = self._family.positions[len(self._family.positions) // 2]
            if load_position is not None:
                position = self._family.check_position(load_position)
            self._rom = self._family.at(position)
            plant = self._rom.plant
            self.load_position: float | None = position
        else:
            assert isinstance(model, Plant)
            plant = model
            self.load_position = model.metadata.get("load_position")
            if load_position is not None:
                raise SimulationError("A fixed plant file has no live load position.")
        self._set_plant(plant)
        self.step_index = 0
        self.held_command = 0.0
        self.applied_torque = 0.0
        self.rejected_commands = 0
        self._rng = np.random.default_rng(self.realism.seed)

    def _set_plant(self, plant: Plant) -> None:
        try:
            self._i_angle = plant.output_index("motor_angle")
            self._i_velocity = plant.output_index("motor_velocity")
        except ModelError as err:
            raise SimulationError(f"The simulated plant is unusable: {err}") from err
        self._i_accel = (
            plant.output_index("arm_acceleration") if "arm_acceleration" in plant.output_names else None
        )
        if plant.n_inputs != 1:
            msg = f"The simulated plant must have one input (torque), found {plant.n_inputs}."
            raise SimulationError(msg)
        state = getattr(self, "discrete", None)
        x = state.state if state is not None else None
        self.discrete = DiscretePlant(plant, self.sample_time)
        if x is not None:
            self.discrete.reset(x)

    @property
    def plant(self) -> Plant:
        """The continuous plant currently simulated."""
        return self.discrete.plant

    @property
    def family(self) -> RomFamily | None:
        """The ROM family (None for a fixed plant)."""
        return self._family

    @property
    def time(self) -> float:
        """Simulated time of the current sample [s]."""
        return self.step_index * self.sample_time

    def set_load_position(self, position: float) -> None:
        """Change the load position [m] without a jump in motor angle and velocity.

        Raises
        ------
        ModelError
            If the position is outside the family's range (nothing changes).
        SimulationError
            If the simulator runs a fixed plant.
        """
        position = self.check_load_position(position)
        assert self._family is not None
        new_rom = self._family.at(position)
        assert self._rom is not None
        transfer = state_transfer(self._rom, new_rom)
        x = transfer @ self.discrete.state
        self.discrete = DiscretePlant(new_rom.plant, self.sample_time, x0=x)
        self._rom = new_rom
        self.load_position = position

    def check_load_position(self, position: float) -> float:
        """Validate a load position [m] for :meth:`set_load_position`; nothing changes.

        Returns the position as :meth:`set_load_position` would use it.

        Raises
        ------
        ModelError
            If the position is outside the family's range.
        SimulationError
            If the simulator runs a fixed plant.
        """
        if self._family is None:
            raise SimulationError("The simulator runs a fixed plant; load position is not live.")
        return self._family.check_position(position)

    def stop_torque(self) -> None:
        """Hold a zero command from the current sample on (a drive's command-loss reaction).

        The next accepted :meth:`apply` replaces it; ``rejected_commands`` is unchanged.
        """
        self.held_command = 0.0

    def validate_command(self, command: float) -> str | None:
        """Reason why ``command`` [N m] would be rejected, or None if it is acceptable."""
        if not isinstance(command, (int, float)) or not math.isfinite(command):
            return f"torque command {command!r} is not a finite number"
        if abs(command) > self.command_limit:
            return f"torque command {command!r} N m exceeds the limit {self.command_limit!r} N m"
        return None

    def apply(self, command: float) -> bool:
        """Set the command for the current sample; a rejected one is counted and the last held.

        Returns True when accepted.
        """
        reason = self.validate_command(command)
        if reason is not None:
            self.rejected_commands += 1
            return False
        self.held_command = float(command)
        return True

    def _torque(self, velocity: float) -> float:
        r = self.realism
        torque = min(max(self.held_command, -r.torque_limit), r.torque_limit)
        if r.coulomb_friction or r.viscous_friction:
            torque -= r.coulomb_friction * float(np.sign(velocity)) + r.viscous_friction * velocity
        return torque

    def measure(self) -> Measurement:
        """The sensor readings of the current sample ``y[k]`` (realism applied)."""
        y = self.discrete.output(self.applied_torque)
        r = self.realism
        position = float(y[self._i_angle])
        velocity = float(y[self._i_velocity])
        accel = float(y[self._i_accel]) if self._i_accel is not None else math.nan
        if r.noisy:
            noise = self._rng.standard_normal(3)
            position += r.position_noise_std * noise[0]
            velocity += r.velocity_noise_std * noise[1]
            accel += r.accel_noise_std * noise[2]
        if r.encoder_bits:
            quantum = 2.0 * math.pi / (1 << r.encoder_bits)
            position = math.floor(position / quantum + 0.5) * quantum
        if math.isfinite(r.accel_range):
            accel = min(max(accel, -r.accel_range), r.accel_range)
        return Measurement(
            step=self.step_index,
            time=self.time,
            position=position,
            velocity=velocity,
            effort=self.applied_torque,
            acceleration=accel,
        )

    def advance(self) -> None:
        """Apply the held command over one sample: ``x[k+1] = Ad x[k] + Bd u[k]``."""
        r = self.realism
        velocity = 0.0
        if r.coulomb_friction or r.viscous_friction:  # only friction needs the velocity
            velocity = float(self.discrete.output(self.applied_torque)[self._i_velocity])
        self.applied_torque = self._torque(velocity)
        self.discrete.step(self.applied_torque)
        self.step_index += 1
