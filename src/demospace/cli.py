"""The `demospace` command line: thin wrappers that parse, call the API and print."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from demospace.cli_support import MODEL_HELP, DeviceOpt, LibraryOpt, echo_json, parse_latent, user_errors, warn
from demospace.errors import DemospaceError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Learn latent spaces of demonstrated trajectories and sample new ones.")

#: `--json` of every command: print the result as JSON on stdout (and nothing else there)
JsonFlag = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout instead of the table "
                                                       "(--out FILE.json writes it to a file).")]
#: the FILE of the deprecated `--json FILE` form, kept as a hidden trailing argument
LegacyJsonPath = Annotated[Path | None, typer.Argument(hidden=True, metavar="", show_default=False)]


def _tidy_help() -> None:
    """--help without noise: boolean flags show no `<bool>` value placeholder (they take no value),
    and hidden arguments (the deprecated `--json FILE`) stay out of the usage line."""
    from typer.core import TyperArgument, TyperOption

    original = getattr(TyperOption, "display_type_rich", None)
    usage_of = getattr(TyperArgument, "get_usage_pieces", None)
    if original is None or usage_of is None or getattr(original, "flag_aware", False):
        return  # another typer: its help stays as it is rather than the CLI failing to start

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        return None if self.is_flag or self.count else original(self, ctx)

    usage = usage_of

    def get_usage_pieces(self: TyperArgument, ctx: Any) -> list[str]:
        return [] if self.hidden else usage(self, ctx)

    display_type_rich.flag_aware = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]
    TyperArgument.get_usage_pieces = get_usage_pieces  # type: ignore[method-assign]


_tidy_help()


def _version(value: bool) -> None:
    if value:
        from demospace import __version__

        typer.echo(f"demospace {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", is_eager=True, callback=_version,
                                                help="Print the version and exit.")] = False) -> None:
    pass


def deprecated_alias(old: str, new: str, old_value: Any, new_value: Any) -> Any:
    """The value of option `new`, given either as `new` or as its deprecated alias `old`
    (which prints a one-line deprecation warning)."""
    if old_value is None:
        return new_value
    if new_value is not None:
        raise DemospaceError(f"{old} is the old name of {new}; give only {new}.")
    warn(f"{old} is deprecated here; use {new} (the old name goes in a future release).")
    return old_value


@contextlib.contextmanager
def working(what: str, every: float = 10.0) -> Iterator[None]:
    """Feedback for a long silent step, on stderr (stdout stays the result): "what ..." now, "still
    what (20 s)" every `every` seconds, one line each (no redraws in logs), and "what: done in 13.2 s"."""
    import threading
    import time

    start = time.perf_counter()
    typer.echo(f"{what} ...", err=True)
    stop = threading.Event()

    def tick() -> None:
        while not stop.wait(every):
            typer.echo(f"  still {what} ({time.perf_counter() - start:.0f} s)", err=True)

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
    typer.echo(f"{what}: done in {time.perf_counter() - start:.1f} s", err=True)


def emit_result(facts: dict[str, Any], *, as_json: bool, out: Path | None, legacy: Path | None,
                human: Callable[[], None]) -> None:
    """One way out for a command's result: `--json` prints `facts` as JSON on stdout (nothing else),
    `--out FILE.json` writes them, otherwise `human()` prints the table. `legacy` is the FILE of the
    deprecated `--json FILE` form: it writes FILE and prints the table, with a deprecation warning."""
    if legacy is not None:
        if not as_json:
            raise DemospaceError(f"unexpected argument {str(legacy)!r}.")
        warn("`--json FILE` is deprecated: --json prints JSON, --out FILE.json writes it.")
        as_json, out = False, legacy
    if out is not None:
        if out.suffix.lower() != ".json":
            raise DemospaceError(f"--out {out}: the result is JSON; give a .json file.")
        from demospace.io_atomic import atomic_write_json

        atomic_write_json(out, json.loads(json.dumps(facts, default=str)))
    if as_json:
        echo_json(facts)
        return
    human()
    if out is not None:
        typer.echo(f"wrote {out}")


@app.command()
def train(
    config: Annotated[Path, typer.Argument(help="YAML/JSON run config (data, model, train, out).")],
    out: Annotated[Path | None, typer.Option(help="Model folder (overrides `out`).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from the folder's last checkpoint.")] = False,
    new_run: Annotated[bool, typer.Option("--new-run", help="Train from scratch in a folder that already holds a "
                                                            "model, replacing it.")] = False,
    steps: Annotated[int | None, typer.Option(help="Override train.steps.")] = None,
    epochs: Annotated[int | None, typer.Option(help="Override train.epochs.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override train.seed.")] = None,
    minutes: Annotated[float | None, typer.Option(help="Override train.max_minutes: stop and checkpoint after "
                                                       "this much wall time (--resume continues).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override any key: --set model.beta=0.1")] = None,
    device: Annotated[str | None, typer.Option("--device", help="Override train.device: auto (CUDA when available, "
                                                                "else CPU), cpu, cuda, cuda:N or mps.")] = None,
    print_config: Annotated[bool, typer.Option("--print-config", help="Print the resolved config (the file, then "
                                                                      "the flags and --set, then every default) "
                                                                      "as YAML and exit without training.")]
    = False,
) -> None:
    """Train a model from a config file; writes a model folder."""
    from demospace.api import train as api_train
    from demospace.model_report import model_warnings

    overrides = list(set_ or [])
    for key, val in (("train.steps", steps), ("train.epochs", epochs), ("train.seed", seed),
                     ("train.max_minutes", minutes), ("train.device", device)):
        if val is not None:
            overrides.append(f"{key}={val}")
    with user_errors():
        if print_config:
            import yaml

            resolved = _resolved_config(config, overrides, out)
            typer.echo(yaml.safe_dump(resolved, sort_keys=False).rstrip())
            typer.echo(f"# model sizes the data fixes ({', '.join(DATA_SIZED)}) are filled in when training")
            if resolved["train"]["recipe"] != "dissertation":
                typer.echo(f"# read back as a config file, train.recipe {resolved['train']['recipe']} would write its "
                           "own keys over these; to reuse this output, set train.recipe: dissertation")
            return
        folder = api_train(config, resume=resume, out=out, overrides=tuple(overrides), fresh=new_run)
        from demospace.training.checkpoint import read_metrics

        metrics = read_metrics(folder) or {}
        typer.echo(f"model folder: {folder}")
        _print_scores(_in_mm(metrics, folder))
        for line in model_warnings(metrics):
            warn(line)


#: model keys the training data fixes (`DataAdapter.model_params`): --print-config leaves them out
DATA_SIZED = ("n_steps", "n_channels", "image_size", "image_channels")


def _resolved_config(config: Path, overrides: list[str], out: Path | None) -> dict[str, Any]:
    """The run config `train` would use: the file, the overrides, then every default (JSON-ready)."""
    from demospace.config import from_mapping, to_dict
    from demospace.models import model_class
    from demospace.training.run_config import load_run_config

    run = load_run_config(config, overrides)
    family = run.model["family"]
    params = {k: v for k, v in run.model.items() if k != "family"}
    full = to_dict(from_mapping(model_class(family).config_class, params, "model"))
    model = {"family": family, **{k: v for k, v in full.items() if k in params or k not in DATA_SIZED}}
    resolved = {"data": to_dict(run.data), "model": model, "train": to_dict(run.train), "out": str(out or run.out)}
    return dict(json.loads(json.dumps(resolved, default=str)))


def _print_scores(metrics: dict[str, Any]) -> None:
    """The scores table of `metrics` (read by `demospace.training.checkpoint.read_metrics`: numbers only)."""
    rows = metrics.get("splits") or {}

    def f(r: dict[str, Any], k: str, w: int, digits: int = 4) -> str:
        return f"{r[k]:>{w}.{digits}f}" if k in r else f"{'n/a':>{w}}"

    if metrics.get("kind") == "image":
        typer.echo(f"{'split':<8}{'n':>6}{'recon nats':>12}{'MSE/pixel':>11}{'KL nats':>10}")
        for name, r in rows.items():
            typer.echo(f"{name:<8}{r.get('n', 'n/a')!s:>6}{f(r, 'recon', 12, 2)}{f(r, 'mse_per_pixel', 11, 5)}"
                       f"{f(r, 'kl_nats', 10, 3)}")
        typer.echo("(recon: Bernoulli NLL per image of the encoder-mean reconstruction)")
        return
    warped = any("armse_warped" in r for r in rows.values())
    per_unit = metrics.get("mm_per_unit")
    mm = isinstance(per_unit, int | float) and any("armse_mm" in r for r in rows.values())
    head = f"{'split':<8}{'n':>6}{'A-RMSE':>10}{'RMSE':>10}{'rate bits':>11}{'KL nats':>10}{'log2 KL':>9}"
    typer.echo(head + (f"{'A-RMSE warped':>15}" if warped else "") + (f"{'A-RMSE mm':>11}" if mm else ""))
    for name, r in rows.items():
        typer.echo(f"{name:<8}{r.get('n', 'n/a')!s:>6}{f(r, 'armse', 10)}{f(r, 'rmse', 10)}{f(r, 'rate_bits', 11)}"
                   f"{f(r, 'kl_nats', 10)}{f(r, 'log2_kl_nats', 9)}" + (f(r, 'armse_warped', 15) if warped else "")
                   + (f(r, 'armse_mm', 11, 2) if mm else ""))
    typer.echo("(A-RMSE/RMSE in the model's normalised units; A-RMSE scores the canonical reconstruction, "
               "'warped' the one under the model's own timing; rate in true bits = KL/ln 2; log2 KL is what "
               "the dissertation's Table 3.1 'Rate' column shows)")
    if mm:
        typer.echo(f"(A-RMSE mm: the same A-RMSE in millimetres, {per_unit:.4g} mm per normalised "
                   "unit: positions in metres, an orientation error as the displacement at the normaliser's "
                   "length_scale lever arm)")


def _in_mm(metrics: dict[str, Any], folder: Path) -> dict[str, Any]:
    """`metrics` with the distances also in mm, when the folder's normaliser knows the position scale."""
    from demospace.data import Normalizer
    from demospace.evaluation import with_millimetres
    from demospace.training import checkpoint as ckpt

    if metrics.get("kind") == "image" or not (folder / ckpt.NORMALIZER).is_file():
        return metrics
    return with_millimetres(metrics, Normalizer.load(folder / ckpt.NORMALIZER))


@app.command()
def evaluate(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    data: Annotated[str, typer.Argument(help="Data file, folder or lasa:<Shape>.")],
    key: Annotated[str | None, typer.Option(help="Array key for .npz files (e.g. test).")] = None,
    format: Annotated[str | None, typer.Option(help="Loader name when not auto-detected.")] = None,  # noqa: A002
    units: Annotated[str, typer.Option(help="auto | physical | normalized (already in the model's units).")] = "auto",
    step_pattern: Annotated[str, typer.Option(help="DTW step pattern: symmetric1 | symmetric2.")] = "symmetric1",
    as_json: JsonFlag = False,
    out: Annotated[Path | None, typer.Option(help="Also write the scores to this .json file.")] = None,
    library: LibraryOpt = None,
    legacy_json: LegacyJsonPath = None,
    device: DeviceOpt = "auto",
) -> None:
    """A-RMSE and rate of MODEL on DATA (train/validation splits when DATA is the training set); A-RMSE also
    in millimetres when the normaliser knows the position scale."""
    from demospace.evaluation import evaluation_data, with_millimetres
    from demospace.library.source import load_source
    from demospace.scoring import evaluate_trained

    with user_errors():
        src, trained = load_source(model, library, device=device)
        chosen = evaluation_data(trained, data, key, format, units)
        if chosen.note:
            typer.secho(f"note: {chosen.note}", err=True, fg=typer.colors.YELLOW)
        result = with_millimetres(evaluate_trained(trained, chosen.splits, step_pattern), trained.normalizer)
        result.update({"model": src.model_id, "data": str(data)})
        emit_result(result, as_json=as_json, out=out, legacy=legacy_json, human=lambda: _print_scores(result))


def _latents(texts: list[str] | None, dim: int) -> list[list[float]]:
    """The --z values, each `dim` numbers."""
    return [parse_latent(t, dim) for t in texts or []]


@app.command()
def sample(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    z: Annotated[list[str] | None, typer.Option(help="Latent as comma-separated numbers; repeat for several.")] = None,
    random: Annotated[int, typer.Option(
        help="Also draw this many latents (uniform in a validated box, else N(0, I)).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed for --random.")] = 0,
    timesteps: Annotated[int | None, typer.Option(help="Timesteps to output (default: the model's).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", hidden=True, help="Deprecated: --timesteps.")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Output .csv or .npz (trajectory models; default sample.csv), .png grid or .npz (image models; "
             "default sample.png).")] = None,
    duration: Annotated[float | None, typer.Option(
        help="Seconds the motion is assumed to take, for the time column (default: the validated entry's "
             "duration, else 1 s); the CSV's time column names it, e.g. time_s(duration=4s).")] = None,
    library: LibraryOpt = None,
    device: DeviceOpt = "auto",
) -> None:
    """Decode latents into trajectories in physical units (CSV or NPZ, time in seconds), or, for an image
    model, into images."""
    import math

    import numpy as np

    with user_errors():
        from demospace.data.trajectories import MAX_VALUES
        from demospace.data.writers import write_trajectories
        from demospace.images.folder import is_image_folder
        from demospace.library import check_latent, open_source
        from demospace.sampling import sample_latents
        from demospace.trained import load_model

        steps = deprecated_alias("--steps", "--timesteps", steps, timesteps)
        src = open_source(model, library)  # a model folder, a library entry folder or an entry name
        if is_image_folder(src.model_folder):
            _sample_images(src.model_folder, z, random, seed, out or Path("sample.png"), device)
            return
        out = out or Path("sample.csv")
        trained = load_model(src.model_folder, device)
        dim = trained.latent_dim
        # --random draws inside a validated box, where every latent may be used
        zs = sample_latents(dim, _latents(z, dim), random, seed, src.box if src.validated else None)
        if steps is not None and steps < 2:
            raise DemospaceError(f"--timesteps {steps}: need at least 2 timesteps.")
        n_values = len(zs) * (steps or trained.n_steps) * len(trained.channels)
        if n_values > MAX_VALUES:  # decoded at once and written out: bounded like a dataset
            raise DemospaceError(f"{len(zs):,} latents x {steps or trained.n_steps:,} timesteps x "
                                 f"{len(trained.channels)} channels = {n_values:,} values, more than the "
                                 f"{MAX_VALUES:,} a sample file may hold; ask for fewer latents (--random, --z) or "
                                 "--timesteps.")
        check_latent(src, zs, trained=trained)  # refuses latents outside a validated box (decodes them)
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise DemospaceError(f"--duration {duration}: give a positive number of seconds.")
        if src.limits is not None:
            src.limits.check_playback(duration)
        seconds = duration or (src.limits.duration if src.limits is not None else None) or 1.0
        times = np.linspace(0, 1, steps or trained.n_steps)
        traj = trained.decode(zs, times)
        if not np.isfinite(traj).all():  # fails closed: a NaN motion is never written
            raise DemospaceError(f"{src.model_id} decodes NaN or inf for these latents; nothing was written.")
        write_trajectories(out, times * seconds, traj, trained.channels, zs, duration=seconds)
        typer.echo(f"wrote {len(zs)} trajectories x {len(times)} steps to {out} (time in seconds over an assumed "
                   f"{seconds:g} s)")


def _sample_images(folder: Path, z: list[str] | None, random: int, seed: int, out: Path, device: str) -> None:
    """`demospace sample` for an image model: latents (given, then N(0, I) draws) -> a PNG grid or NPZ."""
    import numpy as np

    from demospace.images.folder import decode_images, write_images
    from demospace.sampling import sample_latents

    dim = int(json.loads((Path(folder) / "config.json").read_text())["model"]["latent_dim"])
    zarr = sample_latents(dim, _latents(z, dim), random, seed).astype(np.float32)
    images = decode_images(folder, zarr, device)
    write_images(images, zarr, out)
    c, h, w = images.shape[1:]
    typer.echo(f"wrote {len(zarr)} images ({c}x{h}x{w}) to {out}")


@app.command("sweep-latent")
def sweep_latent(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    out: Annotated[Path | None, typer.Option(help="PNG path (default MODEL/latent_sweeps.png for a model folder, "
                                                  "NAME_latent_sweeps.png here for a library entry).")] = None,
    values: Annotated[int, typer.Option(help="Values per latent.")] = 7,
    sigma: Annotated[float, typer.Option(help="Sweep ± this many std of the training latents.")] = 2.0,
    library: LibraryOpt = None,
) -> None:
    """PNG grid of latent sweeps: one row per latent dimension."""
    from demospace.library.source import load_source
    from demospace.viz import plot_latent_sweeps

    with user_errors():
        if values < 2 or sigma <= 0:
            raise DemospaceError("--values must be >= 2 and --sigma > 0.")
        src, trained = load_source(model, library)
        default = (Path(f"{src.entry.name}_latent_sweeps.png") if src.entry is not None  # not into the library
                   else src.model_folder / "latent_sweeps.png")
        path = plot_latent_sweeps(trained, out or default, values, sigma)
        typer.echo(f"wrote {path}")


@app.command()
def info(
    model: Annotated[str, typer.Argument(help=MODEL_HELP)],
    as_json: JsonFlag = False,
    library: LibraryOpt = None,
) -> None:
    """What a model holds: family, latent size, data, training, scores, and its library entry and box."""
    from demospace.evaluation import with_millimetres
    from demospace.model_report import model_warnings
    from demospace.trained import load_model
    from demospace.training import checkpoint as ckpt

    with user_errors():
        from demospace.images.folder import image_info, is_image_folder
        from demospace.library.source import open_source

        src = open_source(model, library)
        folder = src.model_folder
        image = is_image_folder(folder)
        if image:
            facts = image_info(folder)
        else:
            trained = load_model(folder)
            facts = trained.info()
            metrics = ckpt.read_metrics(folder)
            facts["metrics"] = None if metrics is None else with_millimetres(metrics, trained.normalizer)
        facts["model_id"] = src.model_id
        facts["library_entry"] = None if src.entry is None else {
            "name": src.entry.name, "path": str(src.entry.path), "task": src.entry.task,
            "validated": src.validated, "box": src.box.to_dict(), "box_note": src.box_note}
        facts["warnings"] = model_warnings(facts.get("metrics") or {})
        for line in facts["warnings"]:
            warn(line)
        if as_json:
            echo_json(facts)
            return
        if src.entry is not None:
            typer.echo(f"library entry {src.entry.name!r}: {src.entry.task}  ({src.box_note}: {src.box.describe()})")
        d = facts["data"] or {}
        objective = f" (objective {facts['objective']})" if image else ""
        typer.echo(f"{facts['family']}{objective}  latent_dim={facts['latent_dim']}  "
                   f"parameters={facts['parameters']:,}")
        if image:
            typer.echo(f"data: {d.get('source')}  options {d.get('options') or {}}, images "
                       f"{'x'.join(map(str, facts['image_shape']))} (C x H x W)")
        else:
            typer.echo(f"data: {d.get('source')}  ({d.get('n_demonstrations')} demonstrations, "
                       f"{facts['n_steps']} steps, channels {', '.join(facts['channels'])})")
        tr = (facts["metrics"] or {}).get("training", {})
        if tr:
            typer.echo(f"training: {tr.get('steps')} steps, {tr.get('status')}, {tr.get('seconds', 0):.1f} s")
        if facts["metrics"]:
            _print_scores(facts["metrics"])


@app.command()
def report(
    models: Annotated[list[str], typer.Argument(help="One or more models: " + MODEL_HELP)],
    out: Annotated[Path | None, typer.Option(help="Report folder (default: MODEL/report for one model folder; "
                                                  "NAME_report here for a library entry, never inside the "
                                                  "library; report_A_vs_B here for several models).")] = None,
    library: LibraryOpt = None,
) -> None:
    """Write a report folder: metrics JSON, latent sweeps, reconstructions, an HTML page
    (one per model and a comparison page when several are given)."""
    from demospace.library.source import open_source
    from demospace.model_report import write_reports

    with user_errors():
        sources = [open_source(m, library) for m in models]
        names = [s.entry.name if s.entry is not None else s.model_folder.name for s in sources]
        if out is None:
            out = (sources[0].model_folder / "report" if len(sources) == 1 and sources[0].entry is None
                   else Path(f"{names[0]}_report") if len(sources) == 1
                   else Path("report_" + "_vs_".join(names[:3]) + (f"_and_{len(names) - 3}_more"
                                                                   if len(names) > 3 else "")))
        page = write_reports([s.model_folder for s in sources], out, warn=warn, names=names)
        typer.echo(f"report: {page}")


@app.command()
def data(
    source: Annotated[str, typer.Argument(help="Data file, folder or lasa:<Shape>.")],
    key: Annotated[str | None, typer.Option(help="Array key for .npz files.")] = None,
    format: Annotated[str | None, typer.Option(help="Loader name when not auto-detected.")] = None,  # noqa: A002
    timesteps: Annotated[int | None, typer.Option(help="Resample to this many timesteps (default 200).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", hidden=True, help="Deprecated: --timesteps.")] = None,
) -> None:
    """Load a dataset and describe it: size, channels and their normalisation roles."""
    from demospace.data import infer_roles, load

    with user_errors():
        n_steps = deprecated_alias("--steps", "--timesteps", steps, timesteps)
        n_steps = 200 if n_steps is None else n_steps  # 0 is refused by `load`, not replaced by the default
        traj = load(source, format=format, n_steps=n_steps, **({"key": key} if key else {}))
        roles = infer_roles(traj.channels)
        typer.echo(f"{traj.n} demonstrations x {traj.n_steps} steps x {traj.n_channels} channels")
        for j, (c, r) in enumerate(zip(traj.channels, roles, strict=True)):
            v = traj.values[:, :, j]
            typer.echo(f"  {c:<24} {r:<11} min {v.min():10.4g}  max {v.max():10.4g}")
        if traj.meta.get("file_normalization"):
            typer.echo("  (the file stores a normalisation; values shown in physical units)")


#: modules that add commands to the app through a `register(app)` function
EXTENSIONS: tuple[str, ...] = ("demospace.sweep.commands", "demospace.robot.commands", "demospace.explore.commands",
                               "demospace.library.commands", "demospace.search.commands", "demospace.images.commands",
                               "demospace.tasks.commands")


def _register_extensions() -> None:
    from importlib import import_module

    for module in EXTENSIONS:
        import_module(module).register(app)


_register_extensions()


def main() -> None:
    """Console entry point. Uses one torch thread unless DEMOSPACE_THREADS says otherwise:
    robust when other work shares the cores (see docs/ARCHITECTURE.md, "Threads")."""
    import os

    import torch

    threads = os.environ.get("DEMOSPACE_THREADS", "1")
    if not threads.isdigit() or int(threads) < 1:
        typer.secho(f"error: DEMOSPACE_THREADS={threads!r} must be a positive integer.", fg=typer.colors.RED, err=True)
        raise SystemExit(2)
    torch.set_num_threads(int(threads))
    app()


if __name__ == "__main__":
    main()
