"""The project's exceptions: one small hierarchy, each message naming the file, field or value."""


class LabError(Exception):
    """Base class of every error pneumatic-lab raises on purpose."""


class ParameterError(LabError, ValueError):
    """A parameter file or a parameter value is missing or out of range."""


class LogFormatError(LabError, ValueError):
    """A run file does not follow LOG_FORMAT.md; the message names the file and the column, key or row."""


class SimulationDiverged(LabError, RuntimeError):
    """A simulated run left the physical range (NaN, pressure, velocity); the message names time and state."""


class IdentificationError(LabError, ValueError):
    """Runs that cannot be identified (not a valve test, no usable samples); names the file."""
