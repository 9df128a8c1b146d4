"""`export_onnx`: the decoder as an ONNX file, normalisation folded in.

Inputs ``z`` (B, latent_dim) float32 and ``t`` (M,) float32 normalised times in
[0, 1] (the model's own grid is ``linspace(0, 1, n_steps)``); output
``trajectory`` (B, M, D) float32 in physical units. The graph is `TrainedModel.physical_decoder`:
models that decode at any time (TimewarpVAE, CurvVAE) evaluate t themselves (for
TimewarpVAE, canonical time: the decoder f(s, z), no warper); decoders that produce
a fixed grid (beta-VAE, PCA, RIVAE) are interpolated linearly at t. The metadata carries the latent
box (validated or the default +-3 sigma, and which), the channels, the limits
and the model id, so a robot computer can generate motions with onnxruntime
only and still honour the box.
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
from demospace.library.errors import ExportError
from demospace.library.registry import Library
from demospace.library.source import ModelSource, open_source

if TYPE_CHECKING:
    from demospace.trained import TrainedModel


def export_onnx(source: str | Path | ModelSource, out: str | Path | None = None,
                library: str | Path | Library | None = None, opset: int | None = None,
                check: bool = True) -> Path:
    """Write the physical-units decoder of a model folder or library entry as ONNX.

    With `check` (default), runs the file with onnxruntime when it is installed and
    refuses it unless the result equals PyTorch's within 1e-5."""
    from demospace.trained import load_model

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
        module = trained.physical_decoder().eval()
    except CapabilityError as exc:
        raise ExportError(f"{exc} It cannot be exported to ONNX.") from None
    z0 = torch.as_tensor(np.tile(src.box.centre, (2, 1)), dtype=torch.float32)
    t0 = torch.linspace(0.0, 1.0, trained.n_steps)
    batch, steps = torch.export.Dim("batch", min=1), torch.export.Dim("steps", min=2)
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # e.g. "torchvision is not installed. Skipping ..."
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(module, (z0, t0), dynamo=True, input_names=["z", "t"],
                                        output_names=["trajectory"], opset_version=opset,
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
                        "trajectory (batch, steps, channels) in physical units. Only latents inside "
                        "demospace.latent_box are safe.")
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
            "demospace.limits": json.dumps(None if src.limits is None else src.limits.to_dict()),
            "demospace.task": src.entry.task if src.entry else "",
            "demospace.time_input": "t: normalised time in [0, 1]" + (
                " (canonical time of the decoder; no warper)" if trained.model.has_warper else ""),
            "demospace.exported": time.strftime("%Y-%m-%dT%H:%M:%S")}


def verify(path: str | Path, trained: TrainedModel, src: ModelSource, n: int = 64, tol: float = 1e-5) -> float:
    """Max |onnxruntime - PyTorch| on latents in the box and two time grids; raises
    `ExportError` above `tol`. Returns the difference (nan when onnxruntime is absent)."""
    try:
        import onnxruntime as ort
    except ImportError:
        return float("nan")
    rng = np.random.default_rng(0)
    z = rng.uniform(src.box.lo, src.box.hi, size=(n, src.box.dim)).astype(np.float32)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    worst = 0.0
    for t in (np.linspace(0, 1, trained.n_steps), np.sort(rng.uniform(0, 1, 37))):
        t = t.astype(np.float32)
        got = sess.run(["trajectory"], {"z": z, "t": t})[0]
        want = trained.decode(z, t)
        worst = max(worst, float(np.abs(got - want).max()))
    if not worst <= tol:
        raise ExportError(f"{path}: onnxruntime differs from PyTorch by {worst:.3g} (> {tol:g}); the export is "
                          "not faithful, please report this with the model's family.")
    return worst
