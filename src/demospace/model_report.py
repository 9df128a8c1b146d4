"""A report folder for a trained model: metrics JSON, pictures and an HTML page linking them.

When the training data named by the model folder cannot be loaded (e.g. the file moved),
the report is still written, without the pictures that need the data, and `warn` gets
one line naming the path.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from demospace.data import Trajectories
from demospace.data.training_demos import Warn, source_problem, warn_user
from demospace.errors import DemospaceError
from demospace.io_atomic import atomic_write_json
from demospace.training import checkpoint as ckpt
from demospace.training.sinks import read_log

#: a posterior whose KL to the prior is below this many nats per latent dimension, on average, has
#: collapsed: the encoder says (almost) nothing about the demonstration, every latent decodes to about
#: the same motion (0.1 nats = 0.14 bits; a useful latent carries a few nats)
COLLAPSE_NATS_PER_LATENT = 0.1
#: a latent whose encoder means vary by less than this std across the data is unused (prior std 1)
UNUSED_LATENT_STD = 0.05


def collapse_warnings(metrics: dict[str, Any]) -> list[str]:
    """One line per sign of posterior collapse in a model's `metrics` (metrics.json): the mean KL per
    latent below `COLLAPSE_NATS_PER_LATENT` nats, or latents whose encoder means barely move
    (`UNUSED_LATENT_STD`). Models without a KL (PCA, DMP) get none."""
    splits = metrics.get("splits") or {}
    name = "train" if "train" in splits else next(iter(splits), None)
    row = splits.get(name, {}) if name is not None else {}
    std = list((metrics.get("latent") or {}).get("std") or [])
    if "kl_nats" not in row or not std:
        return []
    dim = len(std)
    kl = float(row["kl_nats"])
    if kl / dim < COLLAPSE_NATS_PER_LATENT:
        return [f"posterior collapse: KL {kl:.3g} nats over {dim} latents on the {name} split "
                f"({kl / dim:.3g} nats per latent, below {COLLAPSE_NATS_PER_LATENT:g}); the latents carry "
                "almost no information, so every latent decodes to about the same motion. Lower model.beta, "
                "anneal it (train.anneal.beta) or train longer."]
    unused = [f"z{k + 1}" for k, v in enumerate(std) if float(v) < UNUSED_LATENT_STD]
    if unused:
        return [f"unused latent(s) {', '.join(unused)}: their encoder means vary by less than "
                f"{UNUSED_LATENT_STD:g} (prior std 1) across the {name} split, so moving them changes little."]
    return []


def divergence_warnings(metrics: dict[str, Any]) -> list[str]:
    """One line when training diverged (metrics.json's `training.diverged`, recorded by the trainer:
    a step whose loss jumped far above the steps before it), saying which weights the folder holds."""
    training = metrics.get("training") or {}
    div = training.get("diverged")
    if not isinstance(div, dict):
        return []
    saved = training.get("saved_weights") or f"last step, {training.get('steps')}"
    return [f"training diverged at step {div.get('step')}: the loss jumped to {float(div.get('loss', 0)):.3g}, "
            f"{float(div.get('loss', 0)) / max(float(div.get('median_before', 1)), 1e-300):.3g} times the median "
            f"of the steps before it. The folder holds the weights of: {saved}; check the scores before using "
            "it. Lower train.lr (or a train.lr_scale multiplier), raise train.warmup_steps, or set train.grad_clip."]


def model_warnings(metrics: dict[str, Any]) -> list[str]:
    """Every warning about a trained model's `metrics`: a diverged run, then posterior collapse."""
    return divergence_warnings(metrics) + collapse_warnings(metrics)


def _plot_curve(folder: Path, out: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = folder / ckpt.LOG
    if not log.exists():
        return None
    recs = read_log(log)
    if not recs:
        return None
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    steps = [r["step"] for r in recs]
    ax[0].plot(steps, [r["loss"] for r in recs], lw=0.8)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_title("training loss")
    val = [(r["step"], r["val_armse"]) for r in recs if "val_armse" in r]
    if val:
        ax[1].plot(*zip(*val, strict=True), "o-", ms=3)
        ax[1].set_title("validation A-RMSE")
        ax[1].set_xlabel("step")
    else:
        ax[1].axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _report_data(section: dict[str, Any], warn: Warn) -> tuple[Trajectories | None, str, str]:
    """(validation split, else training split, of the model's data, which of the two, ""; or None, "" and
    the reason)."""
    from demospace.data.training_demos import load_training_splits

    try:
        train, val = load_training_splits(section)
    except (DemospaceError, OSError, ValueError, KeyError, TypeError) as exc:
        why = source_problem(section, exc)
        warn(f"{why}; the report is written without reconstructions, warps and interpolations.")
        return None, "", why
    return (val, "validation", "") if val is not None else (train, "training", "")


def write_report(model_folder: str | Path, out: str | Path,
                 data: Trajectories | None = None, warn: Warn | None = None) -> Path:
    """Write metrics.json, latent_sweeps.png, reconstructions.png, training.png and
    index.html into `out`; returns the HTML path. Without `data`, the model's own data
    (validation split) is loaded; when it cannot be, `warn` (default: a `DataSourceWarning`)
    gets one line naming the path and the pictures that need data are left out."""
    from demospace.evaluation import with_millimetres
    from demospace.trained import load_model
    from demospace.viz import plot_interpolation, plot_latent_sweeps, plot_reconstructions, plot_warps

    folder, out = Path(model_folder), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trained = load_model(folder)
    metrics: dict[str, Any] = ckpt.read_metrics(folder) or {}
    metrics = with_millimetres(metrics, trained.normalizer) if metrics else metrics
    atomic_write_json(out / "metrics.json", metrics)
    pictures = [("Latent sweeps (colour: the swept latent, -σ blue to +σ red)",
                 plot_latent_sweeps(trained, out / "latent_sweeps.png"))]
    missing, split = "", "given"
    if data is None:
        data, split, missing = _report_data(dict(trained.config.get("data") or {}),
                                            warn_user if warn is None else warn)
    if data is not None:
        pictures.append((f"Reconstructions ({split} demonstrations)",
                         plot_reconstructions(trained, data, out / "reconstructions.png")))
        if trained.model.has_timing:
            pictures.append(("Learned time warps", plot_warps(trained, data, out / "warps.png")))
        if data.n >= 2:
            interp_png = plot_interpolation(trained, data, out / "interpolation.png")
            pictures.append(("Interpolating two demonstrations", interp_png))
    curve = _plot_curve(folder, out / "training.png")
    if curve is not None:
        pictures.append(("Training", curve))
    warnings = model_warnings(metrics)
    for line in warnings:
        (warn_user if warn is None else warn)(line)
    page = _page(trained, folder, metrics, pictures, missing, warnings)
    (out / "index.html").write_text(page)
    return out / "index.html"


def _page(trained: Any, folder: Path, metrics: dict[str, Any], pictures: list[tuple[str, Path]], missing: str,
          warnings: list[str]) -> str:
    """The report's HTML: facts, scores, warnings, pictures and the training facts as a table."""
    from demospace.viz.sweeps import position_unit

    mm = "mm_per_unit" in metrics
    rows = "".join(
        f"<tr><td>{html.escape(_SPLIT_NAMES.get(k, k))}</td><td>{v['n']}</td><td>{v['armse']:.4f}</td>"
        + (f"<td>{v['armse_mm']:.2f}</td>" if mm else "")
        + f"<td>{v['rmse']:.4f}</td><td>{_cell(v.get('rate_bits'))}</td><td>{_cell(v.get('kl_nats'))}</td></tr>"
        for k, v in metrics.get("splits", {}).items())
    figs = "".join(f"<h2>{html.escape(t)}</h2><img src='{p.name}' alt='{html.escape(t)}'>"
                   for t, p in pictures)
    notes = "".join(f"<p><strong>Warning:</strong> {html.escape(w)}</p>" for w in warnings)
    if missing:
        notes += f"<p><strong>Warning:</strong> {html.escape(missing)}; no reconstructions are shown.</p>"
    if "val" not in metrics.get("splits", {}):
        notes += "<p>No validation split (data.val_fraction 0): every score is on the training data.</p>"
    unit = position_unit(trained)
    units = ("A-RMSE and RMSE in the model's normalised units" + (
        f"; A-RMSE (mm) in millimetres ({metrics['mm_per_unit']:.4g} mm per normalised unit)" if mm else "")
        + (f"; positions in the pictures in metres ({unit})" if unit else
           "; positions in the pictures in the data's own units (not stated by the data"
           + (", the mm column assumes metres, demospace's convention for poses)" if mm else ")")))
    info = trained.info()
    return f"""<!doctype html><html><head><meta charset="utf-8">
<title>demospace report: {html.escape(info['family'])}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}img{{max-width:100%}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 10px}}</style></head>
<body><h1>{html.escape(info['family'])} on {html.escape(str(info['data'].get('source')))}</h1>
<p>latent dimension {info['latent_dim']}, {info['parameters']:,} parameters, channels
{html.escape(', '.join(info['channels']))}. Model folder: <code>{html.escape(str(folder))}</code>.</p>
<table><tr><th>split</th><th>n</th><th>A-RMSE</th>{"<th>A-RMSE (mm)</th>" if mm else ""}<th>RMSE</th>
<th>rate (bits)</th><th>KL (nats)</th></tr>{rows}</table>
<p>{units}.</p>
{_training_table(metrics.get("training") or {})}
{notes}
{figs}
<p>All numbers: <a href="metrics.json">metrics.json</a>.</p></body></html>"""


def _cell(value: Any) -> str:
    """A score for the table; "—" where the model has none (PCA has no rate)."""
    return f"{value:.3f}" if isinstance(value, int | float) and value == value else "—"


#: how the report names the metrics' splits
_SPLIT_NAMES = {"train": "training", "val": "validation", "data": "given data"}


def _training_table(training: dict[str, Any]) -> str:
    """The training facts (steps, status, time, final loss terms) as a small HTML table."""
    if not training:
        return ""
    facts = {"steps": f"{training.get('steps')} of {training.get('total_steps', training.get('steps'))}"
             if training.get("steps") else None,
             "status": training.get("status"),
             "seconds": f"{float(training['seconds']):.1f}" if "seconds" in training else None,
             "saved weights": training.get("saved_weights"),
             **{f"final {k}": f"{float(v):.4g}" for k, v in (training.get("final_terms") or {}).items()}}
    cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>"
                    for k, v in facts.items() if v is not None)
    return f"<h2>Training</h2><table>{cells}</table>"


def write_reports(model_folders: Sequence[str | Path], out: str | Path, warn: Warn | None = None,
                  names: Sequence[str] | None = None) -> Path:
    """One report per model in `out/<name>/` (`names`, default the folder names), and
    `out/index.html` comparing them; `warn` as for `write_report`."""
    out = Path(out)
    if len(model_folders) == 1:
        return write_report(model_folders[0], out, warn=warn)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[str] = []
    used: set[str] = set()
    for k, folder in enumerate(model_folders):
        name = names[k] if names is not None else Path(folder).name
        while name in used:  # two folders with one basename get distinct sub-reports
            name = f"{name}_{len(used)}"
        used.add(name)
        write_report(folder, out / name, warn=warn)
        m = ckpt.read_metrics(out / name) or {}
        cells = []
        for split in ("train", "val"):
            r = m.get("splits", {}).get(split, {})
            cells.append(f"{r['armse']:.4f}" if "armse" in r else "—")
        val = m.get("splits", {}).get("val", {})
        cells.append(f"{val['armse_warped']:.4f}" if "armse_warped" in val else "—")
        cells.append(f"{val['rate_bits']:.2f}" if "rate_bits" in val else "—")
        fam = ckpt.read_config(Path(folder))["family"]
        rows.append(f"<tr><td><a href='{html.escape(name)}/index.html'>{html.escape(name)}</a></td>"
                    f"<td>{html.escape(fam)}</td>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        atomic_write_json(out / f"{name}.metrics.json", m)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>demospace reports</title>
<style>body{{font-family:sans-serif;max-width:900px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px}}</style></head><body><h1>demospace reports</h1>
<table><tr><th>model</th><th>family</th><th>train A-RMSE</th><th>val A-RMSE</th><th>val A-RMSE warped</th>
<th>val rate (bits)</th></tr>{"".join(rows)}</table>
<p>A-RMSE in each model's normalised units (the same for models trained on the same data).</p></body></html>"""
    (out / "index.html").write_text(page)
    return out / "index.html"
