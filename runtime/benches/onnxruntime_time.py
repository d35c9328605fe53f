"""Times a bundle's backbone.onnx and head.onnx in onnxruntime (the PyPI package) with a
given thread count: the peer half of compare_onnxruntime.sh.

    python3 runtime/benches/onnxruntime_time.py BUNDLE THREADS RUNS
"""
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(path: Path, threads: int) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def main() -> None:
    bundle, threads, runs = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    manifest = tomllib.loads((bundle / "manifest.toml").read_text())
    shape = manifest["backbone"]["input_shape"]
    backbone = session(bundle / manifest["backbone"]["file"], threads)
    head = session(bundle / manifest["head"]["file"], threads)
    x = np.random.default_rng(0).standard_normal(shape).astype(np.float32)
    b_in, h_in = backbone.get_inputs()[0].name, head.get_inputs()[0].name
    b_times, h_times = [], []
    for i in range(runs + 2):
        t0 = time.perf_counter()
        features = backbone.run(None, {b_in: x})[0]
        t1 = time.perf_counter()
        head.run(None, {h_in: features})
        t2 = time.perf_counter()
        if i >= 2:
            b_times.append(t1 - t0)
            h_times.append(t2 - t1)
    median = lambda v: sorted(v)[len(v) // 2] * 1e3
    both = [a + b for a, b in zip(b_times, h_times)]
    print(f"onnxruntime  {threads} threads, {runs} runs on {shape[2]}x{shape[3]}: "
          f"backbone median {median(b_times):.2f} ms, head {median(h_times):.2f} ms, "
          f"both {median(both):.2f} ms (onnxruntime {ort.__version__})")


if __name__ == "__main__":
    main()
