"""The enemy heads' false alarms on the steps whose screen shows a muzzle flash, and on the rest.

Usage, from the repository root, with the project's Python (numpy, onnxruntime):
  .deps/venv-py/bin/python models/results/play_s35/flash_alarms.py MODEL.onnx RECORDING_DIR
MODEL is read as `perception` reads it: an enemy is seen where the enemy flag or an enemy
column is above the card's enemy threshold. A step shows a flash where 8 or more pixels of
the input's centre (rows 36-65, columns 52-75 of 128x72) are flash-coloured (red above 200,
green above 140, blue below 150). Prints one line per kind of step; writes nothing.
"""
import json
import struct
import sys

import numpy as np
import onnx
import onnxruntime

DTYPES = {"U8": np.uint8, "F32": np.float32, "U32": np.uint32}


def tensors(path):
    data = open(path, "rb").read()
    size = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + size])
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        raw = data[8 + size + start : 8 + size + end]
        out[name] = np.frombuffer(raw, dtype=DTYPES[info["dtype"]]).reshape(info["shape"])
    return out


def main(model, recording):
    card = json.loads(
        next(p.value for p in onnx.load(model).metadata_props if p.key == "d2ah.model_card")
    )
    threshold = card.get("enemy_threshold", 0.0)
    t = tensors(f"{recording}/demos.safetensors")
    screens = t["screen"].reshape(-1, 3, 72, 128)
    session = onnxruntime.InferenceSession(model)
    aux = np.concatenate(
        [
            session.run(
                ["aux_logits"],
                {
                    "screen": screens[a : a + 256].astype(np.float32) / 255.0,
                    "hud": t["hud"][a : a + 256],
                },
            )[0]
            for a in range(0, len(screens), 256)
        ]
    )
    truth = t["aux"][:, 0] > 0.5
    said = (aux[:, 0] > threshold) | (aux[:, 2:] > threshold).any(axis=1)
    centre = screens[:, :, 36:66, 52:76].astype(np.int16)
    lit = (centre[:, 0] > 200) & (centre[:, 1] > 140) & (centre[:, 2] < 150)
    flash = lit.sum(axis=(1, 2)) >= 8
    print(f"{model} on {recording}, threshold {threshold}: flash on {flash.mean():.3f} of {len(flash)} steps")
    for shown, name in [(True, "with a flash"), (False, "without")]:
        steps = flash == shown
        print(
            f"  {name}: {steps.sum()} steps, an enemy in view on {truth[steps].mean():.3f}, "
            f"false alarms {said[steps & ~truth].mean():.3f}, recall {said[steps & truth].mean():.3f}"
        )
    alarms = said & ~truth
    print(f"  false alarms with a flash: {flash[alarms].mean():.2f} of {alarms.sum()}")


if __name__ == "__main__":
    main(*sys.argv[1:])
