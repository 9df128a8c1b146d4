"""The task layer's user-facing error."""

from __future__ import annotations

from typing import Any

from demospace.errors import DemospaceError


class TaskError(DemospaceError, ValueError):
    """A task cannot run as asked: a string pose off the plate, an unreadable image, no yarn in
    view, a model without a latent box, a missing optional dependency ..."""


def require_module(module: str, extra: str = "robot") -> Any:
    """Import an optional dependency of the task tools, or raise a TaskError saying how to install it.
    MuJoCo is imported with MUJOCO_GL=egl unless set: the tasks render offscreen (no display)."""
    import os
    from importlib import import_module

    if module == "mujoco":
        os.environ.setdefault("MUJOCO_GL", "egl")

    try:
        return import_module(module)
    except ImportError:
        raise TaskError(f"the task tools need the Python package `{module}`, which is not installed: "
                        f"pip install 'demospace[{extra}]'.") from None
