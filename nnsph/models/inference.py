"""Inference of a frozen network through ONNX Runtime: the graph exported once per process and
weight set, run on one thread. At the learned grid simulator's window sizes torch's per-call
overhead dominates eager mode (measured in docs/gridsim.md, "With the forward pass through ONNX
Runtime").

`onnx_forward(net, channels)` returns a callable z (1, C, nx, ny) float32 -> (1, C', nx, ny)
float32, or None where onnxruntime or onnx is not installed (the caller keeps torch).
"""

from __future__ import annotations

import hashlib
import io
import warnings

import numpy as np
import torch
from torch import nn

_SESSIONS: dict[str, object] = {}


def onnx_available() -> bool:
    """Whether onnx (the exporter) and onnxruntime are installed."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def weights_digest(net: nn.Module) -> str:
    """SHA-1 of a network's parameters and buffers (names, shapes and values)."""
    h = hashlib.sha1()
    for name, t in net.state_dict().items():
        a = t.detach().cpu().contiguous().numpy()
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def onnx_forward(net: nn.Module, channels: int):
    """The ONNX Runtime forward pass of `net` for inputs of `channels` channels and any grid size."""
    try:
        import onnx  # noqa: F401  (the exporter needs it)
        import onnxruntime as ort
    except ImportError:
        return None
    key = f"{type(net).__name__}:{channels}:{weights_digest(net)}"
    if key not in _SESSIONS:
        buf = io.BytesIO()
        z = torch.zeros(1, channels, 16, 16)
        with torch.inference_mode(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's tracer notes, not the user's concern
            torch.onnx.export(net, (z,), buf, input_names=["z"], output_names=["r"],
                              dynamic_axes={"z": {2: "nx", 3: "ny"}, "r": {2: "nx", 3: "ny"}}, dynamo=False)
        so = ort.SessionOptions()
        so.intra_op_num_threads = so.inter_op_num_threads = 1
        so.log_severity_level = 3
        _SESSIONS[key] = ort.InferenceSession(buf.getvalue(), so, providers=["CPUExecutionProvider"])
    sess = _SESSIONS[key]

    def forward(z: np.ndarray) -> np.ndarray:
        return sess.run(None, {"z": z})[0]

    return forward
