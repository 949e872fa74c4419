#!/usr/bin/env python3
"""Trains the Stem (calyx-pericarp junction) detector and exports it for pepper-inference.

Renders (or takes) a YOLO dataset of the simulated field, trains YOLOv8 from its yaml (no
pretrained weights, nothing downloaded), validates on the held-out test split, exports ONNX
and writes a model card with the figures next to the paper's.

    python tools/train-detector/train.py --preset sim-cpu --render 300 --seed 7 \
        --out models/stem-yolov8n.onnx

Offline by construction: YOLO_OFFLINE=1, YOLO_AUTOINSTALL=false and the ultralytics settings
kept in the work folder. ultralytics (AGPL-3.0) is a training tool here and never runs on the
robot: the Rust process loads the exported ONNX file through ONNX Runtime.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Presets. `sim-cpu` trains on a 2-core machine in well under an hour; `paper` is Table 2 of the
# paper for a GPU and a real dataset.
PRESETS = {
    "sim-cpu": dict(
        model="yolov8n.yaml",
        epochs=12,
        # The junction is about 25-35 px across in a 1280x720 frame; at 640 px input (scale 0.5)
        # it stays 12-17 px, above the stride-8 head's smallest useful size. 320 px would make
        # it 6-9 px.
        imgsz=640,
        batch=8,
        optimizer="SGD",
        lr0=0.01,
        lrf=0.01,
        momentum=0.937,
        warmup_epochs=1,
        warmup_bias_lr=0.1,
        weight_decay=0.0005,
        mosaic=0.5,
        close_mosaic=2,
        cos_lr=True,
        seed=0,
        dropout=0.0,
    ),
    "paper": dict(
        model="yolov8l.yaml",
        epochs=300,
        imgsz=640,
        batch=8,
        optimizer="SGD",
        lr0=0.01,
        lrf=0.01,
        momentum=0.937,
        warmup_bias_lr=0.1,
        weight_decay=0.0005,
        mosaic=0.5,
        cos_lr=True,
        seed=0,
        dropout=0.0,
    ),
}

PAPER = {"precision": 92.51, "recall": 84.17, "f1": 88.14, "map50": 89.65}
LEVELS = ["none", "light", "moderate", "heavy"]


def log(msg: str) -> None:
    print(f"[train-detector {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def find_sim_tool(explicit: str | None) -> list[str]:
    """The command that renders a dataset: `pepper sim dataset` when the CLI has it."""
    if explicit:
        exe = Path(explicit)
        return [str(exe)] if exe.name == "pepper-sim-tool" else [str(exe), "sim"]
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    for profile in ("release", "debug"):
        p = target / profile / "pepper"
        if p.exists():
            return [str(p), "sim"]
    sys.exit("no `pepper` binary found: build it (cargo build --release -p pepper-supervisor) or pass --sim-bin")


def render(sim: list[str], out: Path, images: int, seed: int) -> None:
    if (out / "data.yaml").exists():
        log(f"dataset already at {out}, reusing it")
        return
    cmd = sim + ["dataset", "--out", str(out), "--images", str(images), "--seed", str(seed), "--format", "png"]
    log("rendering: " + " ".join(cmd))
    subprocess.run(cmd, check=True)


def iou(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def evaluate_by_level(onnx_model, dataset: Path, imgsz, conf: float) -> dict:
    """P, R, F1 at the deployment threshold, overall and recall per occlusion level, matching
    detections to the labeled ground truth at IoU >= 0.5 (one detection per junction)."""
    truths = sorted((dataset / "truth" / "test").glob("*.json"))
    tp = fp = 0
    gt_by_level = [0] * 4
    hit_by_level = [0] * 4
    for tpath in truths:
        truth = json.loads(tpath.read_text())
        gts = [f for f in truth["fruits"] if f["labeled"]]
        res = onnx_model.predict(str(dataset / truth["image"]), imgsz=imgsz, conf=conf, verbose=False)[0]
        dets = sorted(zip(res.boxes.xyxy.tolist(), res.boxes.conf.tolist()), key=lambda d: -d[1])
        used = set()
        for box, _ in dets:
            best, best_j = 0.5, None
            for j, g in enumerate(gts):
                if j in used:
                    continue
                b = g["box_px"]
                # Truth boxes are inclusive pixel indices; YOLO boxes are pixel edges.
                gb = [b[0] - 0.5, b[1] - 0.5, b[2] + 0.5, b[3] + 0.5]
                v = iou(box, gb)
                if v >= best:
                    best, best_j = v, j
            if best_j is None:
                fp += 1
            else:
                tp += 1
                used.add(best_j)
        for j, g in enumerate(gts):
            lvl = LEVELS.index(g["occlusion_level"]) if isinstance(g["occlusion_level"], str) else int(g["occlusion_level"])
            gt_by_level[lvl] += 1
            hit_by_level[lvl] += j in used
    n_gt = sum(gt_by_level)
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / n_gt if n_gt else 0.0
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return {
        "images": len(truths),
        "conf": conf,
        "labeled_junctions": n_gt,
        "precision": p,
        "recall": r,
        "f1": f1,
        "recall_by_occlusion": {
            LEVELS[i]: {"junctions": gt_by_level[i], "recall": (hit_by_level[i] / gt_by_level[i]) if gt_by_level[i] else None}
            for i in range(4)
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="sim-cpu")
    ap.add_argument("--dataset", type=Path, help="an existing YOLO dataset (data.yaml inside)")
    ap.add_argument("--render", type=int, default=300, help="images to render when --dataset is not given")
    ap.add_argument("--seed", type=int, default=7, help="dataset seed for `pepper sim dataset`")
    ap.add_argument("--sim-bin", help="path to `pepper` (or pepper-sim-tool) that renders the dataset")
    ap.add_argument("--work", type=Path, default=Path("/var/tmp/pepper-train-detector"))
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "stem-yolov8n.onnx")
    ap.add_argument("--epochs", type=int, help="override the preset")
    ap.add_argument("--imgsz", type=int, help="override the preset's training size")
    ap.add_argument("--batch", type=int, help="override the preset")
    ap.add_argument("--export-size", default="384x640", help="ONNX input HxW (1280x720 letterboxes to 640x360)")
    ap.add_argument("--conf", type=float, default=0.25, help="threshold for P/R/F1 (the config default)")
    args = ap.parse_args()

    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(work / "ultralytics-config"))

    from ultralytics import YOLO  # noqa: E402  (after the environment is set)
    import ultralytics
    import torch

    dataset = args.dataset.resolve() if args.dataset else work / f"dataset-seed{args.seed}-n{args.render}"
    if not args.dataset:
        render(find_sim_tool(args.sim_bin), dataset, args.render, args.seed)
    data_yaml = dataset / "data.yaml"
    if not data_yaml.exists():
        sys.exit(f"{data_yaml} not found")

    hp = dict(PRESETS[args.preset])
    model_yaml = hp.pop("model")
    for k in ("epochs", "imgsz", "batch"):
        if getattr(args, k) is not None:
            hp[k] = getattr(args, k)
    threads = torch.get_num_threads()
    log(f"preset {args.preset}: {model_yaml} {hp}; torch {torch.__version__} on CPU, {threads} threads")

    model = YOLO(model_yaml)  # built from the yaml: random init, no download
    run_name = f"{args.preset}-seed{args.seed}"
    t0 = time.time()
    model.train(
        data=str(data_yaml),
        device="cpu",
        workers=0,
        plots=False,
        pretrained=False,
        amp=False,
        project=str(work / "runs"),
        name=run_name,
        exist_ok=True,
        verbose=True,
        **hp,
    )
    train_s = time.time() - t0
    best = work / "runs" / run_name / "weights" / "best.pt"
    log(f"trained in {train_s / 60:.1f} min; best weights {best}")

    eh, ew = (int(v) for v in args.export_size.lower().split("x"))
    trained = YOLO(str(best))
    onnx_path = Path(
        trained.export(format="onnx", opset=17, simplify=True, quantize=16, imgsz=(eh, ew), dynamic=False, device="cpu")
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(onnx_path, args.out)
    log(f"exported {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")

    # Validate the shipped file itself, through onnxruntime, on the held-out test split.
    shipped = YOLO(str(args.out), task="detect")
    val = shipped.val(data=str(data_yaml), split="test", imgsz=ew, batch=1, rect=True, device="cpu", plots=False,
                      project=str(work / "runs"), name=run_name + "-test", exist_ok=True, verbose=False)
    p, r = float(val.box.mp), float(val.box.mr)
    metrics = {
        "map50": float(val.box.map50),
        "map50_95": float(val.box.map),
        "precision": p,
        "recall": r,
        "f1": 2 * p * r / (p + r) if p + r else 0.0,
    }
    at_conf = evaluate_by_level(shipped, dataset, ew, args.conf)
    summary = json.loads((dataset / "summary.json").read_text()) if (dataset / "summary.json").exists() else {}
    card = {
        "model": args.out.name,
        "architecture": model_yaml,
        "preset": args.preset,
        "hyperparameters": hp,
        "export": {"format": "onnx", "opset": 17, "input_hw": [eh, ew], "simplify": True, "weights": "float16"},
        "dataset": {"generator": "pepper sim dataset", "seed": args.seed, "images": summary.get("images"),
                    "labels": summary.get("labels"), "level_counts": summary.get("level_counts"),
                    "split_train_test_val": summary.get("split_ratio_train_test_val")},
        "training_minutes": round(train_s / 60, 1),
        "torch_threads": threads,
        "versions": {"ultralytics": ultralytics.__version__, "torch": torch.__version__},
        "test_ultralytics_val": metrics,
        "test_at_deployment_threshold": at_conf,
        "paper_percent": PAPER,
    }
    card_json = args.out.with_suffix(".card.json")
    card_json.write_text(json.dumps(card, indent=2) + "\n")
    log(f"test split: mAP50 {metrics['map50']:.4f} P {p:.4f} R {r:.4f}; at conf {args.conf}: "
        f"P {at_conf['precision']:.4f} R {at_conf['recall']:.4f} F1 {at_conf['f1']:.4f}")
    log(f"card figures in {card_json}")


if __name__ == "__main__":
    main()
