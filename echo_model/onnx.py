"""One exported ONNX Runtime session per module: what the forecaster and the retargeter share.

Both export a small torch module (batch axis dynamic) into memory and run it on the CPU with a
fixed thread count; each checks the result against torch itself (its tolerance is its own).
"""

from __future__ import annotations

import io
import warnings
from typing import Any

import torch


def session(module: torch.nn.Module, args: tuple, input_names: list[str], output_names: list[str],
            dynamic_axes: dict[str, dict[int, str]], threads: int = 1) -> Any:
    """``module`` traced on ``args`` and exported (opset 17) as an ``onnxruntime.InferenceSession``."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = max(1, threads)
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    buf = io.BytesIO()
    with warnings.catch_warnings():  # a trace fixes Python branches (e.g. on person count): callers export one graph each
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module.eval(), args, buf, input_names=input_names, output_names=output_names,
                          dynamic_axes=dynamic_axes, opset_version=17, dynamo=False)
    return ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
