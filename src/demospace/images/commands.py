"""`demospace jacobian` and `demospace image-bases`, added to the CLI by `register(app)`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from demospace.cli_support import user_errors
from demospace.errors import DataError


def read_image(spec: str, channels: int, size: int) -> np.ndarray:
    """An image (C, H, W) float32 in [0, 1] from a PNG/JPEG/.npy file or `three_dots:x0,y0,x1,y1,x2,y2`."""
    if spec.startswith("three_dots:"):
        from demospace.images.three_dots import render

        try:
            factors = [int(v) for v in spec.split(":", 1)[1].split(",")]
        except ValueError:
            raise DataError(f"{spec!r}: give six integers 0..63, e.g. three_dots:10,20,30,40,50,60.") from None
        img = render(np.asarray(factors))[0]
    else:
        path = Path(spec)
        if not path.is_file():
            raise DataError(f"{path}: image not found (give a PNG/JPEG/.npy file or three_dots:x0,y0,...,y2).")
        if path.suffix.lower() == ".npy":
            try:
                arr = np.load(path, allow_pickle=False).astype(np.float32)
            except ValueError as exc:
                raise DataError(f"{path}: not a numeric .npy array ({exc}).") from None
            if arr.ndim == 3 and arr.shape[-1] in (1, 3) and arr.shape[0] not in (1, 3):
                arr = arr.transpose(2, 0, 1)
            img = arr[None] if arr.ndim == 2 else arr
            if img.max(initial=0) > 1.0:
                img = img / 255.0
        else:
            from PIL import Image, UnidentifiedImageError

            try:
                with Image.open(path) as im:
                    pic = np.asarray(im.convert("L" if channels == 1 else "RGB"), dtype=np.float32) / 255.0
            except UnidentifiedImageError:
                raise DataError(f"{path}: not an image file PIL can read (use PNG, JPEG or .npy).") from None
            img = pic[None] if pic.ndim == 2 else pic.transpose(2, 0, 1)
    if img.ndim != 3 or img.shape != (channels, size, size):
        raise DataError(f"{spec}: image is {tuple(img.shape)} (C, H, W); this model takes ({channels}, {size}, "
                        f"{size}).")
    if not np.isfinite(img).all():
        raise DataError(f"{spec}: image contains NaN or inf.")
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def jacobian(
    model: Annotated[Path, typer.Argument(help="Image model folder (family image_vae).")],
    image: Annotated[str, typer.Argument(help="PNG/JPEG/.npy image, or three_dots:x0,y0,x1,y1,x2,y2.")],
    out: Annotated[Path, typer.Option(help="PNG of the Jacobian columns (Fig. 4.3).")] = Path("jacobian.png"),
    columns: Annotated[int | None, typer.Option(help="Show the N columns of largest L2 norm (default all).")] = None,
    traversals: Annotated[Path | None, typer.Option(help="Also write latent traversals to this PNG.")] = None,
    span: Annotated[float, typer.Option(help="Traversal half-width in latent units.")] = 2.0,
) -> None:
    """Generator-Jacobian columns of MODEL at the embedding of IMAGE, sorted by L2 norm."""
    with user_errors():
        from demospace.images.training import load_image_model
        from demospace.viz.jacobian import plot_jacobian_columns, plot_traversals

        m = load_image_model(model)
        c = m.config
        if columns is not None and columns < 1:
            raise DataError(f"--columns {columns}: give a number >= 1.")
        img = read_image(image, c.image_channels, c.image_size)
        path, norms = plot_jacobian_columns(m, img, out, columns, title=f"{model.name}: Jacobian columns")
        typer.echo(f"Jacobian columns: {path}")
        typer.echo("L2 norms (largest first): " + ", ".join(f"{v:.3g}" for v in norms))
        if traversals is not None:
            typer.echo(f"latent traversals: {plot_traversals(m, img, traversals, span)}")


def image_bases(
    models: Annotated[list[str] | None, typer.Option("--model", help="NAME=FOLDER of a 16x16 patch model; "
                                                                      "repeatable.")] = None,
    out: Annotated[Path, typer.Option(help="PNG (Fig. 4.1).")] = Path("bases.png"),
    n_patches: Annotated[int, typer.Option(help="Natural patches to fit PCA / FastICA on.")] = 20_000,
    n_ica: Annotated[int, typer.Option(help="FastICA components (20 are shown).")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the patches and of FastICA.")] = 0,
) -> None:
    """PCA and FastICA bases of natural patches beside the Jacobian columns of patch models (Fig. 4.1)."""
    with user_errors():
        from demospace.images.patches import natural_patches
        from demospace.images.training import load_image_model
        from demospace.viz.jacobian import jacobian_columns, linear_bases, plot_bases

        loaded = {}
        for spec in models or []:  # every model is checked before the (slow) bases are fitted
            if "=" not in spec:
                raise DataError(f"--model {spec!r}: write it as NAME=FOLDER, e.g. --model JL1-VAE=runs/jl1.")
            name, folder = spec.split("=", 1)
            loaded[name] = load_image_model(folder)
            if loaded[name].config.image_size != 16:
                raise DataError(f"{folder}: a {loaded[name].config.image_size}-pixel model; the bases are of "
                                "16x16 patches.")
        from demospace.cli import working

        with working(f"cutting {n_patches:,} natural 16x16 patches"):
            patches = natural_patches(n_patches, seed)
        with working(f"fitting PCA and FastICA ({n_ica} components)"):
            panels = linear_bases(patches, n_ica=n_ica, seed=seed)
        for name, m in loaded.items():
            _, cols, norms = jacobian_columns(m, patches[0])
            panels[name] = cols[np.argsort(-norms)]
        typer.echo(f"bases: {plot_bases(panels, out)}")


def register(app: typer.Typer) -> None:
    """Add the `jacobian` and `image-bases` commands to `app`."""
    app.command("jacobian")(jacobian)
    app.command("image-bases")(image_bases)
