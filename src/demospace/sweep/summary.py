"""sweep-report: results.csv aggregated by swept keys (mean, std, standard error, ±3σ, count),
as Markdown tables, plus plots: each metric against each swept key with standard-error bands
(Fig. 3.11 style) and train against validation scatter per trial (Fig. 2.2 style).

"± 3 SE" is three standard errors of the mean, SE = std / √count (std with ddof=1). Table 3.1's
"±3σ" does not say which σ it means, so both std and SE are shown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeGuard

from demospace.errors import DemospaceError
from demospace.sweep.results import read_results

DEFAULT_METRICS = ("train_armse", "val_armse", "train_rate_bits", "val_rate_bits")
REPORT = "report.md"


def _is_num(v: object) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _order(v: Any) -> tuple[int, Any]:
    return (0, v) if _is_num(v) else (1, "") if v is None else (1, str(v))


def aggregate(rows: Sequence[Mapping[str, Any]], by: Sequence[str], metric: str) -> list[dict[str, Any]]:
    """Per group of equal `by` values: count, mean, std (ddof=1), sem, pm3 (= 3·sem), failed.

    Only finished trials with a finite `metric` are counted; `failed` counts the group's other trials."""
    groups: dict[tuple, dict[str, Any]] = {}
    for row in rows:
        key = tuple(row.get(k) for k in by)
        g = groups.setdefault(key, {"values": [], "failed": 0})
        value = row.get(metric)
        if row.get("status") == "finished" and _is_num(value):
            g["values"].append(float(value))
        else:
            g["failed"] += 1
    out = []
    for key in sorted(groups, key=lambda t: tuple(_order(v) for v in t)):
        vals, n = groups[key]["values"], len(groups[key]["values"])
        mean = sum(vals) / n if n else math.nan
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else math.nan
        sem = std / math.sqrt(n) if n > 1 else math.nan
        out.append({**dict(zip(by, key, strict=True)), "count": n, "mean": mean, "std": std, "sem": sem,
                    "pm3": 3 * sem, "failed": groups[key]["failed"]})
    return out


def _f(v: float) -> str:
    return "–" if not _is_num(v) else f"{v:.4g}"


def markdown_table(groups: Sequence[Mapping[str, Any]], by: Sequence[str]) -> str:
    """A Markdown table of `aggregate` output (a `failed` column only when some trial failed)."""
    failed = any(g["failed"] for g in groups)
    head = [*by, "count", "mean", "std", "SE", "mean ± 3 SE", *(["failed"] if failed else [])]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(by) + ["---:"] * (len(head) - len(by))) + "|"]
    for g in groups:
        pm = f"{_f(g['mean'])} ± {_f(g['pm3'])}" if _is_num(g["pm3"]) else _f(g["mean"])
        cells = [str(g[k]) for k in by] + [str(g["count"]), _f(g["mean"]), _f(g["std"]), _f(g["sem"]), pm]
        lines.append("| " + " | ".join(cells + ([str(g["failed"])] if failed else [])) + " |")
    return "\n".join(lines)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_metric_vs_key(rows: Sequence[Mapping[str, Any]], key: str, metrics: Sequence[str],
                       others: Sequence[str], path: Path) -> Path:
    """Mean of each metric against `key` (one line per combination of `others`), ± one standard error."""
    plt = _plt()
    xs = sorted({r.get(key) for r in rows}, key=_order)
    nums = [x for x in xs if _is_num(x)]
    numeric = len(nums) == len(xs)  # then nums is xs
    pos: dict[Any, int | float] = {x: x for x in nums} if numeric else {x: i for i, x in enumerate(xs)}
    ncol = min(len(metrics), 2)
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.8 * nrow), squeeze=False)
    for ax, metric in zip(axes.flat, metrics, strict=False):
        groups = aggregate(rows, [*others, key], metric)
        lines: dict[tuple, list[dict[str, Any]]] = {}
        for g in groups:
            lines.setdefault(tuple(g[k] for k in others), []).append(g)
        for i, (label, gs) in enumerate(lines.items()):
            gs = [g for g in gs if g["count"]]
            if not gs:
                continue
            m = [g["mean"] for g in gs]
            se = [g["sem"] if _is_num(g["sem"]) else 0.0 for g in gs]
            name = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in zip(others, label, strict=True)) or None
            if numeric:  # a line with a standard-error band
                x = [pos[g[key]] for g in gs]
                (line,) = ax.plot(x, m, marker="o", label=name)
                ax.fill_between(x, [a - b for a, b in zip(m, se, strict=True)],
                                [a + b for a, b in zip(m, se, strict=True)], color=line.get_color(), alpha=0.25)
            else:  # categories: points with standard-error bars, side by side
                shift = 0.3 * (i / max(1, len(lines) - 1) - 0.5) if len(lines) > 1 else 0.0
                ax.errorbar([pos[g[key]] + shift for g in gs], m, yerr=se, fmt="o", capsize=4, label=name)
        if numeric and all(x > 0 for x in nums) and len(nums) > 1 and max(nums) / min(nums) >= 50:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        if others and len(lines) <= 10:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"mean ± standard error against {key}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_train_vs_val(rows: Sequence[Mapping[str, Any]], base: str, color_key: str | None, path: Path) -> Path:
    """Each finished trial's train_<base> against val_<base>, coloured by `color_key`, with y = x."""
    plt = _plt()
    pts = [r for r in rows if r.get("status") == "finished" and _is_num(r.get(f"train_{base}"))
           and _is_num(r.get(f"val_{base}"))]
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    values = sorted({r.get(color_key) for r in pts}, key=_order) if color_key else [None]
    cmap = plt.get_cmap("viridis" if len(values) > 10 else "tab10")
    for i, v in enumerate(values):
        sel = [r for r in pts if color_key is None or r.get(color_key) == v]
        color = cmap(i / max(1, len(values) - 1)) if len(values) > 10 else cmap(i % 10)
        ax.scatter([r[f"train_{base}"] for r in sel], [r[f"val_{base}"] for r in sel], s=22, color=color,
                   label=None if color_key is None else f"{color_key.rsplit('.', 1)[-1]}={v}")
    if pts:
        lo = min(min(r[f"train_{base}"], r[f"val_{base}"]) for r in pts)
        hi = max(max(r[f"train_{base}"], r[f"val_{base}"]) for r in pts)
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="train = validation")
    ax.set_xlabel(f"train {base}")
    ax.set_ylabel(f"validation {base}")
    ax.grid(alpha=0.3)
    if len(values) <= 10:
        ax.legend(fontsize=7)
    ax.set_title(f"train against validation {base} ({len(pts)} trials)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def write_sweep_report(folder: str | Path, by: Sequence[str] | None = None, metrics: Sequence[str] | None = None,
                       out: str | Path | None = None, plots: bool = True) -> Path:
    """Write report.md (+ PNG plots) for the sweep in `folder`; return the Markdown file's path.

    `by` defaults to every swept key, `metrics` to those of train/val A-RMSE and rate present."""
    from demospace.sweep.runner import read_sweep_json

    folder = Path(folder)
    rows = read_results(folder)
    info = read_sweep_json(folder) if (folder / "sweep.json").exists() else {}
    keys = list(info.get("keys") or [c for c in (rows[0] if rows else {}) if "." in c])
    columns = set(rows[0]) if rows else set()
    by = list(keys if by is None else by)
    for k in by:
        if k not in columns:
            raise DemospaceError(f"--by {k}: not a column of {folder / 'results.csv'}; swept keys: "
                                 f"{', '.join(keys) or 'none'} (or seed, status).")
    if metrics is None:
        metrics = [m for m in DEFAULT_METRICS if any(_is_num(r.get(m)) for r in rows)]
    for m in metrics:
        if m not in columns:
            known = sorted(c for c in columns if c.startswith(("train_", "val_")))
            raise DemospaceError(f"--metric {m}: not a column of {folder / 'results.csv'}; metrics there: "
                                 f"{', '.join(known) or 'none (no trial finished yet)'}.")
    out = Path(out) if out is not None else folder / "report"
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("status"))] = counts.get(str(r.get("status")), 0) + 1
    text = [f"# Sweep {info.get('name', folder.name)}", "",
            f"{len(rows)} trials: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) + ".",
            f"Grouped by {', '.join(by) or 'nothing (all trials)'}; over seeds {info.get('seeds', '?')}. "
            "SE is the standard error of the mean (std / √count); the ± 3 SE column is mean ± 3·SE.", ""]
    for m in metrics:
        text += [f"## {m}", "", markdown_table(aggregate(rows, by, m), by), ""]
    if plots and metrics and any(r.get("status") == "finished" for r in rows):
        text += ["## Plots", ""]
        for key in by:
            png = plot_metric_vs_key(rows, key, metrics, [k for k in by if k != key],
                                     out / f"vs_{_safe(key)}.png")
            text += [f"![{', '.join(metrics)} against {key}]({png.name})", ""]
        for base in ("armse", "rate_bits"):
            if f"train_{base}" in columns and f"val_{base}" in columns:
                png = plot_train_vs_val(rows, base, by[0] if by else None, out / f"train_vs_val_{base}.png")
                text += [f"![train against validation {base}]({png.name})", ""]
    failed = [r for r in rows if r.get("status") not in ("finished",)]
    if failed:
        text += ["## Trials not finished", "", "| trial | status | error |", "|---|---|---|"]
        text += [f"| {r['trial']} | {r['status']} | {str(r.get('error') or '').replace('|', '/')} |" for r in failed]
        text.append("")
    path = out / REPORT
    path.write_text("\n".join(text))
    return path
