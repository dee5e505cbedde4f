"""Checks an exported D2AH policy with the reference ONNX tools.

Usage: onnx_check.py CASE.json, where the case (written by the onnx_python test) names
the model file, the inputs, the outputs candle gave, and the tolerance. Runs
onnx.checker.check_model (full check) and onnxruntime, and exits non-zero on any mismatch.
"""
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def array(entry):
    return np.asarray(entry["data"], dtype=np.float32).reshape(entry["shape"])


def main(path):
    with open(path) as f:
        case = json.load(f)
    model = onnx.load(case["model"])
    onnx.checker.check_model(model, full_check=True)
    graph_inputs = [i.name for i in model.graph.input]
    graph_outputs = [o.name for o in model.graph.output]
    if graph_inputs != case["input_order"] or graph_outputs != case["output_order"]:
        sys.exit(f"names differ: inputs {graph_inputs}, outputs {graph_outputs}")
    meta = {p.key: p.value for p in model.metadata_props}
    json.loads(meta[case["card_key"]])

    session = ort.InferenceSession(case["model"], providers=["CPUExecutionProvider"])
    feeds = {name: array(entry) for name, entry in case["inputs"].items()}
    got = session.run(graph_outputs, feeds)
    worst = 0.0
    for name, value in zip(graph_outputs, got):
        want = array(case["expected"][name])
        if value.shape != want.shape:
            sys.exit(f"{name}: onnxruntime shape {value.shape}, candle {want.shape}")
        diff = float(np.max(np.abs(value - want)))
        print(f"onnxruntime {name}: max abs diff {diff:.3e}")
        if not diff <= case["tolerance"]:
            sys.exit(f"{name}: max abs diff {diff} over {case['tolerance']}")
        worst = max(worst, diff)
    print(f"onnx checker and onnxruntime agree with candle (worst diff {worst:.3e})")


if __name__ == "__main__":
    main(sys.argv[1])
