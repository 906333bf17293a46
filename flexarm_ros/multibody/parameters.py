"""Parameters of the multibody bench arm and their YAML loader (``config/bench_arm.yaml``).

The arm block uses the field names of ``config/arm.yaml`` (``arm.hub_inertia``, ``arm.arm_length``,
...), so a nominal design file can be simulated as it is; the ``multibody`` block adds what only a
built machine has (axial stiffness, damping, a flexible base, friction, ripple, the drive, sensor
offsets) and the integrator settings. Every value is SI (m, kg, N m, rad, s; rad/s unless a name
says Hz).

This module deliberately does not import :mod:`flexarm_ros.model`: the multibody plant is an
independent reference of the design model, so it validates its own parameter set.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from flexarm_ros.errors import ConfigError

__all__ = [
    "BENCH_ARM_FILE",
    "GRAVITY_ACCEL_RANGE_50G",
    "BenchArmParameters",
    "DriveParameters",
    "IntegratorSettings",
    "StageParameters",
    "load_bench_arm",
    "period_error",
    "substeps_for",
]

#: Standard gravity [m/s^2], for accelerometer ranges given in g.
STANDARD_GRAVITY = 9.80665
#: Full scale of the paper's +-50 g accelerometer [m/s^2].
GRAVITY_ACCEL_RANGE_50G = 50.0 * STANDARD_GRAVITY
#: Name of the bench-arm parameter file in the package's config directory.
BENCH_ARM_FILE = "bench_arm.yaml"


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        msg = f"Bench-arm parameter {name!r} must be a number, got {value!r}."
        raise ConfigError(msg)
    return float(value)


def _positive(name: str, value: Any, *, allow_inf: bool = False) -> None:
    v = _number(name, value)
    if not (v > 0.0) or (math.isinf(v) and not allow_inf):
        extra = " (inf for none)" if allow_inf else ""
        msg = f"Bench-arm parameter {name!r} must be a positive number{extra}, got {value!r}."
        raise ConfigError(msg)


def _non_negative(name: str, value: Any) -> None:
    v = _number(name, value)
    if not (math.isfinite(v) and v >= 0.0):
        msg = f"Bench-arm parameter {name!r} must be a finite number >= 0, got {value!r}."
        raise ConfigError(msg)


@dataclass(frozen=True)
class StageParameters:
    """Mechanics of the stage: rotor, coupling, hub, arm, payload, sensor, base frame.

    The first eleven fields have the names and meaning of ``config/arm.yaml`` (Table 2 of the
    paper); positions are radii from the rotation axis along the arm (the clamp is at 0).

    Parameters
    ----------
    hub_inertia : float
        Hub/flywheel inertia J_h [kg m^2].
    arm_length : float
        Arm length L from the clamp [m].
    mass_per_length : float
        Arm mass per length rho*S [kg/m].
    flexural_rigidity : float
        Bending stiffness E*I [N m^2].
    payload_mass : float
        Payload point mass m_p [kg].
    payload_position : float
        Payload radius r_p [m], in [0, L] (any point of any element).
    payload_inertia : float
        Payload rotary inertia about its centre J_p [kg m^2] (0: point mass).
    sensor_position : float
        Accelerometer radius r_s [m], in [0, L].
    elements : int
        Number of ANCF cable elements n (>= 1).
    rotor_inertia : float
        Motor rotor inertia J_m [kg m^2].
    coupling_stiffness : float
        Rotor-hub torsional stiffness k [N m/rad]; ``inf``: rigid (J_m is added to the hub and the
        torque acts on the hub).
    axial_rigidity : float
        Axial stiffness E*S [N] of the arm (1.70e7 N for the steel strip of Table 2).
    stiffness_damping : float
        Stiffness-proportional damping coefficient beta [s]: bending damping beta*EI, axial
        damping beta*EA, coupling damping beta*k (zeta_i = beta*omega_i/2).
    base_inertia : float
        Inertia of the motor stator and its base frame about the axis J_b [kg m^2]; 0: rigid base
        (the stator is the ground).
    base_stiffness : float
        Torsional stiffness of the base frame to the ground k_b [N m/rad] (the base-frame mode is
        at about sqrt(k_b/J_b)).
    base_damping_ratio : float
        Damping ratio of the base-frame mode (its damper is 2*zeta*sqrt(k_b*J_b)).
    """

    hub_inertia: float = 0.0024
    arm_length: float = 0.235
    mass_per_length: float = 0.71687022
    flexural_rigidity: float = 12.40382832879559
    payload_mass: float = 1.049
    payload_position: float = 0.19
    payload_inertia: float = 0.0
    sensor_position: float = 0.235
    elements: int = 8
    rotor_inertia: float = 1.5e-4
    coupling_stiffness: float = 982.5
    axial_rigidity: float = 190_295_301_291.7 * 8.9274e-5
    stiffness_damping: float = 0.0
    base_inertia: float = 0.0
    base_stiffness: float = math.inf
    base_damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        for name in ("arm_length", "mass_per_length", "flexural_rigidity", "axial_rigidity"):
            _positive(name, getattr(self, name))
        _positive("coupling_stiffness", self.coupling_stiffness, allow_inf=True)
        _positive("base_stiffness", self.base_stiffness, allow_inf=True)
        for name in (
            "hub_inertia",
            "payload_mass",
            "payload_inertia",
            "rotor_inertia",
            "stiffness_damping",
            "base_inertia",
            "base_damping_ratio",
        ):
            _non_negative(name, getattr(self, name))
        for name in ("payload_position", "sensor_position"):
            value = _number(name, getattr(self, name))
            if not (0.0 <= value <= self.arm_length):
                msg = (
                    f"Bench-arm parameter {name!r} must lie on the arm, in [0, "
                    f"{self.arm_length!r}] m, got {value!r}."
                )
                raise ConfigError(msg)
        elements = self.elements
        if isinstance(elements, bool) or not isinstance(elements, int) or elements < 1:
            msg = f"Bench-arm parameter 'elements' must be an integer >= 1, got {self.elements!r}."
            raise ConfigError(msg)
        if not self.rigid_coupling and self.rotor_inertia <= 0.0:
            msg = (
                "Bench-arm parameter 'rotor_inertia' must be > 0 with a finite "
                f"'coupling_stiffness' (the rotor is its own degree of freedom), got "
                f"{self.rotor_inertia!r}."
            )
            raise ConfigError(msg)
        if self.flexible_base and self.base_inertia <= 0.0:
            msg = (
                "Bench-arm parameter 'base_inertia' must be > 0 with a finite 'base_stiffness', "
                f"got {self.base_inertia!r}."
            )
            raise ConfigError(msg)
        if self.hub_inertia <= 0.0:
            msg = f"Bench-arm parameter 'hub_inertia' must be > 0, got {self.hub_inertia!r}."
            raise ConfigError(msg)

    @property
    def rigid_coupling(self) -> bool:
        """True when rotor and hub share one angle (``coupling_stiffness = inf``)."""
        return math.isinf(self.coupling_stiffness)

    @property
    def flexible_base(self) -> bool:
        """True when the stator sits on a flexible base frame (finite ``base_stiffness``)."""
        return math.isfinite(self.base_stiffness)

    @property
    def base_frequency(self) -> float:
        """Undamped base-frame frequency sqrt(k_b/J_b) [rad/s] (inf for a rigid base)."""
        if not self.flexible_base:
            return math.inf
        return math.sqrt(self.base_stiffness / self.base_inertia)

    def replace(self, **changes: Any) -> StageParameters:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class DriveParameters:
    """The drive and the sensors: everything between the torque command and the readings.

    Every feature is off by default (an ideal drive: the command is the shaft torque of the
    same sample).

    Parameters
    ----------
    torque_limit : float
        Peak torque [N m] (14.4 N m on the paper's drive); commands saturate there.
    delay_samples : int
        Computation/transport delay in samples (1 on a real drive; 0 = none).
    current_bandwidth : float
        Bandwidth of the 2nd-order current loop [rad/s] (0 = ideal, no current loop).
    current_damping : float
        Damping ratio of the current loop.
    coulomb_friction : float
        Coulomb (sliding) friction torque of the motor bearings F_c [N m].
    static_friction : float
        Breakaway (static) friction torque F_s >= F_c [N m] (Stribeck peak); 0 = no Stribeck term.
    stribeck_velocity : float
        Stribeck velocity v_s [rad/s] of the decay from F_s to F_c.
    viscous_friction : float
        Viscous friction coefficient b [N m s/rad].
    friction_smoothing : float
        Velocity v_r [rad/s] of the tanh regularisation of the sign function.
    ripple_amplitude : float
        Torque ripple/cogging amplitude [N m].
    ripple_order : int
        Harmonic order p of the ripple in the rotor angle (ripple = A*sin(p*phi + phase)).
    ripple_phase : float
        Ripple phase [rad].
    encoder_bits : int
        Encoder resolution in bits per revolution (20 on the paper's drive; 0 = exact).
    encoder_offset : float
        Encoder zero offset [rad] added to the measured angle.
    velocity_noise_std : float
        White noise on the velocity reading [rad/s].
    accel_range : float
        Accelerometer full scale [m/s^2] (50 g); readings clip there.
    accel_noise_std : float
        White noise on the accelerometer [m/s^2].
    accel_bias : float
        Accelerometer bias [m/s^2].
    accel_gain : float
        Accelerometer sensitivity factor (1 = nominal).
    seed : int
        Seed of the noise generator.
    """

    torque_limit: float = math.inf
    delay_samples: int = 0
    current_bandwidth: float = 0.0
    current_damping: float = 0.7
    coulomb_friction: float = 0.0
    static_friction: float = 0.0
    stribeck_velocity: float = 0.1
    viscous_friction: float = 0.0
    friction_smoothing: float = 0.05
    ripple_amplitude: float = 0.0
    ripple_order: int = 0
    ripple_phase: float = 0.0
    encoder_bits: int = 0
    encoder_offset: float = 0.0
    velocity_noise_std: float = 0.0
    accel_range: float = math.inf
    accel_noise_std: float = 0.0
    accel_bias: float = 0.0
    accel_gain: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        _positive("torque_limit", self.torque_limit, allow_inf=True)
        _positive("accel_range", self.accel_range, allow_inf=True)
        _positive("current_damping", self.current_damping)
        _positive("stribeck_velocity", self.stribeck_velocity)
        _positive("friction_smoothing", self.friction_smoothing)
        _positive("accel_gain", self.accel_gain)
        for name in (
            "current_bandwidth",
            "coulomb_friction",
            "static_friction",
            "viscous_friction",
            "ripple_amplitude",
            "velocity_noise_std",
            "accel_noise_std",
        ):
            _non_negative(name, getattr(self, name))
        for name in ("ripple_phase", "encoder_offset", "accel_bias"):
            if not math.isfinite(_number(name, getattr(self, name))):
                msg = f"Bench-arm parameter {name!r} must be finite, got {getattr(self, name)!r}."
                raise ConfigError(msg)
        for name, top in (("delay_samples", 100), ("ripple_order", 1000), ("encoder_bits", 40)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= top:
                msg = (f"Bench-arm parameter {name!r} must be an integer in [0, {top}], "
                       f"got {value!r}.")
                raise ConfigError(msg)
        if self.static_friction and self.static_friction < self.coulomb_friction:
            msg = (
                f"Bench-arm parameter 'static_friction' ({self.static_friction!r} N m) must be 0 "
                f"or >= 'coulomb_friction' ({self.coulomb_friction!r} N m)."
            )
            raise ConfigError(msg)

    @property
    def has_friction(self) -> bool:
        """True when any friction term is on."""
        return bool(self.coulomb_friction or self.static_friction or self.viscous_friction)

    @property
    def noisy(self) -> bool:
        """True when any noise is on."""
        return bool(self.velocity_noise_std or self.accel_noise_std)

    def friction_torque(self, velocity: float) -> float:
        """Bearing friction torque [N m] opposing the relative rotor velocity [rad/s].

        ``F = (F_c + (F_s - F_c) exp(-(v/v_s)^2)) tanh(v/v_r) + b v`` (Stribeck curve with a
        tanh-regularised sign: smooth, so the implicit integrator's Newton sees no jump).
        """
        sign = math.tanh(velocity / self.friction_smoothing)
        peak = self.static_friction - self.coulomb_friction if self.static_friction else 0.0
        stribeck = peak * math.exp(-((velocity / self.stribeck_velocity) ** 2))
        return (self.coulomb_friction + stribeck) * sign + self.viscous_friction * velocity

    def replace(self, **changes: Any) -> DriveParameters:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def period_error(omega: float, step: float) -> float:
    """Relative period error of the generalized-alpha (trapezoidal) scheme, ``(omega h)^2/12``.

    The leading term of the period elongation of the Newmark trapezoidal rule, which the
    generalized-alpha method with a spectral radius close to 1 shares (Chung & Hulbert 1993);
    measured on this model: 2.3 % for omega*h = 0.528, 0.09 % for 0.106.
    """
    return (omega * step) ** 2 / 12.0


def substeps_for(sample_time: float, max_frequency: float, tolerance: float) -> int:
    """Smallest number of integrator steps per sample with ``period_error <= tolerance``.

    From ``(omega_max h)^2/12 <= eps`` with ``h = T/m``: ``m >= T omega_max / sqrt(12 eps)``.
    For T = 200 us, omega_max = 5000 rad/s and eps = 0.1 %: ``m >= 9.13``, i.e. 10 sub-steps
    (h = 20 us, error 0.083 % at 5000 rad/s, 0.024 % at the 2640 rad/s coupling mode).
    """
    return max(1, math.ceil(sample_time * max_frequency / math.sqrt(12.0 * tolerance) - 1e-12))


@dataclass(frozen=True)
class IntegratorSettings:
    """Time stepping of the multibody plant.

    Parameters
    ----------
    sample_time : float
        Sample time T of the drive [s] (200 us).
    max_frequency : float
        Highest frequency that must be integrated accurately [rad/s] (5000 rad/s covers the
        coupling mode, the base-frame mode near 1 kHz and the 3rd bending mode).
    period_tolerance : float
        Allowed relative period error at ``max_frequency`` (0.1 %).
    substeps : int
        Integrator steps per sample; 0 = the smallest number that meets the tolerance
        (:func:`substeps_for`). A smaller explicit value is rejected.
    spectral_radius : float
        Spectral radius rho_inf of generalized-alpha, in [0, 1) (0.9: little numerical damping
        below ~0.1/h, damps the axial modes above ~1e5 rad/s).
    newton_absolute_tolerance : float
        Newton absolute tolerance; the default of Exudyn (1e-10) cannot be reached in the stiff
        axial direction (Newton stalls), 1e-6 changes outputs by <= 1e-8 relative.
    newton_relative_tolerance : float
        Newton relative tolerance.
    jacobian_update_per_step : bool
        False (default): modified Newton forms one Jacobian per sample and keeps it while Newton
        contracts (about 1.9 iterations per step); True: a fresh Jacobian in every step (about
        1.0 iteration per step, 2-3x slower here). Either way the stepwise and the batch run are
        bitwise equal: a ``SolveSteps`` call always starts with a fresh Jacobian, and the batch
        mode requests one at the first step of each sample too.
    """

    sample_time: float = 2e-4
    max_frequency: float = 5000.0
    period_tolerance: float = 1e-3
    substeps: int = 0
    spectral_radius: float = 0.9
    newton_absolute_tolerance: float = 1e-6
    newton_relative_tolerance: float = 1e-10
    jacobian_update_per_step: bool = False

    def __post_init__(self) -> None:
        _positive("sample_time", self.sample_time)
        _positive("max_frequency", self.max_frequency)
        _positive("period_tolerance", self.period_tolerance)
        _positive("newton_absolute_tolerance", self.newton_absolute_tolerance)
        _positive("newton_relative_tolerance", self.newton_relative_tolerance)
        if not (0.0 <= _number("spectral_radius", self.spectral_radius) < 1.0):
            msg = (
                "Bench-arm parameter 'spectral_radius' must lie in [0, 1) (index-3 constraints "
                f"need numerical damping), got {self.spectral_radius!r}."
            )
            raise ConfigError(msg)
        substeps = self.substeps
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 0:
            msg = f"Bench-arm parameter 'substeps' must be an integer >= 0, got {self.substeps!r}."
            raise ConfigError(msg)
        needed = substeps_for(self.sample_time, self.max_frequency, self.period_tolerance)
        if self.substeps and self.substeps < needed:
            err = period_error(self.max_frequency, self.sample_time / self.substeps)
            msg = (
                f"Bench-arm parameter 'substeps' = {self.substeps} is too coarse: the step "
                f"{self.sample_time / self.substeps:.3g} s gives a period error of {err:.2%} at "
                f"{self.max_frequency:g} rad/s (allowed {self.period_tolerance:.2%}); use >= "
                f"{needed} or 0 (automatic)."
            )
            raise ConfigError(msg)

    @property
    def steps_per_sample(self) -> int:
        """The number of integrator steps per sample actually used."""
        return self.substeps or substeps_for(
            self.sample_time, self.max_frequency, self.period_tolerance
        )

    @property
    def step_size(self) -> float:
        """Integrator step h = T / steps_per_sample [s]."""
        return self.sample_time / self.steps_per_sample


@dataclass(frozen=True)
class BenchArmParameters:
    """Everything the multibody plant needs: mechanics, drive/sensors, time stepping."""

    stage: StageParameters = field(default_factory=StageParameters)
    drive: DriveParameters = field(default_factory=DriveParameters)
    integrator: IntegratorSettings = field(default_factory=IntegratorSettings)


_ARM_FIELDS = (
    "hub_inertia",
    "arm_length",
    "mass_per_length",
    "flexural_rigidity",
    "payload_mass",
    "payload_position",
    "payload_inertia",
    "sensor_position",
    "elements",
    "rotor_inertia",
    "coupling_stiffness",
)
_INT_FIELDS = {"elements", "delay_samples", "ripple_order", "encoder_bits", "seed", "substeps"}


def _build(cls: type, mapping: dict[str, Any], names: tuple[str, ...] | None, where: str) -> Any:
    known = {f.name for f in dataclasses.fields(cls)} if names is None else set(names)
    unknown = sorted(set(mapping) - known)
    if unknown:
        msg = f"Unknown bench-arm parameter(s) {unknown!r} in {where}; known: {sorted(known)!r}."
        raise ConfigError(msg)
    values: dict[str, Any] = {}
    for key, value in mapping.items():
        if key in _INT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, int):
                msg = f"Bench-arm parameter {key!r} in {where} must be an integer, got {value!r}."
                raise ConfigError(msg)
            values[key] = value
        elif key == "jacobian_update_per_step":
            if not isinstance(value, bool):
                msg = (f"Bench-arm parameter {key!r} in {where} must be true or false, "
                       f"got {value!r}.")
                raise ConfigError(msg)
            values[key] = value
        else:
            values[key] = _number(key, value)
    return values


def _section(data: dict[str, Any], name: str, where: str) -> dict[str, Any]:
    block = data.get(name, {})
    if not isinstance(block, dict):
        msg = f"{where}: {name!r} must be a mapping, found {type(block).__name__}."
        raise ConfigError(msg)
    return block


def load_bench_arm(path: str | Path) -> BenchArmParameters:
    """Load a bench-arm parameter file such as ``config/bench_arm.yaml``.

    The file is a ROS 2 parameter file whose wildcard block ``/**: ros__parameters:`` holds
    ``arm`` (the names of ``config/arm.yaml``) and ``multibody`` with the sub-blocks ``stage``
    (the extra mechanics of :class:`StageParameters`), ``drive`` (:class:`DriveParameters`) and
    ``integrator`` (:class:`IntegratorSettings`). A bare mapping without ``/**`` is accepted too.

    Raises
    ------
    ConfigError
        If the file is missing, not YAML, or a value is unknown, of the wrong type or out of
        range (the message names the parameter).
    """
    path = Path(path)
    where = repr(str(path))
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        msg = f"Bench-arm file {where} does not exist."
        raise ConfigError(msg) from err
    except yaml.YAMLError as err:
        msg = f"Bench-arm file {where} is not valid YAML: {err}."
        raise ConfigError(msg) from err
    if not isinstance(data, dict):
        msg = f"Bench-arm file {where} must hold a mapping."
        raise ConfigError(msg)
    wildcard = data.get("/**")
    if isinstance(wildcard, dict) and isinstance(wildcard.get("ros__parameters"), dict):
        data = wildcard["ros__parameters"]
    arm = _section(data, "arm", where)
    multibody = _section(data, "multibody", where)
    stage_extra = _section(multibody, "stage", where)
    unknown = sorted(set(multibody) - {"stage", "drive", "integrator"})
    if unknown:
        msg = f"Unknown block(s) {unknown!r} under 'multibody' in {where}."
        raise ConfigError(msg)
    stage_values = _build(StageParameters, arm, _ARM_FIELDS, f"{where} (arm)")
    extra_names = tuple(n for n in (f.name for f in dataclasses.fields(StageParameters))
                        if n not in _ARM_FIELDS)
    stage_values.update(_build(StageParameters, stage_extra, extra_names, f"{where} (stage)"))
    drive_values = _build(DriveParameters, _section(multibody, "drive", where), None, where)
    integ_values = _build(
        IntegratorSettings, _section(multibody, "integrator", where), None, where
    )
    return BenchArmParameters(
        stage=StageParameters(**stage_values),
        drive=DriveParameters(**drive_values),
        integrator=IntegratorSettings(**integ_values),
    )
