"""Shared by the benchmark scripts that train models: one `demospace train` run in a fresh
process (one torch thread), reused when finished and resumed when stopped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

#: one BLAS / torch thread per training process: the benchmarks run several side by side
ENV = {**os.environ, "DEMOSPACE_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def train_config(cfg: dict) -> dict:
    """Train the run config `cfg` (its "out" is the model folder) with the CLI and return its
    metrics.json; a finished folder is returned as it is, a stopped one continues (--resume)."""
    out = Path(cfg["out"])
    if (out / "metrics.json").exists():
        return json.loads((out / "metrics.json").read_text())
    out.parent.mkdir(parents=True, exist_ok=True)
    path = out.parent / f"{out.name}.config.json"
    path.write_text(json.dumps(cfg))
    resume = ["--resume"] if out.exists() else []
    proc = subprocess.run([sys.executable, "-m", "demospace", "train", str(path), *resume], capture_output=True,
                          text=True, env=ENV)
    if proc.returncode != 0:
        raise RuntimeError(f"{out}: training failed\n{proc.stderr[-2000:]}")
    return json.loads((out / "metrics.json").read_text())
