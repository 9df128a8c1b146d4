"""Errors of the latent explorer."""

from __future__ import annotations

from demospace.errors import DemospaceError


class ExplorerError(DemospaceError):
    """The explorer cannot start (bad address, port in use, missing page assets ...)."""


class RequestError(DemospaceError):
    """A request to the explorer's server is malformed; `status` is the HTTP status to answer."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
