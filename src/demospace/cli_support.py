"""Shared by the CLI and the command modules that extend it: user errors as one line."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer

from demospace.errors import DemospaceError


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Print user errors as one readable line (no traceback) and exit with code 2."""
    try:
        yield
    except DemospaceError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    except OSError as exc:  # unwritable output path, a file where a folder should be, ...
        where = f" ({exc.filename})" if exc.filename else ""
        typer.secho(f"error: {exc.strerror or exc}{where}. Check the path and its permissions.",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
