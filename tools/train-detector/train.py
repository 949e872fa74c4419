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


# Confidence thresholds of the card's sweep table.
SWEEP_CONF = (0.03, 0.05, 0.1, 0.15, 0.25, 0.4)


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}"


def card_markdown(card: dict) -> str:
    """The human-readable model card (`<model>.card.md`) from the card figures."""
    m, a, d, h = card["test_ultralytics_val_of_best_pt"], card["test_at_deployment_threshold"], card["dataset"], card["hyperparameters"]
    paper = card["paper_percent"]
    levels = "\n".join(
        f"| {lvl} | {v['junctions']} | {pct(v['recall'])} |" for lvl, v in a["recall_by_occlusion"].items()
    )
    sweep = "\n".join(
        f"| {v['conf']} | {pct(v['precision'])} | {pct(v['recall'])} | {pct(v['f1'])} |" for v in card.get("test_threshold_sweep", [])
    )
    init = (
        "random initialisation"
        if card["init"].startswith("random")
        else f"continued from our own earlier run `{card['init']}` (whose lineage goes back to a random init)"
    )
    return f"""# Model card: {card['model']}

Generated by `tools/train-detector/train.py` (figures also in `{Path(card['model']).stem}.card.json`).

- **Task**: detect the calyx-pericarp junction ("Stem", one class) of green peppers (paper 2.3.1).
- **Architecture**: {card['architecture']} built from its yaml, no pretrained weights; {init}, preset `{card['preset']}`: {', '.join(f'{k}={v}' for k, v in h.items())}.
- **Data**: `pepper sim dataset --seed {d['seed']}`: {d['images']} simulator renders (1280x720,
  three lightings, three viewpoints), {d['labels']} labeled junctions (none/light/moderate/heavy
  occlusion: {d['level_counts']}), split train:test:val {d['split_train_test_val']}.
  Simulated images only: expect a gap on real photographs; retrain with `--dataset` on real data.
- **Training**: {card['epochs_run']} epochs (the `time` cap decides), {card['training_minutes']} min on a shared 2-core CPU, {card['torch_threads']} torch threads
  ({card['versions']['ultralytics']} / torch {card['versions']['torch']}).
- **Export**: ONNX opset {card['export']['opset']}, input `images` [1, 3, {card['export']['input_hw'][0]}, {card['export']['input_hw'][1]}]
  RGB 0-1 (a 1280x720 frame letterboxes to {card['export']['input_hw'][1]}x{round(720 * card['export']['input_hw'][1] / 1280)}),
  output `output0` [1, 5, anchors], float16 weights, float32 input and output, no NMS inside.
- **Input size, why**: the labeled junction boxes of this render are 39-80 px wide and 22-51 px
  high in the 1280x720 frame (5th-95th percentile); at {card['export']['input_hw'][1]} px (scale {card['export']['input_hw'][1] / 1280:.3f}) they stay
  {39 * card['export']['input_hw'][1] / 1280:.0f}-{80 * card['export']['input_hw'][1] / 1280:.0f} x {22 * card['export']['input_hw'][1] / 1280:.0f}-{51 * card['export']['input_hw'][1] / 1280:.0f} px, above what the stride-8 head resolves, at
  about a third of the 640 px square cost on this CPU. Real junctions farther away (the issue's 25-35 px at 0.5-0.8 m)
  want 640 px: train and export with `--imgsz 640 --export-size 384x640`.
- **License**: trained with ultralytics (AGPL-3.0), which stamps that into the model metadata.
  ultralytics is a training tool only; the robot runs the file through ONNX Runtime from Rust.

## Held-out test split ({a['images']} images, {a['labeled_junctions']} labeled junctions)

| metric | this model (%) | paper, real images (%) |
| --- | ---: | ---: |
| precision @ conf {a['conf']} (shipped ONNX) | {pct(a['precision'])} | {paper['precision']} |
| recall @ conf {a['conf']} (shipped ONNX) | {pct(a['recall'])} | {paper['recall']} |
| F1 @ conf {a['conf']} (shipped ONNX) | {pct(a['f1'])} | {paper['f1']} |
| mAP50 (ultralytics val, best.pt) | {pct(m['map50'])} | {paper['map50']} |
| mAP50-95 (ultralytics val, best.pt) | {pct(m['map50_95'])} | - |
| P / R at ultralytics' max-F1 threshold (best.pt) | {pct(m['precision'])} / {pct(m['recall'])} | - |

Recall per occlusion level (shipped ONNX, conf {a['conf']}, IoU >= 0.5 to the simulator's truth):

| occlusion | junctions | recall (%) |
| --- | ---: | ---: |
{levels}

Per-detection precision, recall and F1 (%) at other thresholds (shipped ONNX, same matching):

| conf | P | R | F1 |
| ---: | ---: | ---: | ---: |
{sweep}

The paper's figures are for a YOLOv8l on real greenhouse photographs; these are a yolov8n on
simulator renders, so they say that the pipeline works, not how it compares in the field.
"""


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
    ap.add_argument("--device", default="cpu", help="torch device for training: cpu, or 0 for the first GPU")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (ultralytics would set 1)")
    ap.add_argument("--rect", action="store_true",
                    help="rectangular batches (16:9 frames: ~40%% fewer pixels than square; no mosaic)")
    ap.add_argument("--init", type=Path, help="start from these weights (an earlier run of ours), not random")
    ap.add_argument("--optimizer", help="override the preset (e.g. AdamW, or auto)")
    ap.add_argument("--lr0", type=float, help="override the preset")
    ap.add_argument("--warmup-epochs", type=float, help="override the preset (ultralytics warms up >= 100 iterations)")
    ap.add_argument("--run-name", help="run folder name (default: preset-seed)")
    ap.add_argument("--finish-only", action="store_true", help="skip training: export + evaluate the run's best.pt")
    ap.add_argument("--cache", choices=["ram", "disk"], help="cache decoded images (saves the PNG decode every epoch)")
    ap.add_argument("--time-hours", type=float, help="cap training time (ultralytics `time`; overrides epochs)")
    ap.add_argument("--export-size", default="384x640", help="ONNX input HxW (1280x720 letterboxes to 640x360)")
    ap.add_argument("--conf", type=float, default=0.25, help="threshold for P/R/F1 (the config default)")
    args = ap.parse_args()

    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(work / "ultralytics-config"))
    # Importing ultralytics sets OMP_NUM_THREADS=1 when unset; say how many we want first.
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))

    from ultralytics import YOLO  # noqa: E402  (after the environment is set)
    import ultralytics
    import torch

    torch.set_num_threads(args.threads)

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
    if args.time_hours:
        hp["time"] = args.time_hours
    if args.rect:
        hp["rect"] = True
    if args.optimizer:
        hp["optimizer"] = args.optimizer
    if args.lr0 is not None:
        hp["lr0"] = args.lr0
    if args.warmup_epochs is not None:
        hp["warmup_epochs"] = args.warmup_epochs
    if args.cache:
        hp["cache"] = args.cache
    threads = torch.get_num_threads()
    log(f"preset {args.preset}: {model_yaml} {hp}; torch {torch.__version__} on CPU, {threads} threads")

    run_name = args.run_name or f"{args.preset}-seed{args.seed}"
    best = work / "runs" / run_name / "weights" / "best.pt"
    timing = work / "runs" / run_name / "train_seconds.txt"
    if args.finish_only:
        # Export and evaluate an earlier run's best weights (e.g. after an interrupted finish).
        train_s = float(timing.read_text()) if timing.exists() else float("nan")
    else:
        # Built from the yaml: random init, no download; or our own earlier run's weights.
        model = YOLO(str(args.init)) if args.init else YOLO(model_yaml)
        t0 = time.time()
        model.train(
            data=str(data_yaml),
            device=args.device,
            workers=0,
            plots=False,
            # False means random weights even for a .pt model; --init passes our own weights.
            pretrained=str(args.init) if args.init else False,
            amp=False,
            project=str(work / "runs"),
            name=run_name,
            exist_ok=True,
            verbose=True,
            **hp,
        )
        train_s = time.time() - t0
        timing.write_text(f"{train_s:.1f}\n")
    log(f"trained in {train_s / 60:.1f} min; best weights {best}")

    eh, ew = (int(v) for v in args.export_size.lower().split("x"))
    trained = YOLO(str(best))
    onnx_path = Path(
        trained.export(format="onnx", opset=17, simplify=True, quantize=16, imgsz=(eh, ew), dynamic=False, device="cpu")
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(onnx_path, args.out)
    log(f"exported {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")

    # ultralytics' validator cannot feed a fixed rectangular ONNX input (it letterboxes to a
    # square), so its mAP comes from the trained weights in rectangular batches of the same
    # letterbox; P/R/F1 at the deployment threshold and per occlusion level come from the shipped
    # ONNX file itself, run through onnxruntime, with our own matching.
    val = trained.val(data=str(data_yaml), split="test", imgsz=ew, batch=4, rect=True, device="cpu", plots=False,
                      project=str(work / "runs"), name=run_name + "-test", exist_ok=True, verbose=False)
    shipped = YOLO(str(args.out), task="detect")
    p, r = float(val.box.mp), float(val.box.mr)
    metrics = {
        "map50": float(val.box.map50),
        "map50_95": float(val.box.map),
        "precision": p,
        "recall": r,
        "f1": 2 * p * r / (p + r) if p + r else 0.0,
    }
    at_conf = evaluate_by_level(shipped, dataset, (eh, ew), args.conf)
    # The deployment threshold is a choice: show what the neighbours give.
    sweep = [
        {k: v for k, v in evaluate_by_level(shipped, dataset, (eh, ew), c).items() if k in ("conf", "precision", "recall", "f1")}
        for c in SWEEP_CONF
    ]
    results_csv = work / "runs" / run_name / "results.csv"
    epochs_run = max(0, len(results_csv.read_text().splitlines()) - 1) if results_csv.exists() else None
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
        "init": str(args.init) if args.init else "random (from the yaml)",
        "training_minutes": round(train_s / 60, 1),
        "epochs_run": epochs_run,
        "torch_threads": threads,
        "versions": {"ultralytics": ultralytics.__version__, "torch": torch.__version__},
        "test_ultralytics_val_of_best_pt": metrics,
        "test_at_deployment_threshold": at_conf,
        "test_threshold_sweep": sweep,
        "paper_percent": PAPER,
    }
    card_json = args.out.with_suffix(".card.json")
    card_json.write_text(json.dumps(card, indent=2) + "\n")
    args.out.with_suffix(".card.md").write_text(card_markdown(card))
    log(f"test split: mAP50 {metrics['map50']:.4f} P {p:.4f} R {r:.4f}; at conf {args.conf}: "
        f"P {at_conf['precision']:.4f} R {at_conf['recall']:.4f} F1 {at_conf['f1']:.4f}")
    log(f"card figures in {card_json}")


if __name__ == "__main__":
    main()
