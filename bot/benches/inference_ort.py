"""onnxruntime worker of `make bench-bot` (see inference.rs): one session, batch 1, one
thread, all graph optimisations. Reads `run N` lines on stdin and answers each with N
per-decision times in nanoseconds (time.perf_counter_ns around `session.run`).

    inference_ort.py MODEL [--floor]

The input is the same fixed pattern the tract worker uses. With --floor it times an
Identity graph fed the same inputs the same way instead: the Python call overhead that
the real times include.
"""
import sys
import time

import numpy as np
import onnx
import onnxruntime as ort


def main():
    model_path = sys.argv[1]
    floor = "--floor" in sys.argv[2:]
    model = onnx.load(model_path)
    shapes = {}
    for value in model.graph.input:
        dims = [d.dim_value if d.HasField("dim_value") else 1 for d in value.type.tensor_type.shape.dim]
        shapes[value.name] = dims
    screen_dims, hud_dims = shapes["screen"], shapes["hud"]
    n = int(np.prod(screen_dims))
    screen = (((np.arange(n, dtype=np.int64) * 7919) % 256).astype(np.float32) / np.float32(255.0)).reshape(screen_dims)
    m = int(np.prod(hud_dims))
    hud = (((np.arange(m, dtype=np.int64) * 37) % 11).astype(np.float32) / np.float32(10.0)).reshape(hud_dims)

    if floor:
        from onnx import TensorProto, helper

        graph = helper.make_graph(
            [helper.make_node("Identity", ["hud"], ["out"])],
            "floor",
            [
                helper.make_tensor_value_info("screen", TensorProto.FLOAT, screen_dims),
                helper.make_tensor_value_info("hud", TensorProto.FLOAT, hud_dims),
            ],
            [helper.make_tensor_value_info("out", TensorProto.FLOAT, hud_dims)],
        )
        source = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        source.ir_version = 8
        source = source.SerializeToString()
    else:
        source = model_path

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
    feeds = {"screen": screen, "hud": hud}
    first = session.run(None, feeds)
    values = "" if floor else " values=" + np.array2string(first[2].ravel(), precision=6, separator=",")
    print(f"ready onnxruntime {ort.__version__}{values}", flush=True)

    run = session.run
    clock = time.perf_counter_ns
    for line in sys.stdin:
        if not line.startswith("run "):
            break
        count = int(line.split()[1])
        times = [0] * count
        for i in range(count):
            start = clock()
            run(None, feeds)
            times[i] = clock() - start
        sys.stdout.write(" ".join(map(str, times)) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
