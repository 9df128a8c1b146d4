"""Shared by the CLI and the command modules that extend it: user errors as one line,
warnings as one line, comma-separated numbers, JSON output."""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from demospace.errors import DemospaceError

#: the --library option of every command that takes a model (a folder, an entry folder or an entry name)
LibraryOpt = Annotated[Path | None, typer.Option("--library", help="Library folder for entry names (default "
                                                 "$DEMOSPACE_LIBRARY or ~/.demospace/library).")]
#: the --device option of the commands that run a model (resolved by `demospace.device.resolve_device`)
DeviceOpt = Annotated[str, typer.Option("--device", help="Where the model runs: auto (CUDA when available, else "
                                        "CPU), cpu, cuda, cuda:N or mps.")]
#: help of a model argument resolved by `demospace.library.source.open_source`
MODEL_HELP = "Model folder, library entry folder, or library entry name (see --library)."


@contextlib.contextmanager
def user_errors(interrupted: str | None = None) -> Iterator[None]:
    """Print user errors (and OS errors such as an unwritable path) as one readable line, no
    traceback, and exit with code 2. With `interrupted`, Ctrl-C prints that text and exits 130."""
    try:
        yield
    except DemospaceError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    except OSError as exc:  # unwritable output path, a file where a folder should be, a port in use, ...
        hint = f" ({exc.filename}). Check the path and its permissions." if exc.filename else "."
        typer.secho(f"error: {exc.strerror or exc}{hint}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        if interrupted is None:
            raise
        typer.secho(interrupted, fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(130) from None


def warn(message: str) -> None:
    """One yellow ``warning: ...`` line on stderr (e.g. training data that cannot be found)."""
    typer.secho(f"warning: {message}", fg=typer.colors.YELLOW, err=True)


def parse_floats(text: str, flag: str, n: int | None = None, *, why: str = "",
                 example: str | None = None) -> list[float]:
    """The finite numbers in `text` (separated by commas and/or spaces), `n` of them when `n` is given.

    Anything else is a one-line `DemospaceError` naming `flag` (e.g. ``--z``); `why` says where
    the count comes from (e.g. "this model has 2 latent dimensions") and `example` is a valid
    value to show (default: n zeros)."""
    example = example or (",".join(["0"] * n) if n else "0,0.5,-1")
    how = f"write {n} comma-separated numbers" if n else "write comma-separated numbers"
    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise DemospaceError(f"{flag} {text!r}: not a list of numbers; {how}, e.g. {flag} {example}.") from None
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise DemospaceError(f"{flag} {text!r}: {bad[0]} is not a finite number; {how} (no nan or inf), "
                             f"e.g. {flag} {example}.")
    if n is not None and len(vals) != n:
        because = f" ({why})" if why else ""
        raise DemospaceError(f"{flag} needs {n} numbers{because}; got {len(vals)} in {text!r}: {how}, "
                             f"e.g. {flag} {example}.")
    return vals


def parse_latent(text: str, dim: int, flag: str = "--z") -> list[float]:
    """A latent of `dim` numbers from `flag` (see `parse_floats`)."""
    return parse_floats(text, flag, dim, why=f"this model has {dim} latent dimensions")


def _jsonable(obj: Any) -> Any:
    return obj.tolist() if hasattr(obj, "tolist") else str(obj)  # numpy/torch arrays and scalars, paths


def echo_json(obj: Any) -> None:
    """Print `obj` as indented JSON (arrays as lists, anything else unknown as its string)."""
    typer.echo(json.dumps(obj, indent=2, default=_jsonable))
