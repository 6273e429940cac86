"""Out of Python: the super step as ONNX (``onnx_step``) and the live browser viewer that runs
it (``viewer``: manifests, the loopback-only server, screenshots)."""

from .onnx_step import (
    CHECK_SEED,
    INPUTS,
    OUTPUTS,
    OnnxStep,
    check_export,
    export_onnx,
    metadata,
    read_metadata,
    step_function,
    to_onnx_model,
)

__all__ = [
    "CHECK_SEED",
    "INPUTS",
    "OUTPUTS",
    "OnnxStep",
    "check_export",
    "export_onnx",
    "metadata",
    "read_metadata",
    "step_function",
    "to_onnx_model",
]
