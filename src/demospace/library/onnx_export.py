"""`export_onnx`: the decoder as an ONNX file, normalisation folded in, with a box flag.

Inputs ``z`` (B, latent_dim) float32 and ``t`` (M,) float32 normalised times in
[0, 1] (the model's own grid is ``linspace(0, 1, n_steps)``); outputs
``trajectory`` (B, M, D) float32 in physical units and ``inside_box`` (B,) bool. The
decoder is `TrainedModel.physical_decoder`: models that decode at any time (TimewarpVAE,
CurvVAE) evaluate t themselves (for TimewarpVAE, canonical time: the decoder f(s, z), no
warper); decoders that produce a fixed grid (beta-VAE, PCA, RIVAE) are interpolated linearly at t.

The box is in the graph, not only in the metadata: ``inside_box[b]`` is true exactly when
every ``lower[j] <= z[b, j] <= upper[j]`` (NaN gives false; the float32 bounds are rounded
inwards). z is NOT clamped: a latent outside still decodes (z = 100 gives a path metres
away), so a consumer must refuse every row whose flag is false. A flag was chosen over
clamping because clamping would silently run a different motion than the one asked for.
The box is the validated one for a validated library entry, else the default +-3 sigma
box (the metadata says which). The metadata also carries the channels, the limits, the
model id and ``demospace.box_output`` describing the flag, so a robot computer can
generate motions with onnxruntime only and still honour the box.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from demospace.errors import CapabilityError
from demospace.latent_box import LatentBox
from demospace.library.errors import ExportError
from demospace.library.registry import Library
from demospace.library.source import ModelSource, open_source

if TYPE_CHECKING:
    from demospace.trained import PhysicalDecoder, TrainedModel

#: what the second output means, also written into the metadata
BOX_OUTPUT = ("inside_box (batch,) bool: true when every z_j lies in the latent box (lower <= z <= upper; NaN "
              "gives false); z is not clamped, so refuse every row whose flag is false")


#: the lowest opset the dynamo exporter writes natively (a lower one goes through ONNX's version
#: converter, which fails on these graphs and leaves the file at 18 anyway)
OPSET_MIN = 18


def opset_max() -> int:
    """The highest opset this torch's exporter supports (23 for torch 2.13)."""
    try:
        from torch.onnx import _constants
    except ImportError:  # pragma: no cover - a torch without the module
        return 23
    return int(getattr(_constants, "ONNX_MAX_OPSET", 23))


def check_opset(opset: int | None) -> None:
    """Refuse an `opset` outside OPSET_MIN..opset_max() (None: the exporter's default)."""
    if opset is not None and not OPSET_MIN <= opset <= opset_max():
        raise ExportError(f"--opset {opset}: the ONNX exporter writes opsets {OPSET_MIN} to {opset_max()}; "
                          f"choose one in that range (e.g. --opset {OPSET_MIN}), or leave --opset out for the "
                          "exporter's default.")


def inward_float32(box: LatentBox) -> tuple[np.ndarray, np.ndarray]:
    """The box's bounds as float32, each rounded towards the inside of the box."""
    lo, hi = box.lo.astype(np.float32), box.hi.astype(np.float32)
    lo = np.where(lo < box.lo, np.nextafter(lo, np.float32(np.inf)), lo).astype(np.float32)
    hi = np.where(hi > box.hi, np.nextafter(hi, np.float32(-np.inf)), hi).astype(np.float32)
    return lo, hi


class BoxedDecoder(torch.nn.Module):
    """(z, t) -> (trajectory, inside_box): a `PhysicalDecoder` and the box test of z."""

    lower: torch.Tensor
    upper: torch.Tensor

    def __init__(self, decoder: PhysicalDecoder, box: LatentBox) -> None:
        super().__init__()
        self.decoder = decoder
        lo, hi = inward_float32(box)
        self.register_buffer("lower", torch.as_tensor(lo))
        self.register_buffer("upper", torch.as_tensor(hi))

    def forward(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        inside = ((z >= self.lower) & (z <= self.upper)).all(dim=1)
        return self.decoder(z, t), inside


def export_onnx(source: str | Path | ModelSource, out: str | Path | None = None,
                library: str | Path | Library | None = None, opset: int | None = None,
                check: bool = True) -> Path:
    """Write the physical-units decoder of a model folder or library entry as ONNX.

    The graph returns the trajectory and the ``inside_box`` flag (see the module docstring).
    A model whose weights are not finite is refused when it is loaded; one that decodes NaN
    or inf at the box centre is refused here. With `check` (default), runs the file with
    onnxruntime when it is installed and refuses it unless the trajectory equals PyTorch's
    within 1e-5, is finite, and the flag agrees with the box."""
    from demospace.trained import load_model

    check_opset(opset)  # before the (slow) load and export
    src = open_source(source, library)
    trained = load_model(src.model_folder)
    out = Path(out) if out is not None else Path(f"{src.entry.name if src.entry else src.model_folder.name}.onnx")
    if out.suffix != ".onnx":
        raise ExportError(f"--out {out}: use a file name ending in .onnx.")
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        raise ExportError("ONNX export needs the onnx and onnxscript packages: pip install "
                          "'demospace[explore]' (or pip install onnx onnxscript).") from None
    try:
        module = BoxedDecoder(trained.physical_decoder(), src.box).eval()
    except CapabilityError as exc:
        raise ExportError(f"{exc} It cannot be exported to ONNX.") from None
    z0 = torch.as_tensor(np.tile(src.box.centre, (2, 1)), dtype=torch.float32)
    t0 = torch.linspace(0.0, 1.0, trained.n_steps)
    with torch.no_grad():
        if not torch.isfinite(module(z0, t0)[0]).all():
            raise ExportError(f"{src.model_folder}: the decoder gives NaN or inf at the centre of the latent box; "
                              "such a model is not exported.")
    batch, steps = torch.export.Dim("batch", min=1), torch.export.Dim("steps", min=2)
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # e.g. "torchvision is not installed. Skipping ..."
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(module, (z0, t0), dynamo=True, input_names=["z", "t"],
                                        output_names=["trajectory", "inside_box"], opset_version=opset,
                                        dynamic_shapes={"z": {0: batch}, "t": {0: steps}}, verbose=False)
    except Exception as exc:  # the exporter's own errors are long; say what failed and for which model
        raise ExportError(f"torch.onnx could not export the {trained.family} decoder of {src.model_folder}: "
                          f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}") from exc
    finally:
        quiet.setLevel(level)
    if program is None:
        raise ExportError("torch.onnx.export returned no program; this torch build may lack the dynamo exporter.")
    meta = metadata(src, trained)
    proto = program.model_proto
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    proto.doc_string = ("demospace decoder: z (batch, latent_dim) and t (steps,) normalised times in [0, 1] -> "
                        "trajectory (batch, steps, channels) in physical units and " + BOX_OUTPUT + ". Only "
                        "latents inside demospace.latent_box are safe.")
    out.parent.mkdir(parents=True, exist_ok=True)
    import onnx

    onnx.save_model(proto, str(out))
    if check:
        verify(out, trained, src)
    return out


def metadata(src: ModelSource, trained: TrainedModel) -> dict[str, str]:
    """The ``demospace.*`` metadata properties written into the ONNX file."""
    return {"demospace.model_id": src.model_id, "demospace.family": trained.family,
            "demospace.latent_dim": str(trained.latent_dim), "demospace.n_steps": str(trained.n_steps),
            "demospace.channels": json.dumps(trained.channels),
            "demospace.latent_box": json.dumps(src.box.to_dict()),
            "demospace.latent_box_validated": json.dumps(src.validated),
            "demospace.latent_box_note": src.box_note,
            "demospace.box_output": BOX_OUTPUT,
            "demospace.limits": json.dumps(None if src.limits is None else src.limits.to_dict()),
            "demospace.task": src.entry.task if src.entry else "",
            "demospace.time_input": "t: normalised time in [0, 1]" + (
                " (canonical time of the decoder; no warper)" if trained.model.has_warper else ""),
            "demospace.exported": time.strftime("%Y-%m-%dT%H:%M:%S")}


def verify(path: str | Path, trained: TrainedModel, src: ModelSource, n: int = 64, tol: float = 1e-5) -> float:
    """Max |onnxruntime - PyTorch| of the trajectory on latents in the box and two time grids,
    and the ``inside_box`` flag against the box on latents inside, outside and NaN; raises
    `ExportError` above `tol`, on a non-finite output or a wrong flag. Returns the difference
    (nan when onnxruntime is absent)."""
    try:
        import onnxruntime as ort
    except ImportError:
        return float("nan")
    rng = np.random.default_rng(0)
    box = src.box
    z = rng.uniform(box.lo, box.hi, size=(n, box.dim)).astype(np.float32)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    worst = 0.0
    for t in (np.linspace(0, 1, trained.n_steps), np.sort(rng.uniform(0, 1, 37))):
        t = t.astype(np.float32)
        got, inside = sess.run(["trajectory", "inside_box"], {"z": z, "t": t})
        if not np.isfinite(got).all():
            raise ExportError(f"{path}: onnxruntime decodes NaN or inf inside the latent box; not exported.")
        diff = float(np.abs(got - trained.decode(z, t)).max())
        worst = max(worst, diff) if np.isfinite(diff) else float("inf")  # NaN must fail, not vanish in max()
        if not inside.all():
            raise ExportError(f"{path}: the graph's inside_box flag is false for latents inside the box.")
    if not worst <= tol:
        raise ExportError(f"{path}: onnxruntime differs from PyTorch by {worst:.3g} (> {tol:g}); the export is "
                          "not faithful, please report this with the model's family.")
    away = np.stack([box.hi + np.maximum(box.widths, 1.0), box.lo - np.maximum(box.widths, 1.0),
                     np.full(box.dim, np.nan)]).astype(np.float32)
    flags = sess.run(["inside_box"], {"z": away, "t": np.linspace(0, 1, 4, dtype=np.float32)})[0]
    if flags.any():
        raise ExportError(f"{path}: the graph's inside_box flag is true for latents outside the box.")
    return worst
