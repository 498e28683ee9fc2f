"""One exported ONNX Runtime graph per module: what the forecaster and the retargeter share.

Both export a small torch module (batch axis dynamic) into memory and run it on the CPU with a
fixed thread count; each checks the result against torch itself (its tolerance is its own).
"""

from __future__ import annotations

import io
import warnings
from typing import Any, Iterable

import numpy as np
import torch


class Graph:
    """``module`` exported once (opset 17) and run by ONNX Runtime: ``run(feeds) -> outputs``.

    Every batch size in ``fixed`` gets its own session of the same graph with the batch axis set
    to that size; other sizes run the dynamic one. Why: with the axis dynamic, each reshape keeps
    its shape arithmetic as nodes (Shape, Gather, Unsqueeze, Concat: ~600 of ECHO's 929), which
    ONNX Runtime folds away once the size is known; one dyad then forecasts ~1.3x faster
    (bench/inference_bench.py). A fixed session costs ~0.15 s to build, so only the sizes a caller
    knows it will run (the live single-dyad call) get one.
    """

    def __init__(self, module: torch.nn.Module, args: tuple, input_names: list[str], output_names: list[str],
                 batch_axes: dict[str, int], threads: int = 1, fixed: Iterable[int] = ()) -> None:
        import onnx

        buf = io.BytesIO()
        fastpath = torch.backends.mha.get_fastpath_enabled()
        # A frozen transformer (no parameter needs a gradient) would take torch's fused inference kernel,
        # which has no ONNX form: trace the plain layers instead (same numbers, checked by every caller).
        torch.backends.mha.set_fastpath_enabled(False)
        try:
            with warnings.catch_warnings():  # a trace fixes Python branches (e.g. on person count): one graph each
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.filterwarnings("ignore", message="Constant folding", category=UserWarning)  # strided slices
                torch.onnx.export(module.eval(), args, buf, input_names=input_names, output_names=output_names,
                                  dynamic_axes={k: {a: "batch"} for k, a in batch_axes.items()}, opset_version=17,
                                  dynamo=False)
        finally:
            torch.backends.mha.set_fastpath_enabled(fastpath)
        self.threads = max(1, threads)
        self.dynamic = self._session(buf.getvalue())
        self.inputs = {i.name for i in self.dynamic.get_inputs()}  # unused inputs are pruned by the export
        self._axis = next(batch_axes[name] for name in input_names if name in self.inputs)
        self._first = next(name for name in input_names if name in self.inputs)
        proto = onnx.load_from_string(buf.getvalue())
        self.fixed = {int(n): self._session(_with_batch(proto, int(n))) for n in fixed}

    def _session(self, raw: bytes) -> Any:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = self.threads
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        return ort.InferenceSession(raw, opts, providers=["CPUExecutionProvider"])

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Outputs for ``feeds`` (inputs the graph does not use are dropped)."""
        feeds = {k: v for k, v in feeds.items() if k in self.inputs}
        sess = self.fixed.get(feeds[self._first].shape[self._axis], self.dynamic)
        return sess.run(None, feeds)


def _with_batch(proto: Any, n: int) -> bytes:
    """The model with its symbolic ``batch`` dimension set to ``n`` (intermediate shapes dropped:
    ONNX Runtime infers them again, now static)."""
    import onnx

    model = onnx.ModelProto()
    model.CopyFrom(proto)
    for value in list(model.graph.input) + list(model.graph.output):
        for dim in value.type.tensor_type.shape.dim:
            if dim.dim_param == "batch":
                dim.ClearField("dim_param")
                dim.dim_value = n
    del model.graph.value_info[:]
    return model.SerializeToString()
