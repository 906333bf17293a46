"""Error classes of flexarm_ros: one base class, one subclass per subpackage.

Messages are whole sentences that name the offending argument and show the value with ``!r``.
Nodes map these errors to ``SetParametersResult`` reasons and log lines, the CLI to ``ERROR: ...``
and a non-zero exit code.
"""

from __future__ import annotations


class FlexarmError(Exception):
    """Base class of every error raised by flexarm_ros."""


class ConfigError(FlexarmError, ValueError):
    """A configuration file or parameter set is malformed or out of range."""


class ModelError(FlexarmError, ValueError):
    """A model (beam, modal data, ROM) cannot be built from the given data."""


class PlantFileError(ModelError):
    """A plant or modal-data file is missing, malformed or inconsistent."""


class SimulationError(FlexarmError, ValueError):
    """A simulation cannot be set up or stepped with the given model or input."""


class ControlError(FlexarmError, ValueError):
    """A controller design, gain set or tuning problem is invalid."""


class IdentificationError(FlexarmError, ValueError):
    """Excitation design, FRF estimation or fitting received invalid data."""


class BagError(FlexarmError):
    """A bag cannot be written or read, or lacks what an analysis needs."""


class FrfFileError(IdentificationError):
    """An FRF file is missing, malformed or inconsistent."""
