"""The bench arm as a geometrically nonlinear flexible multibody system (Exudyn).

An independent reference of the design model: nothing here comes from :mod:`flexarm_ros.model`
(the role Abaqus and OOFELIE play in sec. 3 of [1]). The stage is built from Exudyn items:

- **rotor** J_m: ``Node1D`` + ``ObjectRotationalMass1D``; the motor torque (drive torque +
  ripple/cogging - bearing friction) is a ``LoadCoordinate`` on it;
- **coupling**: ``ObjectConnectorCoordinateSpringDamper`` (k, beta*k) between the rotor angle and
  the hub angle (absent for a rigid coupling: then J_m is part of the hub and the torque acts on
  it);
- **hub** J_h: ``NodeRigidBody2D`` + ``ObjectRigidBody2D``, pinned to the ground by
  ``ObjectJointRevolute2D``;
- **arm**: n ``ObjectANCFCable2D`` elements (cubic Hermite in absolute nodal coordinates: position
  and slope vector per node; EI, rho*S, EA) clamped to the hub by ``ObjectJointGeneric`` (axes
  x, y and the rotation about z) between a ``MarkerNodeRigid`` on the first node and a
  ``MarkerBodyRigid`` on the hub. Large rotation and large deflection are exact (no rotating-frame
  linearisation): centrifugal stiffening appears by itself;
- **payload** m_p at r_p anywhere on an element: an ``ObjectGenericODE2`` on the element's two
  nodes with the constant mass matrix m_p S^T S (S the element's shape functions at r_p; exact
  under large rotation because ANCF positions are linear in the nodal coordinates). With a
  rotary inertia J_p > 0 the payload is instead a rigid body (m_p, J_p) clamped to the cable at
  r_p (moving it live is then not supported);
- **base/stator**: the reaction path of the motor torque, a ``Node1D`` + ``ObjectRotationalMass1D``
  (J_b) on a torsional spring-damper to the ground (the base-frame mode near 1 kHz of sec. 3.2);
  the encoder measures the rotor angle relative to it and the bearing friction acts between them;
- **friction and ripple** (switchable): bearing friction between rotor and stator, Stribeck curve
  with a tanh-regularised sign (smooth), and torque ripple/cogging ``A sin(p phi + phase)`` of the
  rotor angle; both are evaluated from the state at the start of every integrator step (a
  pre-step function), i.e. explicitly over h = 20 us, so the friction slope is checked against
  the rotor inertia at construction;
- **drive** (switchable): delay line, saturation, 2nd-order current loop (exact over each sample;
  the torque held over the sample is the loop output's mean over it);
- **accelerometer** at r_s: the acceleration of the arm point, projected on the normal of the
  current arm slope there (the tangential acceleration in the rotating arm frame).

Damping is stiffness-proportional, ``C = beta K`` (sec. 3.9 of [1]): bending damping beta*EI, axial
damping beta*EA, coupling damping beta*k, so that each mode gets ``zeta_i = beta omega_i / 2``
(beta = 2.8e-5 s gives 1.5 % at 171 Hz). Mass-proportional (or Rayleigh, or constant modal)
damping is not offered: the coordinates here are absolute (ANCF positions and slopes, hub and
rotor angles), so a term ``alpha M q'`` would act on the rigid-body rotation itself, i.e. brake a
freely spinning arm as if by viscous friction to the ground, and it would not be invariant under
rotation. Stiffness-proportional damping acts on strain rates only (Exudyn's bendingDamping and
axialDamping damp the curvature and axial-strain rates), so it vanishes for rigid motion.

Time stepping: generalized-alpha (spectral radius 0.9) with modified Newton, ``m`` steps per sample
where ``(omega_max h)^2/12 <= 0.1 %`` (see :func:`~flexarm_ros.multibody.parameters.substeps_for`:
10 steps of 20 us for omega_max = 5000 rad/s at 5 kHz; 5 steps would give 0.33 % there and meet
0.1 % only up to 2740 rad/s). Stepwise co-simulation (:meth:`MultibodyPlant.advance`) initialises
the solver once and per sample sets the torque, the start and end times (the settings' and the
solver's own: ``SolveSteps`` counts its steps from the start time) and calls ``SolveSteps``; the
batch mode (:meth:`MultibodyPlant.simulate`) runs one ``SolveSteps`` over the whole sequence with
the torque taken from a buffer in a pre-step function (called with the END time of the step about
to be computed). Each ``SolveSteps`` call starts with a fresh Jacobian; the batch mode requests one
at the first step of every sample as well, so both modes iterate identically and their readings
are bitwise equal (same module, one thread). The Newton absolute tolerance is 1e-6: Exudyn's
default 1e-10 cannot be reached in the stiff axial direction and Newton stalls.

A torque change at a sample boundary is a load discontinuity: generalized-alpha would start the
step from the acceleration of the old load, which acts like a delay of about h/2 = 10 us of the
change (3 % of the rotor velocity after a 0.5 N m step). The torque acts on the rotor, a free 1D
coordinate with a diagonal mass (and its reaction on the stator, likewise), so the start-of-step
acceleration is moved to the new load exactly (``da = d tau / J_m``) whenever the torque changes.
Against the exact ZOH solution of the damped linear FE model (beta = 2.8e-5 s, 4 elements, torque
pulses) the readings then differ by 0.08 % (angle) and 0.27 % (velocity) of their range, instead
of 0.8 % and 2.3 % without the correction. With a rigid coupling the torque acts on the pinned
hub, which is constrained; there the h/2 lag remains (the angular momentum is off by 0.5 h d tau
during that one step and exact again afterwards, to rounding).

Sample timing is that of :class:`flexarm_ros.sim.PlantSimulator`: at step k the plant *measures*
``y[k]`` (state at t = kT), then a command ``u[k]`` is *applied* and the state *advances* to
``(k+1)T`` with the drive torque of that sample held (the current loop's output averaged over the
sample, after the delay and the saturation).

The compiled Exudyn module is pinned to the regular build (``exudynCPP``); the AVX2 "fast" module
differs at ~1e-10 and is refused, so that reference data do not depend on the CPU.

References
----------
.. [1] L. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design—Flexible Manipulator Case Study", Appl. Sci. 11(8), 3689, 2021.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ConfigError, SimulationError
from flexarm_ros.multibody.parameters import BenchArmParameters

if "exudyn" not in sys.modules:
    sys.exudynFast = False  # type: ignore[attr-defined]  # pin the regular (reference) module
import exudyn as exu  # noqa: E402
from exudyn import itemInterface as ei  # noqa: E402

__all__ = [
    "EXUDYN_MODULE",
    "MultibodyPlant",
    "PlantReading",
    "ancf_shape_functions",
]

FloatArray = NDArray[np.float64]

#: The compiled Exudyn module the plant runs on (always the regular build).
EXUDYN_MODULE: str = getattr(exu, "_compiledModuleName", "exudynCPP")

#: Status values of :attr:`MultibodyPlant.state`.
RUNNING = "running"
FAILED = "failed"


def ancf_shape_functions(s: float, length: float, *, derivative: int = 0) -> FloatArray:
    """ANCF cable shape functions at local coordinate ``s`` as a (2, 8) matrix.

    Position (or slope, ``derivative=1``) ``r(s) = S(s) e`` with the element coordinates
    ``e = [r_0, r_0', r_1, r_1']`` (2D vectors: node position and slope vector at both ends),
    ``S = [S1 I, S2 I, S3 I, S4 I]`` and the cubic Hermite polynomials of ``xi = s/l``:
    ``S1 = 1 - 3xi^2 + 2xi^3``, ``S2 = l(xi - 2xi^2 + xi^3)``, ``S3 = 3xi^2 - 2xi^3``,
    ``S4 = l(xi^3 - xi^2)``.
    """
    xi = s / length
    if derivative == 0:
        h = (1 - 3 * xi**2 + 2 * xi**3, length * (xi - 2 * xi**2 + xi**3),
             3 * xi**2 - 2 * xi**3, length * (xi**3 - xi**2))
    elif derivative == 1:
        h = ((-6 * xi + 6 * xi**2) / length, 1 - 4 * xi + 3 * xi**2,
             (6 * xi - 6 * xi**2) / length, 3 * xi**2 - 2 * xi)
    else:
        msg = f"ANCF shape function 'derivative' must be 0 or 1, got {derivative!r}."
        raise SimulationError(msg)
    return np.kron(np.asarray(h, dtype=float)[None, :], np.eye(2))


def _locate(position: float, arm_length: float, elements: int) -> tuple[int, float]:
    """Element index (0-based) containing ``position`` and the local coordinate in [0, l]."""
    length = arm_length / elements
    ratio = position / length
    nearest = round(ratio)
    if abs(ratio - nearest) <= 1e-9 * max(1.0, ratio):
        ratio = float(nearest)
    index = min(int(math.floor(ratio)), elements - 1)
    return index, min(max((ratio - index) * length, 0.0), length)


@dataclass(frozen=True)
class PlantReading:
    """One sample of the sensors (SI units); the fields of ``flexarm_ros.sim.Measurement``."""

    step: int
    time: float  # [s]
    position: float  # motor angle (encoder) [rad]
    velocity: float  # motor velocity [rad/s]
    effort: float  # drive torque applied over the previous sample [N m]
    acceleration: float  # tangential arm acceleration at the accelerometer [m/s^2]


class _Drive:
    """Delay line, saturation and 2nd-order current loop, advanced once per sample.

    The current loop ``tau'' + 2 zeta w tau' + w^2 tau = w^2 u`` is discretised exactly for a
    held input; the torque applied over the sample is its exact mean over the sample (so the
    impulse delivered per sample is right).
    """

    def __init__(self, params: BenchArmParameters) -> None:
        d = params.drive
        self.delay = d.delay_samples
        self.limit = d.torque_limit
        t = params.integrator.sample_time
        self.loop = d.current_bandwidth > 0.0
        if self.loop:
            w, z = d.current_bandwidth, d.current_damping
            a = np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
            b = np.array([0.0, w * w])
            # augmented exponential: state, and the integral of the output over the sample
            big = np.zeros((4, 4))
            big[:2, :2] = a
            big[:2, 2] = b
            big[3, :2] = [1.0, 0.0]
            e = scipy.linalg.expm(big * t)
            self.ad, self.bd = e[:2, :2], e[:2, 2]
            self.mean_x, self.mean_u = e[3, :2] / t, e[3, 2] / t
        self.reset()

    def reset(self) -> None:
        self.queue = [0.0] * self.delay
        self.x = np.zeros(2)

    def next_torque(self, command: float) -> float:
        """Torque [N m] over the coming sample for the command of this sample."""
        if self.delay:
            self.queue.append(command)
            command = self.queue.pop(0)
        u = min(max(command, -self.limit), self.limit)
        if not self.loop:
            return u
        torque = float(self.mean_x @ self.x + self.mean_u * u)
        self.x = self.ad @ self.x + self.bd * u
        return torque


class MultibodyPlant:
    """The bench arm stepped sample by sample (or in batch) on Exudyn.

    The per-sample interface is that of :class:`flexarm_ros.sim.PlantSimulator`:
    :meth:`measure`, :meth:`apply`, :meth:`advance`, :meth:`set_load_position`,
    :meth:`validate_command`, the counters ``step_index``/``rejected_commands`` and
    :meth:`status`; plus :meth:`reset` and the offline :meth:`simulate`.

    Parameters
    ----------
    params : BenchArmParameters, optional
        Mechanics, drive/sensors and time stepping (default: nominal values, ideal drive).
    command_limit : float, keyword-only
        Commands with ``|u|`` above this [N m] are rejected (counted; the last good one is held).

    Raises
    ------
    ConfigError
        If the parameters are inconsistent (e.g. a friction regularisation too sharp for the
        integrator step).
    SimulationError
        If Exudyn cannot initialise the solver, or the fast module is loaded.
    """

    def __init__(self, params: BenchArmParameters | None = None, *,
                 command_limit: float = math.inf) -> None:
        if EXUDYN_MODULE != "exudynCPP":
            msg = (f"The multibody plant needs the regular Exudyn module, but {EXUDYN_MODULE!r} "
                   "is loaded (sys.exudynFast or EXUDYN_MODULE=fast was set before import).")
            raise SimulationError(msg)
        if not (command_limit > 0.0):
            msg = f"command_limit must be > 0 N m, got {command_limit!r}."
            raise SimulationError(msg)
        self.parameters = params or BenchArmParameters()
        self.command_limit = float(command_limit)
        self.sample_time = self.parameters.integrator.sample_time
        self.steps_per_sample = self.parameters.integrator.steps_per_sample
        self._check_explicit_terms()
        self.load_position = self.parameters.stage.payload_position
        self._start_step = 0
        self.reset()

    # ------------------------------------------------------------------ construction

    def _check_explicit_terms(self) -> None:
        """Friction slope: evaluated at each step start, it must be stable for the rotor alone."""
        p, d = self.parameters.stage, self.parameters.drive
        if not d.has_friction:
            return
        slope = (max(d.coulomb_friction, d.static_friction) / d.friction_smoothing
                 + d.viscous_friction)
        inertia = p.rotor_inertia if not p.rigid_coupling else p.rotor_inertia + p.hub_inertia
        if p.flexible_base:
            inertia = inertia * p.base_inertia / (inertia + p.base_inertia)
        ratio = slope * self.parameters.integrator.step_size / inertia
        if ratio > 0.5:
            msg = (
                f"Bench-arm parameter 'friction_smoothing' = {d.friction_smoothing!r} rad/s is "
                f"too sharp: the friction slope {slope:.3g} N m s/rad times the step "
                f"{self.parameters.integrator.step_size:.3g} s over the rotor inertia is "
                f"{ratio:.2f} (> 0.5, the friction is evaluated at each step start)."
            )
            raise ConfigError(msg)

    def _build(self, initial: tuple[FloatArray, FloatArray] | None) -> None:
        stage = self.parameters.stage
        integ = self.parameters.integrator
        n = stage.elements
        length = stage.arm_length / n
        beta = stage.stiffness_damping
        sc = exu.SystemContainer()
        mbs = sc.AddSystem()
        ground = mbs.AddObject(ei.ObjectGround())
        ground_node = mbs.AddNode(ei.NodePointGround())
        m_ground_coord = mbs.AddMarker(
            ei.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))

        # hub (J_m joins it for a rigid coupling)
        hub_inertia = stage.hub_inertia + (stage.rotor_inertia if stage.rigid_coupling else 0.0)
        hub_node = mbs.AddNode(ei.NodeRigidBody2D(referenceCoordinates=[0.0, 0.0, 0.0]))
        hub = mbs.AddObject(  # pinned: its mass does not matter
            ei.ObjectRigidBody2D(mass=1.0, inertia=hub_inertia, nodeNumber=hub_node))
        m_ground_pos = mbs.AddMarker(
            ei.MarkerBodyPosition(bodyNumber=ground, localPosition=[0, 0, 0]))
        m_hub_pos = mbs.AddMarker(ei.MarkerBodyPosition(bodyNumber=hub, localPosition=[0, 0, 0]))
        mbs.AddObject(ei.ObjectJointRevolute2D(markerNumbers=[m_ground_pos, m_hub_pos]))
        m_hub_angle = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=hub_node, coordinate=2))
        m_hub_rigid = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=hub, localPosition=[0, 0, 0]))

        # rotor and coupling
        if stage.rigid_coupling:
            rotor_node, m_rotor = hub_node, m_hub_angle
        else:
            rotor_node = mbs.AddNode(ei.Node1D(referenceCoordinates=[0.0]))
            mbs.AddObject(
                ei.ObjectRotationalMass1D(inertia=stage.rotor_inertia, nodeNumber=rotor_node))
            m_rotor = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=rotor_node, coordinate=0))
            mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                markerNumbers=[m_rotor, m_hub_angle], stiffness=stage.coupling_stiffness,
                damping=beta * stage.coupling_stiffness))
        self._load_rotor = mbs.AddLoad(ei.LoadCoordinate(markerNumber=m_rotor, load=0.0))

        # base frame / stator: reaction path of the motor torque
        self._load_stator = None
        stator_node = None
        if stage.flexible_base:
            stator_node = mbs.AddNode(ei.Node1D(referenceCoordinates=[0.0]))
            mbs.AddObject(
                ei.ObjectRotationalMass1D(inertia=stage.base_inertia, nodeNumber=stator_node))
            m_stator = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=stator_node, coordinate=0))
            damping = 2.0 * stage.base_damping_ratio * math.sqrt(
                stage.base_stiffness * stage.base_inertia)
            mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                markerNumbers=[m_ground_coord, m_stator], stiffness=stage.base_stiffness,
                damping=damping))
            self._load_stator = mbs.AddLoad(ei.LoadCoordinate(markerNumber=m_stator, load=0.0))

        # arm: ANCF cable elements, straight along x from the axis
        nodes = [
            mbs.AddNode(ei.NodePoint2DSlope1(referenceCoordinates=[j * length, 0.0, 1.0, 0.0]))
            for j in range(n + 1)
        ]
        for j in range(n):
            mbs.AddObject(ei.ObjectANCFCable2D(
                length=length, massPerLength=stage.mass_per_length,
                bendingStiffness=stage.flexural_rigidity, axialStiffness=stage.axial_rigidity,
                bendingDamping=beta * stage.flexural_rigidity,
                axialDamping=beta * stage.axial_rigidity,
                nodeNumbers=[nodes[j], nodes[j + 1]], useReducedOrderIntegration=1,
                visualization=ei.VObjectANCFCable2D(show=False)))
        m_root = mbs.AddMarker(ei.MarkerNodeRigid(nodeNumber=nodes[0]))
        mbs.AddObject(ei.ObjectJointGeneric(markerNumbers=[m_hub_rigid, m_root],
                                            constrainedAxes=[1, 1, 0, 0, 0, 1]))

        # payload
        index, s = _locate(self.load_position, stage.arm_length, n)
        self._payload_element = index
        if stage.payload_mass > 0.0 and stage.payload_inertia == 0.0:
            shape = ancf_shape_functions(s, length)
            mbs.AddObject(ei.ObjectGenericODE2(
                nodeNumbers=[nodes[index], nodes[index + 1]],
                massMatrix=stage.payload_mass * shape.T @ shape,
                visualization=ei.VObjectGenericODE2(show=False)))
        elif stage.payload_inertia > 0.0:
            self._add_rigid_payload(mbs, index, s)

        sensor_element, sensor_s = _locate(stage.sensor_position, stage.arm_length, n)
        self._sensor_shape = ancf_shape_functions(sensor_s, length)
        self._sensor_slope = ancf_shape_functions(sensor_s, length, derivative=1)
        mbs.Assemble()

        idx_first = mbs.GetNodeODE2Index(nodes[sensor_element])
        idx_second = mbs.GetNodeODE2Index(nodes[sensor_element + 1])
        self._sensor_idx = np.r_[idx_first:idx_first + 4, idx_second:idx_second + 4]
        self._sensor_ref = np.r_[
            [sensor_element * length, 0.0, 1.0, 0.0],
            [(sensor_element + 1) * length, 0.0, 1.0, 0.0],
        ]
        self._i_rotor = mbs.GetNodeODE2Index(rotor_node) + (2 if stage.rigid_coupling else 0)
        self._i_hub = mbs.GetNodeODE2Index(hub_node) + 2
        self._i_stator = mbs.GetNodeODE2Index(stator_node) if stator_node is not None else None
        self._nodes = nodes
        self.sc, self.mbs = sc, mbs
        self._load_value = 0.0
        self._jump_gains: list[tuple[int, float]] = []
        if not stage.rigid_coupling:  # the rotor is a free 1D coordinate (the hub is not)
            self._jump_gains.append((self._i_rotor, 1.0 / stage.rotor_inertia))
            if self._i_stator is not None:
                self._jump_gains.append((self._i_stator, -1.0 / stage.base_inertia))

        if initial is not None:
            q, v = initial
            mbs.systemData.SetODE2Coordinates(q, configuration=exu.ConfigurationType.Initial)
            mbs.systemData.SetODE2Coordinates_t(v, configuration=exu.ConfigurationType.Initial)

        settings = exu.SimulationSettings()
        ti = settings.timeIntegration
        ti.numberOfSteps = self.steps_per_sample
        ti.startTime = self._start_step * self.sample_time
        ti.endTime = (self._start_step + 1) * self.sample_time
        ti.verboseMode = 0
        ti.adaptiveStep = False
        ti.generalizedAlpha.spectralRadius = integ.spectral_radius
        ti.generalizedAlpha.computeInitialAccelerations = True
        ti.newton.useModifiedNewton = True
        ti.newton.absoluteTolerance = integ.newton_absolute_tolerance
        ti.newton.relativeTolerance = integ.newton_relative_tolerance
        ti.newton.modifiedNewtonJacUpdatePerStep = integ.jacobian_update_per_step
        ti.newton.maxIterations = 25
        settings.solution.file.write = False
        settings.solution.sensors.writePeriod = 1e30
        settings.show.statistics = False
        settings.show.computationTime = False
        settings.linearSolver.solverType = exu.LinearSolverType.EigenDense
        settings.parallel.numberOfThreads = 1
        self.settings = settings
        self._batch_torque: FloatArray | None = None
        self._pre_step_set = False
        self.solver = exu.MainSolverImplicitSecondOrder()
        if not self.solver.InitializeSolver(mbs, settings):
            msg = f"Exudyn could not initialise the solver: {self.solver.GetErrorString()}"
            raise SimulationError(msg)

    def _add_rigid_payload(self, mbs: Any, index: int, s: float) -> None:
        """Payload with rotary inertia: a rigid body clamped to the cable at r_p."""
        stage = self.parameters.stage
        node = mbs.AddNode(ei.NodeRigidBody2D(referenceCoordinates=[self.load_position, 0.0, 0.0]))
        body = mbs.AddObject(ei.ObjectRigidBody2D(
            mass=max(stage.payload_mass, 1e-12), inertia=stage.payload_inertia, nodeNumber=node))
        cable = self._cable_object(mbs, index)
        m_cable = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=cable, localPosition=[s, 0.0, 0.0]))
        m_body = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))
        mbs.AddObject(ei.ObjectJointGeneric(markerNumbers=[m_cable, m_body],
                                            constrainedAxes=[1, 1, 0, 0, 0, 1]))

    @staticmethod
    def _cable_object(mbs: Any, index: int) -> int:
        cables = [k for k in range(mbs.systemData.NumberOfObjects())
                  if mbs.GetObject(k)["objectType"] == "ANCFCable2D"]
        return cables[index]

    # ------------------------------------------------------------------ loads

    def _motor_load(self, drive_torque: float) -> float:
        d = self.parameters.drive
        torque = drive_torque
        if d.ripple_amplitude or d.has_friction:
            q = self.mbs.systemData.GetODE2Coordinates()
            v = self.mbs.systemData.GetODE2Coordinates_t()
            angle, rate = q[self._i_rotor], v[self._i_rotor]
            if self._i_stator is not None:
                angle -= q[self._i_stator]
                rate -= v[self._i_stator]
            if d.ripple_amplitude:  # torque ripple / cogging: a harmonic of the rotor angle
                torque += d.ripple_amplitude * math.sin(d.ripple_order * angle + d.ripple_phase)
            if d.has_friction:
                torque -= d.friction_torque(rate)
        return torque

    def _set_loads(self, torque: float, *, jump: bool = False) -> None:
        """Set the motor torque on the rotor (and its reaction on the stator).

        With ``jump`` the start-of-step accelerations of the loaded free coordinates are moved to
        the new load (``da = d tau / J`` on the rotor, ``-d tau / J_b`` on the stator: both are
        unconstrained 1D coordinates with a diagonal mass), so that generalized-alpha does not
        start the step from the old load's acceleration (which delays a torque step by ~h/2).
        """
        change = torque - self._load_value
        self.mbs.SetLoadParameter(self._load_rotor, "load", torque)
        if self._load_stator is not None:
            self.mbs.SetLoadParameter(self._load_stator, "load", -torque)
        self._load_value = torque
        if jump and change and self._jump_gains:
            sd = self.mbs.systemData
            acc = np.asarray(sd.GetODE2Coordinates_tt())
            for index, gain in self._jump_gains:
                acc[index] += gain * change
            sd.SetODE2Coordinates_tt(acc)

    def _use_pre_step(self, on: bool) -> None:
        """Install or remove the pre-step function (a Python call per step costs time)."""
        if on != self._pre_step_set:
            self.mbs.SetPreStepUserFunction(self._pre_step if on else 0)
            self._pre_step_set = on

    def _pre_step(self, mbs: Any, t: float) -> bool:
        """Called by Exudyn before each step with the step's END time ``t``."""
        if self._batch_torque is not None:
            half_step = 0.5 * self.parameters.integrator.step_size
            k = int(math.floor((t - half_step) / self.sample_time))
            k -= self._batch_start
            new_sample = k != self._batch_sample
            if new_sample:
                self._batch_sample = k
                self._record(k)
                # as at the start of each stepwise SolveSteps call: a fresh Jacobian per sample,
                # so that batch and stepwise iterate identically
                self.solver.conv.jacobianUpdateRequested = True
            if not (new_sample or self._dynamic_loads):
                return True  # the held torque is already set
            drive = float(self._batch_torque[min(max(k, 0), self._batch_torque.size - 1)])
            jump = new_sample
        else:
            drive = self.applied_torque
            jump = self._first_step
            self._first_step = False
        self._set_loads(self._motor_load(drive), jump=jump)
        return True

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Back to rest at t = 0 with the initial load position; counters cleared."""
        self.load_position = self.parameters.stage.payload_position
        self._start_step = 0
        self._build(initial=None)
        self.step_index = 0
        self.held_command = 0.0
        self.applied_torque = 0.0
        self.rejected_commands = 0
        self.failed_steps = 0
        self.state = RUNNING
        self.reason = ""
        self._drive = _Drive(self.parameters)
        self._rng = np.random.default_rng(self.parameters.drive.seed)
        self._dynamic_loads = bool(self.parameters.drive.ripple_amplitude
                                   or self.parameters.drive.has_friction)
        self._set_loads(0.0)
        self._snapshot()

    def _snapshot(self) -> None:
        sd = self.mbs.systemData
        self._q = np.array(sd.GetODE2Coordinates())
        self._v = np.array(sd.GetODE2Coordinates_t())
        self._a = np.array(sd.GetODE2Coordinates_tt())

    @property
    def time(self) -> float:
        """Simulated time of the current sample [s]."""
        return self.step_index * self.sample_time

    @property
    def coordinates(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Copies of the ODE2 coordinates, velocities and accelerations of the current sample."""
        return self._q.copy(), self._v.copy(), self._a.copy()

    def hub_angle(self) -> float:
        """Hub rotation of the current sample [rad]."""
        return float(self._q[self._i_hub])

    def tip_deflection(self) -> float:
        """Deflection of the arm tip normal to the hub's x axis, in the hub frame [m]."""
        i = self.mbs.GetNodeODE2Index(self._nodes[-1])
        x = self.parameters.stage.arm_length + self._q[i]
        y = self._q[i + 1]
        th = self._q[self._i_hub]
        return float(-math.sin(th) * x + math.cos(th) * y)

    # ------------------------------------------------------------------ sensors

    def _true_outputs(
        self, q: FloatArray, v: FloatArray, a: FloatArray
    ) -> tuple[float, float, float]:
        angle, rate = q[self._i_rotor], v[self._i_rotor]
        if self._i_stator is not None:
            angle -= q[self._i_stator]
            rate -= v[self._i_stator]
        e = self._sensor_ref + q[self._sensor_idx]
        slope = self._sensor_slope @ e
        acc = self._sensor_shape @ a[self._sensor_idx]
        normal_acc = (slope[0] * acc[1] - slope[1] * acc[0]) / math.hypot(slope[0], slope[1])
        return float(angle), float(rate), float(normal_acc)

    def _sensors(
        self, step: int, angle: float, rate: float, acc: float, effort: float
    ) -> PlantReading:
        d = self.parameters.drive
        if d.noisy:
            noise = self._rng.standard_normal(2)
            rate += d.velocity_noise_std * noise[0]
            acc += d.accel_noise_std * noise[1]
        angle += d.encoder_offset
        if d.encoder_bits:
            quantum = 2.0 * math.pi / (1 << d.encoder_bits)
            angle = math.floor(angle / quantum + 0.5) * quantum
        acc = d.accel_gain * acc + d.accel_bias
        if math.isfinite(d.accel_range):
            acc = min(max(acc, -d.accel_range), d.accel_range)
        return PlantReading(step=step, time=step * self.sample_time, position=angle,
                            velocity=rate, effort=effort, acceleration=acc)

    def measure(self) -> PlantReading:
        """The sensor readings of the current sample ``y[k]`` (drive/sensor realism applied)."""
        angle, rate, acc = self._true_outputs(self._q, self._v, self._a)
        return self._sensors(self.step_index, angle, rate, acc, self.applied_torque)

    # ------------------------------------------------------------------ commands

    def validate_command(self, command: float) -> str | None:
        """Reason why ``command`` [N m] would be rejected, or None if it is acceptable."""
        if isinstance(command, bool) or not isinstance(command, (int, float)) \
                or not math.isfinite(command):
            return f"torque command {command!r} is not a finite number"
        if abs(command) > self.command_limit:
            return f"torque command {command!r} N m exceeds the limit {self.command_limit!r} N m"
        return None

    def apply(self, command: float) -> bool:
        """Set the command for the current sample; a rejected one is counted and the last held."""
        if self.validate_command(command) is not None:
            self.rejected_commands += 1
            return False
        self.held_command = float(command)
        return True

    def advance(self) -> None:
        """Integrate over one sample with the held command (drive chain applied).

        After a Newton failure the plant stays stopped: zero torque, the readings of the last good
        sample, :meth:`status` says why; time and the step counter still advance.
        """
        if self.state == FAILED:
            self.applied_torque = 0.0
            self.step_index += 1
            return
        torque = self._drive.next_torque(self.held_command)
        self.applied_torque = torque
        if self._dynamic_loads:
            self._use_pre_step(True)
        else:
            self._use_pre_step(False)
            self._set_loads(torque, jump=True)
        self._first_step = True
        self._solve(self.step_index, self.step_index + 1)
        self.step_index += 1

    def _solve(self, first: int, last: int) -> bool:
        """Integrate from sample ``first`` to sample ``last``; False (and stopped) on failure.

        ``SolveSteps`` counts its steps from the solver's start time (``t = t_start + i h``), so
        both the start and the end time are moved: the settings' values and the solver's own.
        """
        ti, it = self.settings.timeIntegration, self.solver.it
        ti.startTime = it.startTime = first * self.sample_time
        ti.endTime = it.endTime = last * self.sample_time
        try:
            ok = bool(self.solver.SolveSteps(self.mbs, self.settings))
            reason = "" if ok else self.solver.GetErrorString() or "Newton did not converge"
        except (RuntimeError, ValueError) as err:  # Exudyn raises on some solver failures
            ok, reason = False, str(err)
        if ok:  # keep the new state only when it is finite (else the last good one stays)
            sd = self.mbs.systemData
            q = np.asarray(sd.GetODE2Coordinates())
            v = np.asarray(sd.GetODE2Coordinates_t())
            a = np.asarray(sd.GetODE2Coordinates_tt())
            if math.isfinite(float(q @ q + v @ v + a @ a)):
                self._q, self._v, self._a = q, v, a
            else:
                ok, reason = False, "the solution became NaN or infinite"
        if not ok:
            self._fail(f"Newton failure at t = {self.time:.6f} s: {reason.strip()}")
        return ok

    def _fail(self, reason: str) -> None:
        self.state = FAILED
        self.reason = reason
        self.failed_steps += 1
        self.applied_torque = 0.0
        self.held_command = 0.0
        self._set_loads(0.0)

    # ------------------------------------------------------------------ load position

    def check_load_position(self, position: float) -> float:
        """Validate a payload position [m] for :meth:`set_load_position`; nothing changes.

        Raises
        ------
        ConfigError
            If the position is not on the arm.
        SimulationError
            If the payload has a rotary inertia (it cannot be moved while running).
        """
        stage = self.parameters.stage
        value = float(position) if isinstance(position, (int, float)) else math.nan
        if not (0.0 <= value <= stage.arm_length):
            msg = (f"Bench-arm parameter 'payload_position' must lie on the arm, in [0, "
                   f"{stage.arm_length!r}] m, got {position!r}.")
            raise ConfigError(msg)
        if stage.payload_inertia > 0.0 and self.state != FAILED:
            msg = "Moving a payload with rotary inertia is not supported; set payload_inertia = 0."
            raise SimulationError(msg)
        return value

    def set_load_position(self, position: float) -> None:
        """Move the payload to ``position`` [m] between two samples.

        The arm's coordinates and velocities are kept (so the encoder signals do not jump); the
        payload then moves with the arm's velocity at its new place. The solver is set up again
        (a few ms). A prescribed motion of the payload is a matter of the caller.

        Raises
        ------
        ConfigError
            If the position is not on the arm (nothing changes).
        """
        value = self.check_load_position(position)
        if self.state == FAILED:
            self.load_position = value
            return
        self.load_position = value
        self._start_step = self.step_index
        self._build(initial=(self._q.copy(), self._v.copy()))
        self._set_loads(self.applied_torque, jump=True)
        self._snapshot()

    # ------------------------------------------------------------------ batch

    def simulate(self, commands: ArrayLike) -> FloatArray:
        """Offline run from the current state: one solver call over the whole command sequence.

        Equivalent to ``measure(); apply(u[k]); advance()`` for each k (same drive chain, same
        noise sequence) but the torque is fed from a buffer in Exudyn's pre-step function.

        Parameters
        ----------
        commands : array_like
            Torque commands [N m], shape (N,).

        Returns
        -------
        ndarray
            Readings ``y[k]`` before each command, shape (N, 4): motor angle [rad], motor
            velocity [rad/s], effort [N m], arm acceleration [m/s^2]. After a Newton failure the
            remaining rows hold the last good readings with zero effort.
        """
        u = np.asarray(commands, dtype=float)
        if u.ndim != 1:
            msg = f"commands expected shape (N,) but found {u.shape}."
            raise SimulationError(msg)
        torques = np.empty(u.size)
        for k, value in enumerate(u):
            if self.validate_command(float(value)) is None:
                self.held_command = float(value)
            else:
                self.rejected_commands += 1
            torques[k] = self._drive.next_torque(self.held_command)
        self._batch_true = np.full((u.size, 3), np.nan)
        self._batch_torque = torques
        start = self.step_index
        self._batch_start = start
        self._batch_sample = -1
        if self.state != FAILED and u.size:
            self._use_pre_step(True)
            self._solve(start, start + u.size)
        self._batch_torque = None
        out = np.empty((u.size, 4))
        last = None
        for k in range(u.size):
            row = self._batch_true[k]
            if np.all(np.isfinite(row)):
                last = row
            effort = torques[k - 1] if k else self.applied_torque
            if last is None or not np.all(np.isfinite(row)):
                current = np.array(self._true_outputs(self._q, self._v, self._a))
                row = last if last is not None else current
                effort = 0.0 if self.state == FAILED else effort
            r = self._sensors(start + k, float(row[0]), float(row[1]), float(row[2]), effort)
            out[k] = (r.position, r.velocity, r.effort, r.acceleration)
        self.step_index = start + u.size
        self.applied_torque = float(torques[-1]) if u.size and self.state != FAILED else 0.0
        return out

    def _record(self, k: int) -> None:
        """Store the true outputs of sample k (called at the first step of the sample)."""
        if 0 <= k < self._batch_true.shape[0]:
            sd = self.mbs.systemData
            self._batch_true[k] = self._true_outputs(
                np.asarray(sd.GetODE2Coordinates()), np.asarray(sd.GetODE2Coordinates_t()),
                np.asarray(sd.GetODE2Coordinates_tt()))

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """State, counters and solver statistics (JSON-serialisable)."""
        it = self.solver.it
        return {
            "backend": "multibody",
            "state": self.state,
            "reason": self.reason,
            "step": self.step_index,
            "time": self.time,
            "load_position": self.load_position,
            "rejected_commands": self.rejected_commands,
            "failed_steps": self.failed_steps,
            "elements": self.parameters.stage.elements,
            "steps_per_sample": self.steps_per_sample,
            "newton_steps": int(it.newtonStepsCount),
            "jacobian_updates": int(it.newtonJacobiCount),
            "exudyn_module": EXUDYN_MODULE,
        }
