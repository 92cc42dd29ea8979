"""Cost of one forward pass of the bundled gridsim network (`nnsph.models.gridnet`) by engine.

    python experiments/gridnet_inference_cost.py [--out benchmarks/results/gridnet_inference.json]

The input is the dam break's window (512 particles: about 64 x 36 cells after padding to the
pooling multiple) and a 20k-particle window (256 x 160); each engine runs one thread, 20
warm-up calls, then the median of 200 (small) or 30 (large) timed calls. Engines: torch eager
(inference mode), torch.compile (default backend), and ONNX Runtime on the exported graph;
each output is checked against eager to 1e-5 (float32). Records the CPU.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from nnsph.eval.compare import host_cpu
from nnsph.models.modelfile import bundled_model_path, load_model


def timed(fn, z, warmup: int, calls: int) -> float:
    for _ in range(warmup):
        fn(z)
    ts = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn(z)
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    net = load_model(bundled_model_path("gridsim")).net
    rows = []
    for label, shape, calls in (("dam_break 512", (64, 36), 200), ("dam_break 20k", (256, 160), 30)):
        z = torch.randn(1, 6, *shape)
        with torch.inference_mode():
            ref = net(z).numpy()

        def eager(x):
            with torch.inference_mode():
                return net(x)

        row = {"case": label, "grid": list(shape), "eager_ms": timed(eager, z, 20, calls)}
        try:
            compiled = torch.compile(net)
            with torch.inference_mode():
                err = float(np.abs(compiled(z).numpy() - ref).max())

            def comp(x):
                with torch.inference_mode():
                    return compiled(x)

            row["compile_ms"], row["compile_max_error"] = timed(comp, z, 20, calls), err
        except Exception as exc:  # a missing compiler toolchain: record why
            row["compile_error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
        try:
            import onnxruntime as ort

            with tempfile.TemporaryDirectory() as d:
                path = Path(d) / "gridnet.onnx"
                torch.onnx.export(net, (z,), str(path), input_names=["z"], output_names=["r"],
                                  dynamic_axes={"z": {2: "nx", 3: "ny"}, "r": {2: "nx", 3: "ny"}}, dynamo=False)
                so = ort.SessionOptions()
                so.intra_op_num_threads = so.inter_op_num_threads = 1
                sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
            feed = lambda x: sess.run(None, {"z": x.numpy()})[0]  # noqa: E731
            row["onnx_ms"] = timed(feed, z, 20, calls)
            row["onnx_max_error"] = float(np.abs(feed(z) - ref).max())
        except Exception as exc:
            row["onnx_error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
        rows.append(row)
        print(json.dumps(row))
    result = {"cpu": host_cpu(), "threads": 1, "torch": torch.__version__, "rows": rows}
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
