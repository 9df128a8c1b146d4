"""The library of validated models: registry, model sources, safety limits, latent boxes, validation, ONNX export.

    from demospace.library import Library, SafetyLimits, check_latent
    lib = Library("models")                         # a folder; default $DEMOSPACE_LIBRARY or ~/.demospace/library
    lib.add("runs/fork", task="pick up yarn with a fork", tags=["fork", "kitchen"])
    entry, result = lib.validate("fork", SafetyLimits(workspace={"x": (0.2, 0.6)}, max_speed=0.5, duration=5))
    check_latent("fork", [0.1, 0.2, -0.3], library="models")   # SafetyError outside the validated box
"""

from demospace.latent_box import LatentBox, default_box
from demospace.library.errors import ExportError, LibraryError, LimitsError, SafetyError
from demospace.library.registry import Library, LibraryEntry, default_root
from demospace.library.safety import SafetyLimits, evaluate_limits, trajectory_failures
from demospace.library.source import ModelSource, check_latent, open_source
from demospace.library.validate import ValidationResult, validate_decoder, validate_model

__all__ = ["ExportError", "LatentBox", "Library", "LibraryEntry", "LibraryError", "LimitsError", "ModelSource",
           "SafetyError", "SafetyLimits", "ValidationResult", "check_latent", "default_box", "default_root",
           "evaluate_limits", "export_onnx", "open_source", "trajectory_failures", "validate_decoder",
           "validate_model"]


def __getattr__(name: str):  # lazy: ONNX export imports torch.onnx only when asked
    if name == "export_onnx":
        from demospace.library.onnx_export import export_onnx

        return export_onnx
    raise AttributeError(name)
