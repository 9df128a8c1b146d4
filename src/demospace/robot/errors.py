"""The robot pipeline's user-facing error."""

from __future__ import annotations

from typing import Any

from demospace.errors import DemospaceError


class RobotError(DemospaceError, ValueError):
    """A robot model, target path, plan or limit cannot be used (unreachable pose,
    infeasible limits, malformed plan file, missing optional dependency ...)."""


def require_module(module: str) -> Any:
    """Import an optional dependency of the robot tools, or raise a RobotError saying how to install it."""
    from importlib import import_module

    try:
        return import_module(module)
    except ImportError:
        raise RobotError(f"the robot tools need the Python package `{module}`, which is not installed: "
                         f"pip install 'demospace[robot]'.") from None
