#!/usr/bin/env python3
"""Writes tests/data/inference/fixture-yolov8-shape.onnx: a tiny hand-built graph with a YOLOv8
detector's signature (input `images` [1, 3, 256, 416], output `output0` [1, 5, 2184]) and no
learned weights. It reports one box, centred at (208, 128) input pixels, 40x20 px, whose score is
the mean of the input: a white frame gives score 1, a black one 0. Tests use it to check the
process path (frames in, detections out, stamping, the input really being read) independently
of the trained model's accuracy. Not a detector: never ship it.

    python tools/train-detector/make_fixture.py
"""

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

ROOT = Path(__file__).resolve().parents[2]
H, W = 256, 416
N = sum((H // s) * (W // s) for s in (8, 16, 32))
K = 100  # the anchor that carries the box


def main() -> None:
    base = np.zeros((1, 5, N), dtype=np.float32)
    base[0, :4, K] = [208.0, 128.0, 40.0, 20.0]
    mask = np.zeros((1, 5, N), dtype=np.float32)
    mask[0, 4, K] = 1.0
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], axes=[0, 1, 2, 3], keepdims=0),
        helper.make_node("Mul", ["mask", "mean"], ["scored"]),
        helper.make_node("Add", ["base", "scored"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "yolov8-shape-fixture",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, H, W])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 5, N])],
        initializer=[numpy_helper.from_array(base, "base"), numpy_helper.from_array(mask, "mask")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="pepper make_fixture.py")
    model.ir_version = 8
    for k, v in {"task": "detect", "names": "{0: 'Stem'}", "description": "test fixture, not a detector"}.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    out = ROOT / "tests" / "data" / "inference" / "fixture-yolov8-shape.onnx"
    onnx.save(model, out)
    print(f"{out} ({out.stat().st_size} bytes), {N} anchors")


if __name__ == "__main__":
    main()
