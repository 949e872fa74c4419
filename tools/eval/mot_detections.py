#!/usr/bin/env python3
"""Detections made from MOTChallenge ground truth: misses and box jitter, seeded.

Usage: tools/eval/mot_detections.py GT.txt OUT_det.txt --seed S [--miss 0.10] [--jitter 0.03]

Each ground-truth box (rows with consider = 1) is dropped with probability --miss; the others
get their center moved by a normal draw of std --jitter x the box's width (x) and height (y)
and their width and height scaled by (1 + normal(std --jitter)). The confidence written is
uniform in 0.5..1. Standard library only, so the detections do not depend on numpy's RNG.
"""
import argparse
import random


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("gt")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--miss", type=float, default=0.10)
    ap.add_argument("--jitter", type=float, default=0.03)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    rows = []
    for line in open(a.gt):
        f = line.strip().split(",")
        if len(f) < 6:
            continue
        if len(f) > 6 and float(f[6]) == 0:
            continue
        frame = int(float(f[0]))
        x, y, w, h = (float(v) for v in f[2:6])
        if rng.random() < a.miss:
            continue
        cx = x + w / 2 + rng.gauss(0, a.jitter * w)
        cy = y + h / 2 + rng.gauss(0, a.jitter * h)
        w2 = w * max(0.2, 1 + rng.gauss(0, a.jitter))
        h2 = h * max(0.2, 1 + rng.gauss(0, a.jitter))
        rows.append((frame, cx - w2 / 2, cy - h2 / 2, w2, h2, rng.uniform(0.5, 1.0)))
    rows.sort(key=lambda r: r[0])
    with open(a.out, "w") as out:
        for r in rows:
            out.write("%d,-1,%.2f,%.2f,%.2f,%.2f,%.3f,-1,-1,-1\n" % r)


if __name__ == "__main__":
    main()
