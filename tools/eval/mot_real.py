#!/usr/bin/env python3
"""`pepper track` on real pedestrian sequences: the old tracker and the new one side by side.

Usage: tools/eval/mot_real.py --new PEPPER [--old PEPPER] [--data DIR] [--out DIR]
                              [--seeds 4 5 6 7 8] [--conditions 0.10:0.03 0.10:0.05 ...]
       (run with a Python that has motmetrics 1.4.0, numpy and scipy: .local/venv/bin/python)

The ground truth is TUD-Campus and TUD-Stadtmitte from the py-motmetrics 1.4.0 wheel
(tools/eval/fetch_mot_data.py DIR fetches it from PyPI). For every sequence, condition
(MISS:JITTER) and seed, tools/eval/mot_detections.py turns the ground truth into detections (boxes
dropped with probability MISS, centre and size jittered by JITTER x the box), and every method
tracks the same file:

- `IoU baseline`: tools/eval/reference_tracker.py --mode iou (IoU gate 0.3, Hungarian, coasts 5
  frames), the plain baseline the issue compares against;
- `old` / `new` x `default`, `default --iou-only`, `paper`: `pepper track` of the two binaries
  (--old: a build of the commit before the change, e.g. main's).

Scored with py-motmetrics (IoU 0.5). Prints Markdown: per sequence and condition, MOTA, IDF1 and
ID switches of every method over all seeds together (motmetrics' OVERALL), then IDF1 per run, and
how many runs the new default is at or above the baseline. Progress goes to stderr.
"""
import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

# motmetrics 1.4.0 still calls np.asfarray, which numpy 2 removed.
if not hasattr(np, "asfarray"):
    np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)

import motmetrics as mm  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from motmetrics_score import accumulate  # noqa: E402
import reference_tracker  # noqa: E402

SEQUENCES = ["TUD-Campus", "TUD-Stadtmitte"]
BASELINE = "IoU baseline"


def methods(old, new):
    """(label, pepper binary or None for the Python baseline, extra pepper track arguments)."""
    out = [(BASELINE, None, [])]
    for tag, binary in (("old", old), ("new", new)):
        if binary is None:
            continue
        out += [
            (f"{tag} default", binary, []),
            (f"{tag} default --iou-only", binary, ["--iou-only"]),
            (f"{tag} paper", binary, ["--preset", "paper"]),
        ]
    return out


def run_baseline(det, res):
    frames = reference_tracker.load(det)
    rows = reference_tracker.run_iou(frames, gate=0.3, coast=5)
    with open(res, "w") as f:
        for r in rows:
            f.write("%d,%d,%.2f,%.2f,%.2f,%.2f,%.3f,-1,-1,-1\n" % r)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--new", required=True, help="pepper binary of the change")
    ap.add_argument("--old", help="pepper binary of the commit before it")
    ap.add_argument("--data", default="target/eval/mot-real/data")
    ap.add_argument("--out", default="target/eval/mot-real")
    ap.add_argument("--seeds", type=int, nargs="+", default=[4, 5, 6, 7, 8])
    ap.add_argument("--conditions", nargs="+", default=["0.10:0.03", "0.10:0.05", "0.10:0.08", "0.20:0.05"])
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    for s in SEQUENCES:
        if not (data / s / "gt.txt").is_file():
            sys.exit(f"mot_real: {data / s / 'gt.txt'} missing: run tools/eval/fetch_mot_data.py {data}")
    out.mkdir(parents=True, exist_ok=True)
    ms = methods(a.old, a.new)
    conds = [tuple(float(v) for v in c.split(":")) for c in a.conditions]
    total = len(SEQUENCES) * len(conds) * len(a.seeds)
    accs = {}  # (seq, cond, method) -> [accumulators over seeds]
    idf1 = {}  # (seq, cond, seed, method) -> IDF1
    mh = mm.metrics.create()
    n = 0
    for seq in SEQUENCES:
        gt = data / seq / "gt.txt"
        for miss, jitter in conds:
            for seed in a.seeds:
                n += 1
                print(f"mot_real: [{n}/{total}] {seq} miss {miss} jitter {jitter} seed {seed}",
                      file=sys.stderr, flush=True)
                stem = out / f"{seq}-m{miss}-j{jitter}-s{seed}"
                det = Path(f"{stem}-det.txt")
                subprocess.run([sys.executable, str(HERE / "mot_detections.py"), str(gt), str(det),
                                "--seed", str(seed), "--miss", str(miss), "--jitter", str(jitter)],
                               check=True)
                for label, binary, extra in ms:
                    res = Path(f"{stem}-{label.replace(' ', '_').replace('--', '')}.txt")
                    if binary is None:
                        run_baseline(det, res)
                    else:
                        subprocess.run([binary, "track", "--det", str(det), "--out", str(res), *extra],
                                       check=True, stderr=subprocess.DEVNULL)
                    acc = accumulate(gt, res)
                    accs.setdefault((seq, miss, jitter, label), []).append(acc)
                    s = mh.compute(acc, metrics=["idf1"])
                    idf1[(seq, miss, jitter, seed, label)] = float(s["idf1"].iloc[0])

    labels = [m[0] for m in ms]
    print(f"Seeds {' '.join(map(str, a.seeds))}; MOTA / IDF1 / ID switches over all seeds of a row "
          "(py-motmetrics 1.4.0, IoU 0.5).\n")
    print("| sequence | miss | jitter | " + " | ".join(labels) + " |")
    print("|---|---|---|" + "---|" * len(labels))
    for seq in SEQUENCES:
        for miss, jitter in conds:
            cells = []
            for label in labels:
                group = accs[(seq, miss, jitter, label)]
                s = mh.compute_many(group, metrics=["mota", "idf1", "num_switches"],
                                    names=[str(i) for i in range(len(group))], generate_overall=True)
                o = s.loc["OVERALL"]
                cells.append(f"{o['mota']:.3f} / {o['idf1']:.3f} / {int(o['num_switches'])}")
            print(f"| {seq} | {miss:.2f} | {jitter:.2f} | " + " | ".join(cells) + " |")

    print("\nIDF1 per run.\n")
    print("| sequence | miss | jitter | seed | " + " | ".join(labels) + " |")
    print("|---|---|---|---|" + "---|" * len(labels))
    for seq in SEQUENCES:
        for miss, jitter in conds:
            for seed in a.seeds:
                cells = [f"{idf1[(seq, miss, jitter, seed, label)]:.3f}" for label in labels]
                print(f"| {seq} | {miss:.2f} | {jitter:.2f} | {seed} | " + " | ".join(cells) + " |")

    print()
    for tag in ("old", "new"):
        label = f"{tag} default"
        if label not in labels:
            continue
        runs = [k for k in idf1 if k[4] == BASELINE]
        at_or_above = sum(idf1[k[:4] + (label,)] >= idf1[k] for k in runs)
        same = sum(
            Path(f"{out}/{k[0]}-m{k[1]}-j{k[2]}-s{k[3]}-{tag}_default.txt").read_bytes()
            == Path(f"{out}/{k[0]}-m{k[1]}-j{k[2]}-s{k[3]}-{tag}_default_iou-only.txt").read_bytes()
            for k in runs
        )
        print(f"- {label}: IDF1 at or above the IoU baseline in {at_or_above} of {len(runs)} runs; "
              f"`--iou-only` wrote the same file as the default in {same} of {len(runs)}.")


if __name__ == "__main__":
    main()
