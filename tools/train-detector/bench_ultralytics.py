#!/usr/bin/env python3
"""ultralytics' ONNX pipeline (its predictor: letterbox, onnxruntime, NMS, scale_boxes) on one
frame, timed per step like the Rust bench. Run by bench.sh beside `cargo bench --bench pipeline`.

    python tools/train-detector/bench_ultralytics.py --model M --image I --runs N --threads T
"""

import argparse
import math
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(ROOT / "models" / "stem-yolov8n.onnx"))
    ap.add_argument("--image", default=str(ROOT / "tests" / "data" / "inference" / "frame-a.png"))
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", "/var/tmp/pepper-train-detector/ultralytics-config")
    # ultralytics' ONNX backend takes its thread count from torch (it sets intra_op to it).
    import torch

    torch.set_num_threads(args.threads)
    import cv2
    import onnx
    from ultralytics import YOLO

    dims = onnx.load(args.model).graph.input[0].type.tensor_type.shape.dim
    imgsz = (dims[2].dim_value, dims[3].dim_value)
    model = YOLO(args.model, task="detect")
    img = cv2.imread(args.image)  # decoded once, outside the timing, like the Rust bench
    for _ in range(3):
        model.predict(img, imgsz=imgsz, conf=0.25, iou=0.45, verbose=False, device="cpu")
    pre, net, post, total = [], [], [], []
    n = 0
    for _ in range(args.runs):
        t = time.perf_counter()
        r = model.predict(img, imgsz=imgsz, conf=0.25, iou=0.45, verbose=False, device="cpu")[0]
        total.append((time.perf_counter() - t) * 1e3)
        pre.append(r.speed["preprocess"])
        net.append(r.speed["inference"])
        post.append(r.speed["postprocess"])
        n = len(r.boxes)

    def q(v, p):
        # Nearest rank, the definition of pepper_shared_types::stats (the Rust side of this
        # comparison): the ceil(p * n)-th smallest, p in 0..1.
        v = sorted(v)
        # (rounded first so that 0.9 * 40 is 36, not 36.000000000000004)
        return v[min(max(math.ceil(round(len(v) * p, 9)), 1), len(v)) - 1]

    print(f"ultralytics predictor: {args.model} {imgsz[1]}x{imgsz[0]} input, {args.threads} threads, "
          f"{args.runs} runs, {n} detections (ort session threads: {model.predictor.model.session.get_session_options().intra_op_num_threads if hasattr(model.predictor.model, 'session') else '?'})")
    for name, v in (("preprocess", pre), ("inference", net), ("postprocess", post), ("total", total)):
        print(f"  {name:<12} p50 {q(v, 0.5):7.2f} ms  p90 {q(v, 0.9):7.2f} ms")


if __name__ == "__main__":
    main()
