"""`demospace explore`: start the latent explorer (thin: parse, call, print).

Registered by `demospace.cli` through `register(app)`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from demospace.cli_support import MODEL_HELP, DeviceOpt, LibraryOpt, user_errors, warn


def register(app: typer.Typer) -> None:
    """Add the `explore` command to `app`."""

    @app.command("explore")
    def explore(
        source: Annotated[str, typer.Argument(help=MODEL_HELP)],
        host: Annotated[str, typer.Option(help="Address to listen on (loopback unless --allow-remote).")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="Port (0 picks a free one).")] = 8765,
        allow_remote: Annotated[bool, typer.Option("--allow-remote", help="Allow a non-loopback --host (no "
                                                   "authentication: anyone who reaches it can use it).")] = False,
        library: LibraryOpt = None,
        export_dir: Annotated[Path, typer.Option(help="Where Export writes CSV and JSON files.")] = Path("exports"),
        duration: Annotated[float | None, typer.Option(help="Execution time (s) for speeds and exported times "
                                                       "(default: the validation's).")] = None,
        open_browser: Annotated[bool, typer.Option("--open", help="Open the page in a web browser.")] = False,
        device: DeviceOpt = "auto",
    ) -> None:
        """Browse the latent space with sliders or a gamepad; export validated motions."""
        from demospace.explore.server import serve

        def ready(server: object) -> None:
            url = server.url  # type: ignore[attr-defined]
            ex = server.explorer  # type: ignore[attr-defined]
            typer.echo(f"demospace explorer for {ex.source.model_id} ({ex.trained.family}, "
                       f"{ex.trained.latent_dim} latents; {ex.source.box_note})")
            typer.echo(f"  open {url}   (Ctrl-C stops; exports go to {Path(export_dir).resolve()})")
            for line in ex.warnings:
                warn(line)
            if open_browser:
                import webbrowser

                webbrowser.open(url)

        with user_errors():
            serve(source, host=host, port=port, allow_remote=allow_remote, library=library,
                  export_dir=export_dir, duration=duration, on_ready=ready, device=device)
        # Stopped by Ctrl-C: `serve` has joined every request thread, so every export is written and the
        # interpreter's teardown finds no thread still inside torch (server.ExplorerServer).
