"""ROM family over the load-mass position (sec. 3.6, eq. 46) and interpolation between members.

The paper grids the load-mass position at 180, 185, 190, 195, 200 mm and builds one ROM per
point. :func:`build_family` does the same from the analytical model (or from any modal data per
position), with **one mode set for all members**: the balanced-truncation scores of every grid
point are summed and the best ``n_modes`` flexible modes (by their order in frequency) are kept
everywhere, so that the members are comparable and can be interpolated.

:meth:`RomFamily.at` gives a ROM at any position inside the grid by interpolating the modal data
mode by mode (natural frequency, actuator and sensor mode-shape values; mode shapes are made sign
consistent first) with a shape-preserving cubic (PCHIP) over position. Damping and the actuator
are shared by the family.

:func:`state_transfer` maps the state of one member onto another so that a simulator can change
the load position without a jump in the physical state: each mode keeps its contribution to the
motor angle and velocity (``eta_new = eta_old * phi_a_old / phi_a_new``), so the encoder signals
are continuous; the actuator states are carried over unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.interpolate
from numpy.typing import NDArray

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.modal import MOTOR_ANGLE, ModalData
from flexarm_ros.model.rom import ActuatorModel, Rom, build_rom, select_modes_balanced

__all__ = [
    "DEFAULT_POSITIONS",
    "RomFamily",
    "analytical_modal_data",
    "build_family",
    "state_transfer",
]

#: The paper's load-mass grid (eq. 46) [m].
DEFAULT_POSITIONS = (0.180, 0.185, 0.190, 0.195, 0.200)


def analytical_modal_data(
    params: ArmParameters, position: float, *, formulation: str = "consistent"
) -> ModalData:
    """Modal data of the analytical beam model with the payload at ``position`` [m]."""
    from flexarm_ros.model.beam import assemble_beam, beam_modal_data

    model = assemble_beam(params.replace(payload_position=float(position)), formulation=formulation)
    return beam_modal_data(model).normalised_signs()


@dataclass(frozen=True)
class RomFamily:
    """ROMs at a grid of load positions sharing one mode set, damping and actuator.

    Attributes
    ----------
    positions : tuple of float
        Grid of load-mass positions [m], ascending.
    modal : tuple of ModalData
        Modal data of the kept modes at each grid position (sign-consistent).
    damping : ndarray
        Modal damping ratio of each kept mode.
    actuator : ActuatorModel
        Current-loop model shared by all members.
    kept : tuple of int
        Indices of the kept modes in the full modal data (by frequency order).
    """

    positions: tuple[float, ...]
    modal: tuple[ModalData, ...]
    damping: NDArray[np.float64]
    actuator: ActuatorModel
    kept: tuple[int, ...]

    @property
    def range(self) -> tuple[float, float]:
        """Smallest and largest load position of the grid [m]."""
        return self.positions[0], self.positions[-1]

    def check_position(self, position: float) -> float:
        """Return ``position`` as float; raise :class:`ModelError` if outside the grid range."""
        lo, hi = self.range
        if not (isinstance(position, (int, float)) and math.isfinite(position)):
            msg = f"Load position must be a finite number of metres, got {position!r}."
            raise ModelError(msg)
        tol = 1e-12
        if not (lo - tol <= position <= hi + tol):
            msg = (
                f"Load position {position!r} m is outside the family's range [{lo!r}, {hi!r}] m; "
                "the model is not extrapolated."
            )
            raise ModelError(msg)
        return float(min(max(position, lo), hi))

    def modal_at(self, position: float) -> ModalData:
        """Modal data at ``position`` [m], interpolated (PCHIP) between grid points."""
        position = self.check_position(position)
        for p, md in zip(self.positions, self.modal):
            if abs(p - position) <= 1e-12:
                return md
        x = np.asarray(self.positions)
        omega = np.array([md.omega for md in self.modal])
        actuator = np.array([md.actuator for md in self.modal])
        sensors = np.array([md.sensors for md in self.modal])

        def interp(values: NDArray[np.float64]) -> NDArray[np.float64]:
            if len(x) == 1:
                return values[0]
            return scipy.interpolate.PchipInterpolator(x, values, axis=0)(position)

        ref = self.modal[0]
        meta = dict(ref.metadata)
        meta.update({"load_position": position, "interpolated": True})
        omega_i = interp(omega)
        omega_i[ref.rigid_body_modes()] = 0.0
        return ModalData(
            np.maximum(omega_i, 0.0),
            interp(actuator),
            interp(sensors),
            ref.sensor_names,
            ref.sensor_units,
            meta,
        )

    def at(self, position: float) -> Rom:
        """The ROM at load position ``position`` [m] (grid member or interpolated)."""
        modal = self.modal_at(position)
        rom = build_rom(
            modal,
            damping=self.damping,
            actuator=self.actuator,
            kept=tuple(range(modal.n_modes)),
        )
        rom.plant.metadata["load_position"] = float(self.check_position(position))
        return rom

    def members(self) -> list[Rom]:
        """The ROMs at the grid positions."""
        return [self.at(p) for p in self.positions]


def build_family(
    params: ArmParameters,
    positions: Sequence[float] = DEFAULT_POSITIONS,
    *,
    n_modes: int | None = 11,
    cutoff: float = math.inf,
    damping: float = 0.01,
    actuator: ActuatorModel | None = None,
    modal_data: Sequence[ModalData] | None = None,
    formulation: str = "consistent",
) -> RomFamily:
    """Build a ROM family over the load positions (eq. 46).

    Parameters
    ----------
    params : ArmParameters
        Arm parameters; ``payload_position`` is replaced by each grid position.
    positions : sequence of float
        Load-mass positions [m], strictly ascending.
    n_modes : int or None
        Flexible modes kept in every member (balanced selection, scores summed over the grid);
        all modes below ``cutoff`` when None.
    cutoff : float
        Modal truncation frequency [rad/s].
    damping : float
        Modal damping ratio of the flexible modes.
    actuator : ActuatorModel, optional
        Current-loop model (default :class:`ActuatorModel`).
    modal_data : sequence of ModalData, optional
        Modal data per position from another source (e.g. an FEA); the analytical model is used
        when omitted.
    """
    pos = tuple(float(p) for p in positions)
    if not pos or any(b <= a for a, b in zip(pos, pos[1:])):
        msg = f"Load positions must be a non-empty, strictly ascending sequence, got {pos!r}."
        raise ModelError(msg)
    if modal_data is None:
        modal_data = [analytical_modal_data(params, p, formulation=formulation) for p in pos]
    else:
        modal_data = [md.normalised_signs() for md in modal_data]
        if len(modal_data) != len(pos):
            msg = f"Got {len(modal_data)} modal data sets for {len(pos)} positions."
            raise ModelError(msg)
    counts = {md.n_modes for md in modal_data}
    if len(counts) != 1:
        msg = f"Modal data of the family members hold different mode counts {sorted(counts)!r}."
        raise ModelError(msg)
    ref = modal_data[0]
    rigid = set(ref.rigid_body_modes().tolist())
    flexible_below = [
        i for i in range(ref.n_modes) if i not in rigid and ref.omega[i] <= cutoff
    ]
    count = len(flexible_below) if n_modes is None else n_modes
    total = None
    candidates: tuple[int, ...] = ()
    for md in modal_data:
        sel = select_modes_balanced(md, count, damping=damping, cutoff=cutoff)
        if total is None:
            total = np.zeros(len(sel.candidates))
            candidates = sel.candidates
        if sel.candidates != candidates:
            raise ModelError(
                "The members' candidate modes differ below the cutoff; choose a cutoff away "
                "from a natural frequency."
            )
        total += sel.score
    assert total is not None
    best = np.sort(np.argsort(-total, kind="stable")[:count])
    kept = tuple(sorted(list(rigid) + [candidates[i] for i in best]))
    subsets = tuple(md.subset(kept) for md in modal_data)
    for p, md in zip(pos, subsets):
        md.metadata["load_position"] = p
    zeta = np.full(len(kept), float(damping))
    zeta[[kept.index(i) for i in rigid]] = 0.0
    return RomFamily(
        positions=pos,
        modal=subsets,
        damping=zeta,
        actuator=actuator or ActuatorModel(),
        kept=kept,
    )


def state_transfer(source: Rom, target: Rom) -> NDArray[np.float64]:
    """Matrix ``T`` mapping a state of ``source`` onto ``target`` (``x_target = T x_source``).

    Both ROMs must share the state layout (same mode count and actuator). Each mode keeps its
    contribution to the motor angle and velocity, so those outputs do not jump.
    """
    ps, pt = source.plant, target.plant
    if ps.state_names != pt.state_names:
        msg = "State transfer needs ROMs with the same state layout (same modes and actuator)."
        raise ModelError(msg)
    na = 0 if source.actuator.ideal else 2
    phi_s = source.modal.sensor(MOTOR_ANGLE)
    phi_t = target.modal.sensor(MOTOR_ANGLE)
    scale = np.ones(ps.n_states)
    for i in range(source.modal.n_modes):
        if abs(phi_t[i]) > 1e-300:
            ratio = phi_s[i] / phi_t[i]
        else:
            ratio = 1.0
        scale[na + 2 * i] = ratio
        scale[na + 2 * i + 1] = ratio
    return np.diag(scale)
