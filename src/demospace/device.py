"""Which torch device a run or a loaded model uses: `auto | cpu | cuda | cuda:N | mps`.

`auto` (the default everywhere) is CUDA when torch sees a GPU, else CPU; a device that is
asked for by name but missing is a one-line `ConfigError`, never a deep CUDA traceback.
The CPU stays the tested default: `device: cpu` is bit-identical to a run that never
named a device. `meta` is accepted too (tensors with shapes but no data), for the tests
that check every tensor is created on its input's device.
"""

from __future__ import annotations

import re

import torch
from torch import nn

from demospace.errors import ConfigError

#: the spellings `resolve_device` accepts (besides cuda:N)
DEVICE_NAMES = ("auto", "cpu", "cuda", "mps", "meta")
_CUDA_INDEX = re.compile(r"cuda:(\d+)")
#: what `--device` says in its help text
DEVICE_HELP = "auto (CUDA when available, else CPU), cpu, cuda, cuda:N or mps."


def check_device_name(spec: str, key: str = "device") -> None:
    """Refuse a device name that no machine has (a typo); whether this machine has it is
    `resolve_device`'s question, asked when the device is used."""
    name = str(spec).strip().lower()
    if name not in DEVICE_NAMES and not _CUDA_INDEX.fullmatch(name):
        raise ConfigError(f"{key}: unknown device {spec!r}; use {DEVICE_HELP}")


def resolve_device(spec: str | torch.device | None = "auto", key: str = "device") -> torch.device:
    """The torch device `spec` names, checked to exist on this machine (`key` names the
    setting in the error, e.g. ``train.device``)."""
    if isinstance(spec, torch.device):
        spec = str(spec)
    name = "auto" if spec is None else str(spec).strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name in ("cpu", "meta"):
        return torch.device(name)
    match = _CUDA_INDEX.fullmatch(name)
    if name == "cuda" or match:
        if not torch.cuda.is_available():
            raise ConfigError(f"{key}: {spec!r} asked for, but torch sees no CUDA GPU on this machine "
                              f"(torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); "
                              "use cpu or auto.")
        count = torch.cuda.device_count()
        if match and int(match.group(1)) >= count:
            raise ConfigError(f"{key}: {spec!r} asked for, but this machine has {count} CUDA device(s) "
                              f"(cuda:0..cuda:{count - 1}); use one of those, or cuda / auto.")
        return torch.device(name)
    if name == "mps":
        if not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
            raise ConfigError(f"{key}: 'mps' asked for, but the Apple-silicon GPU backend is not available "
                              "here; use cpu or auto.")
        return torch.device("mps")
    check_device_name(name, key)
    raise AssertionError(name)  # check_device_name refused it


def module_device(module: nn.Module) -> torch.device:
    """The device of a module's first parameter or buffer (CPU for a module with neither)."""
    for param in module.parameters():
        return param.device
    for buffer in module.buffers():
        return buffer.device
    return torch.device("cpu")


def wide_float(device: torch.device) -> torch.dtype:
    """float64 where the device has it, else float32 (Apple's MPS has no float64)."""
    return torch.float32 if device.type == "mps" else torch.float64
