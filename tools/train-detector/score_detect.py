#!/usr/bin/env python3
"""Checks `pepper detect` against the model card's evaluation method (ultralytics).

On a dataset split written by `pepper sim dataset`, this runs ultralytics' own ONNX predictor on
the shipped model (conf 0.001, NMS IoU 0.7, max_det 300: its validator's settings), writes its
labels with save_txt + save_conf, and scores both label sets, ultralytics' and the ones
`pepper detect --conf 0.001 --iou 0.7` wrote, with ultralytics' own validation code
(`box_iou`, `DetectionValidator.match_predictions`, `ap_per_class`). It prints both AP50s and
the Rust scorer's (`ap50.json` of `pepper detect --truth`) and exits 1 when they differ by more
than --tolerance.

    .local/train-venv/bin/python tools/train-detector/score_detect.py --dataset DS --split test \\
        --pepper-out OUT [--write-fixture tests/data/inference/ap50 --fixture-images 12]

`--write-fixture` copies the truth and pepper label files of the first N images and
ultralytics' AP50 of exactly those into a folder that `tests/tests/detect.rs` scores with the
Rust scorer (so CI checks the method without Python).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="yolo-cfg-"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from ultralytics import YOLO  # noqa: E402
from ultralytics.models.yolo.detect import DetectionValidator  # noqa: E402
from ultralytics.utils.metrics import ap_per_class, box_iou  # noqa: E402


def read_labels(path: Path) -> np.ndarray:
    """Rows of class, cx, cy, w, h[, conf]; empty (0, 6) when missing."""
    if not path.exists():
        return np.zeros((0, 6))
    rows = [list(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        return np.zeros((0, 6))
    a = np.array(rows, dtype=np.float64)
    if a.shape[1] == 5:
        a = np.concatenate([a, np.ones((len(a), 1))], axis=1)
    return a


def xyxy(a: np.ndarray) -> torch.Tensor:
    cx, cy, w, h = a[:, 1], a[:, 2], a[:, 3], a[:, 4]
    return torch.tensor(np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1), dtype=torch.float32)


def ultralytics_ap50(truth_dir: Path, pred_dir: Path, stems: list[str]) -> float:
    """ultralytics' validator on label files: match per image, then ap_per_class."""
    v = DetectionValidator()
    v.iouv = torch.linspace(0.5, 0.95, 10)
    tps, confs, pcls, tcls = [], [], [], []
    for stem in stems:
        t = read_labels(truth_dir / f"{stem}.txt")
        p = read_labels(pred_dir / f"{stem}.txt")
        # NMS output order: most confident first.
        p = p[np.argsort(-p[:, 5], kind="stable")] if len(p) else p
        tcls.append(t[:, 0])
        if len(p) == 0:
            continue
        if len(t):
            iou = box_iou(xyxy(t), xyxy(p))
            tp = v.match_predictions(torch.tensor(p[:, 0]), torch.tensor(t[:, 0]), iou).cpu().numpy()
        else:
            tp = np.zeros((len(p), 10), dtype=bool)
        tps.append(tp)
        confs.append(p[:, 5])
        pcls.append(p[:, 0])
    tp = np.concatenate(tps) if tps else np.zeros((0, 10), dtype=bool)
    conf = np.concatenate(confs) if confs else np.zeros(0)
    pc = np.concatenate(pcls) if pcls else np.zeros(0)
    tc = np.concatenate(tcls) if tcls else np.zeros(0)
    ap = ap_per_class(tp, conf, pc, tc)[5]
    return float(ap[:, 0].mean()) if len(ap) else 0.0


def predict_labels(model: Path, images: Path, out: Path, imgsz: tuple[int, int]) -> Path:
    yolo = YOLO(str(model), task="detect")
    for _ in yolo.predict(source=str(images), imgsz=imgsz, conf=0.001, iou=0.7, max_det=300, device="cpu",
                          save=False, save_txt=True, save_conf=True, project=str(out), name="predict",
                          exist_ok=True, verbose=False, stream=True):
        pass
    return out / "predict" / "labels"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--pepper-out", type=Path, required=True, help="the --out folder of pepper detect")
    ap.add_argument("--model", type=Path, default=Path("models/stem-yolov8n.onnx"))
    ap.add_argument("--imgsz", default="192x320", help="the ONNX model's fixed input, HxW")
    ap.add_argument("--tolerance", type=float, default=0.01)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--write-fixture", type=Path, default=None)
    ap.add_argument("--fixture-images", type=int, default=12)
    args = ap.parse_args()

    images = args.dataset / "images" / args.split
    truth = args.dataset / "labels" / args.split
    stems = sorted(p.stem for p in images.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    work = args.work or Path(tempfile.mkdtemp(prefix="score-detect-"))
    h, w = (int(v) for v in args.imgsz.lower().split("x"))
    ul_labels = predict_labels(args.model, images, work, (h, w))
    pepper_labels = args.pepper_out / "labels"

    ul = ultralytics_ap50(truth, ul_labels, stems)
    pe = ultralytics_ap50(truth, pepper_labels, stems)
    rust = None
    ap_json = args.pepper_out / "ap50.json"
    if ap_json.exists():
        rust = json.loads(ap_json.read_text())["map50"]
    result = {
        "images": len(stems),
        "ultralytics_predictor_scored_by_ultralytics": ul,
        "pepper_detect_scored_by_ultralytics": pe,
        "pepper_detect_scored_by_rust": rust,
    }
    print(json.dumps(result, indent=2))

    if args.write_fixture:
        fx = args.write_fixture
        (fx / "truth").mkdir(parents=True, exist_ok=True)
        (fx / "pred").mkdir(parents=True, exist_ok=True)
        chosen = stems[: args.fixture_images]
        for s in chosen:
            shutil.copyfile(truth / f"{s}.txt", fx / "truth" / f"{s}.txt")
            src = pepper_labels / f"{s}.txt"
            if src.exists():
                shutil.copyfile(src, fx / "pred" / f"{s}.txt")
        expected = {
            "what": "pepper detect labels (conf 0.001, iou 0.7) of the shipped model on a pepper sim dataset "
                    "split, and ultralytics' AP50 of them (tools/train-detector/score_detect.py)",
            "images": len(chosen),
            "ultralytics_ap50": ultralytics_ap50(fx / "truth", fx / "pred", chosen),
        }
        (fx / "expected.json").write_text(json.dumps(expected, indent=2) + "\n")
        print(f"fixture of {len(chosen)} images in {fx}")

    worst = max(abs(pe - ul), abs(rust - ul) if rust is not None else 0.0)
    if worst > args.tolerance:
        print(f"FAIL: AP50s differ by {worst:.4f} > {args.tolerance}", file=sys.stderr)
        sys.exit(1)
    print(f"ok: AP50s agree within {worst:.4f}")


if __name__ == "__main__":
    main()
