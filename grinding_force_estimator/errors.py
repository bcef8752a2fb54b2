"""The package's exception types.

Every error the package raises on purpose is a :class:`GfeError`; messages name the bad value.
Input-validation errors also derive from :class:`ValueError` so that generic callers can catch
them the usual way.
"""


class GfeError(Exception):
    """Base class of every error raised on purpose by grinding_force_estimator."""


class ConfigError(GfeError, ValueError):
    """A configuration value (feature, model, controller, simulator, node) is invalid."""


class InputError(GfeError, ValueError):
    """Signal input is unusable: wrong shape, non-finite samples, wrong sample rate."""


class ModelFileError(GfeError):
    """A model file is missing, corrupt, from a future format or does not fit its config."""


class BagError(GfeError):
    """A rosbag2 recording is missing, corrupt, empty or lacks a required topic/type."""


class SimulationError(GfeError):
    """The simulator became unstable or was driven outside its valid range."""
