"""The project's error types.

Every error a user can cause (bad config value, missing or corrupt artifact, bad data, a model
that cannot be controlled) is raised as a :class:`PipelineError` whose message is one line that
names the offending key, file, flight or mode. Stage entry points print that line and exit
non-zero; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class PipelineError(Exception):
    """Base class: a user-facing failure with a one-line message."""


class ConfigError(PipelineError, ValueError):
    """A configuration value is invalid.

    Parameters
    ----------
    key
        Dotted config key as the user writes it on the command line (``simulate.dt``).
    message
        What is wrong, e.g. ``"must be > 0, got -0.01"``.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")

    def prefixed(self, prefix: str) -> "ConfigError":
        """The same error with ``prefix.`` in front of the key (``dt`` -> ``simulate.dt``)."""
        return ConfigError(f"{prefix}.{self.key}" if prefix else self.key, self.message)


class ArtifactError(PipelineError):
    """An artifact is missing, unreadable, corrupt or of the wrong shape."""

    def __init__(self, path: object, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


class DataError(PipelineError, ValueError):
    """Numerical data is unusable (NaN/inf, too few snapshots, rank deficient)."""


class SimulationDiverged(PipelineError):
    """A simulated flight produced a non-finite or runaway state."""


class ModelError(PipelineError):
    """An identified model cannot be used (unstabilisable, undetectable, singular)."""


class ResourceError(PipelineError):
    """A config would need more memory (or another resource) than its budget allows."""
