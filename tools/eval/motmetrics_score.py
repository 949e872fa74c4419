#!/usr/bin/env python3
"""Scores the MOTChallenge files of `pepper eval tracking` with py-motmetrics.

Usage: tools/eval/motmetrics_score.py [DIR]   (DIR defaults to target/eval/tracking)

DIR/mot/<scenario>-<seed>/ holds gt.txt and one result file per method
(<preset>-iou.txt, <preset>-fusion.txt). Prints one Markdown row per scenario and method with
MOTA, IDF1 and ID switches summed over the seeds (IoU threshold 0.5, as the Rust scorer uses),
so the figures can be set beside the report's own. Needs `pip install motmetrics`.

       tools/eval/motmetrics_score.py --gt GT.txt RESULT.txt...
scores each result file against one ground truth (a MOTChallenge sequence such as the
TUD-Campus and TUD-Stadtmitte files py-motmetrics ships): one Markdown row per file.
"""
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

# motmetrics 1.4.0 still calls np.asfarray, which numpy 2 removed.
if not hasattr(np, "asfarray"):
    np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)

import motmetrics as mm  # noqa: E402


def load(path):
    frames = defaultdict(list)
    for line in Path(path).read_text().splitlines():
        if not line.strip():
            continue
        f = line.split(",")
        frames[int(f[0])].append((int(float(f[1])), [float(v) for v in f[2:6]]))
    return frames


def accumulate(gt_path, res_path):
    gt, res = load(gt_path), load(res_path)
    acc = mm.MOTAccumulator(auto_id=False)
    for frame in sorted(set(gt) | set(res)):
        g, h = gt.get(frame, []), res.get(frame, [])
        dist = mm.distances.iou_matrix(
            [b for _, b in g], [b for _, b in h], max_iou=0.5
        )
        acc.update([i for i, _ in g], [i for i, _ in h], dist, frameid=frame)
    return acc


def score_files(gt, results):
    mh = mm.metrics.create()
    print("| result | MOTA | IDF1 | ID switches |")
    print("|---|---|---|---|")
    for res in results:
        s = mh.compute(accumulate(gt, res), metrics=["mota", "idf1", "num_switches"])
        print(f"| {res} | {s['mota'].iloc[0]:.3f} | {s['idf1'].iloc[0]:.3f} | {int(s['num_switches'].iloc[0])} |")


def main():
    if len(sys.argv) > 2 and sys.argv[1] == "--gt":
        return score_files(sys.argv[2], sys.argv[3:])
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "target/eval/tracking") / "mot"
    groups = defaultdict(list)
    for seq in sorted(p for p in root.iterdir() if p.is_dir()):
        scenario = seq.name.rsplit("-", 1)[0]
        for res in sorted(seq.glob("*.txt")):
            if res.name in ("gt.txt", "det.txt"):
                continue
            groups[(scenario, res.stem)].append(accumulate(seq / "gt.txt", res))
            print(f"scored {seq.name}/{res.name}", file=sys.stderr)
    mh = mm.metrics.create()
    print("| scenario | method | MOTA | IDF1 | ID switches |")
    print("|---|---|---|---|---|")
    for (scenario, method), accs in sorted(groups.items()):
        s = mh.compute_many(
            accs, metrics=["mota", "idf1", "num_switches"], generate_overall=True
        ).loc["OVERALL"]
        print(
            f"| {scenario} | {method} | {s['mota']:.3f} | {s['idf1']:.3f} | {int(s['num_switches'])} |"
        )


if __name__ == "__main__":
    main()
