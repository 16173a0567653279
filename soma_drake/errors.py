"""The exception types of soma_drake: one place, one base class.

Every error names the input that is wrong and what is wrong with it, so that a CLI
can print `str(error)` as its one-line message.
"""


class SomaError(Exception):
    """Base class of every error soma_drake raises on bad input or an impossible task."""


class PieceError(SomaError, ValueError):
    """A piece or piece set is malformed (empty, duplicate cells, not connected, ...)."""


class ShapeError(SomaError, ValueError):
    """A target shape is malformed or does not match its piece set."""


class LayoutError(SomaError, ValueError):
    """A table layout of loose blocks is malformed or infeasible."""


class PlanningError(SomaError):
    """No plan exists; the message says which planning stage failed and why."""


class ConfigError(SomaError, ValueError):
    """A configuration (scenario YAML, station config, gripper config) is invalid."""


class PerceptionError(SomaError):
    """Perception could not produce a trustworthy estimate from its inputs."""


class DriverError(SomaError):
    """A hardware driver could not reach or command its device."""
