"""Errors of the model library, its safety checks and ONNX export (all `DemospaceError`s)."""

from __future__ import annotations

from demospace.errors import DemospaceError


class LibraryError(DemospaceError):
    """A library entry is missing, its name is taken or invalid, or its files are damaged."""


class LimitsError(LibraryError, ValueError):
    """Safety limits are malformed or do not fit the model's channels."""


class SafetyError(LibraryError):
    """A latent lies outside the validated box, or its trajectory breaks a safety limit."""


class ExportError(LibraryError):
    """A model cannot be exported (e.g. its decoder is not written in torch)."""
