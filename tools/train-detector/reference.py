#!/usr/bin/env python3
"""Writes ultralytics' own ONNX predictions on the committed test frames, for the parity test.

    python tools/train-detector/reference.py [--model models/stem-yolov8n.onnx]

Output: tests/data/inference/reference.json, boxes in frame pixels (x_min, y_min, x_max, y_max),
confidence and class, most confident first, with the thresholds used. The Rust test
(tests/tests/inference.rs) compares pepper-inference's detections to these without Python.
"""

import argparse
import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "inference"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "stem-yolov8n.onnx")
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.45)
    args = ap.parse_args()
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_CONFIG_DIR", "/var/tmp/pepper-train-detector/ultralytics-config")
    import onnxruntime
    import ultralytics
    from ultralytics import YOLO

    model = YOLO(str(args.model), task="detect")
    import onnx

    dims = onnx.load(str(args.model)).graph.input[0].type.tensor_type.shape.dim
    imgsz = (dims[2].dim_value, dims[3].dim_value)
    frames = {}
    for png in sorted(DATA.glob("frame-*.png")):
        r = model.predict(str(png), imgsz=imgsz, conf=args.conf, iou=args.iou, verbose=False, device="cpu")[0]
        dets = [
            {"box": [round(v, 3) for v in b], "confidence": round(c, 5), "class_id": int(k)}
            for b, c, k in zip(r.boxes.xyxy.tolist(), r.boxes.conf.tolist(), r.boxes.cls.tolist())
        ]
        frames[png.stem] = dets
        print(f"{png.name}: {len(dets)} detections")
    out = {
        "model": args.model.name,
        "input_hw": list(imgsz),
        "conf": args.conf,
        "iou": args.iou,
        "ultralytics": ultralytics.__version__,
        "onnxruntime": onnxruntime.__version__,
        "frames": frames,
    }
    (DATA / "reference.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
