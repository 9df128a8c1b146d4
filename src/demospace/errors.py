"""User-facing errors.

Every error a user can cause (bad file, bad config, bad argument) is raised as a
:class:`DemospaceError` whose message says what is wrong, where, and how to fix it.
The CLI prints these messages without a traceback.
"""

from __future__ import annotations


class DemospaceError(Exception):
    """Base class for errors caused by user input; the message is meant to be read."""


class DataError(DemospaceError, ValueError):
    """A dataset or recording cannot be used (missing, malformed, non-finite ...)."""


class ConfigError(DemospaceError, ValueError):
    """A configuration has an unknown key or a value out of range."""


class CheckpointError(DemospaceError):
    """A model folder is missing, truncated or not written by demospace."""


class TrainingError(DemospaceError):
    """Training stopped because the loss became NaN or infinite."""


class CapabilityError(DemospaceError, ValueError):
    """A model was asked for something its family cannot do (e.g. gradients of a numpy decoder)."""
