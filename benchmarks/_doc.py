"""Shared by the benchmark scripts: the machine line and writing one section of docs/BENCHMARKS.md.

Each script owns the section between `<!-- BEGIN name ... -->` and `<!-- END name -->`;
re-running it replaces that section and leaves the others alone.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"


def machine() -> str:
    """CPU, core count, OS, Python, torch and MuJoCo versions, for the record."""
    try:
        import torch

        torch_version = torch.__version__
    except ImportError:
        torch_version = "not installed"
    try:
        import mujoco

        sim = f", mujoco {mujoco.__version__}"
    except ImportError:
        sim = ""
    return (f"{platform.machine()}, {os.cpu_count()} CPUs ({platform.system()} {platform.release()}), "
            f"Python {platform.python_version()}, torch {torch_version}{sim}")


def write_section(name: str, text: str, doc: Path = DOC, script: str | None = None) -> None:
    """Replace (or append) the section `name` of docs/BENCHMARKS.md with `text`
    (`script`: the benchmark that writes it, when its name differs from the section's)."""
    begin = f"<!-- BEGIN {name} (written by benchmarks/{script or name}.py; edits are overwritten) -->"
    end = f"<!-- END {name} -->"
    content = doc.read_text() if doc.exists() else "# Benchmarks\n"
    block = f"{begin}\n{text.rstrip()}\n{end}"
    start = content.find(f"<!-- BEGIN {name} ")
    stop = content.find(end)
    if start >= 0 and stop > start:
        content = content[:start] + block + content[stop + len(end):]
    else:
        content = content.rstrip() + "\n\n" + block + "\n"
    doc.write_text(content)
