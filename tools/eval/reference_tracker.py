#!/usr/bin/env python3
"""Reference trackers in Python, for comparison with `pepper track` on the same files.

Usage: tools/eval/reference_tracker.py DET.txt OUT.txt --mode iou|paper [--coast N] [--gate G]
                                       [--repeat N]   (needs numpy and scipy)

- `--mode iou`: the plain baseline. IoU of each track's last box with each detection, pairs
  below --gate (0.3) infeasible, one Hungarian assignment per frame (scipy's
  linear_sum_assignment), unmatched detections start tracks, a track coasts --coast (5) frames
  without a match and is then dropped. No motion model: a coasting track keeps its last box.
- `--mode paper`: the paper's Algorithm 1 as its Python stack would run it (numpy + scipy):
  constant-velocity Kalman filter [x, y, vx, vy] with Q = 0.01 I4, R = I2,
  P0 = diag(10, 10, 1000, 1000); cost 0.7 (1 - IoU) + 0.3 min(sqrt(D^2 / 9.21), 1), gated at
  IoU 0.5 and D^2 9.21; tracks dropped after --coast (10) frames missing.

Writes MOTChallenge results (frame,id,x,y,w,h,conf,-1,-1,-1) for the tracks matched in each
frame: the matched detection's box (iou) or the filtered center with the detection's size
(paper). `--repeat N` runs the whole file N times (for timing; prints seconds per run).
"""
import argparse
import sys
import time
from collections import defaultdict

import numpy as np
from scipy.optimize import linear_sum_assignment


def load(path):
    frames = defaultdict(list)
    for line in open(path):
        f = line.strip().split(",")
        if len(f) < 6:
            continue
        frames[int(float(f[0]))].append(
            [float(v) for v in f[2:6]] + [float(f[6]) if len(f) > 6 else 1.0]
        )
    last = max(frames) if frames else 0
    return [np.array(frames.get(i, []), dtype=float).reshape(-1, 5) for i in range(1, last + 1)]


def iou_matrix(a, b):
    """IoU of top-left boxes a (n x 4) against b (m x 4)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ax0, ay0 = a[:, 0:1], a[:, 1:2]
    ax1, ay1 = ax0 + a[:, 2:3], ay0 + a[:, 3:4]
    bx0, by0 = b[:, 0], b[:, 1]
    bx1, by1 = bx0 + b[:, 2], by0 + b[:, 3]
    iw = np.clip(np.minimum(ax1, bx1) - np.maximum(ax0, bx0), 0, None)
    ih = np.clip(np.minimum(ay1, by1) - np.maximum(ay0, by0), 0, None)
    inter = iw * ih
    union = a[:, 2:3] * a[:, 3:4] + b[:, 2] * b[:, 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def assign(cost, feasible):
    big = 1e6
    c = np.where(feasible, cost, big)
    rows, cols = linear_sum_assignment(c)
    return [(r, k) for r, k in zip(rows, cols) if feasible[r, k]]


def run_iou(frames, gate, coast):
    tracks = []  # [id, box(4), missing]
    next_id = 1
    out = []
    for fi, det in enumerate(frames, start=1):
        boxes = np.array([t[1] for t in tracks]).reshape(-1, 4)
        ious = iou_matrix(boxes, det[:, :4])
        matches = assign(1 - ious, ious >= gate) if len(tracks) and len(det) else []
        used = set()
        for r, k in matches:
            tracks[r][1] = det[k, :4].copy()
            tracks[r][2] = 0
            used.add(k)
            out.append((fi, tracks[r][0], *det[k, :4], det[k, 4]))
        matched = {r for r, _ in matches}
        for r, t in enumerate(tracks):
            if r not in matched:
                t[2] += 1
        tracks = [t for t in tracks if t[2] <= coast]
        for k in range(len(det)):
            if k not in used:
                tracks.append([next_id, det[k, :4].copy(), 0])
                out.append((fi, next_id, *det[k, :4], det[k, 4]))
                next_id += 1
    return out


F = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
Q = np.eye(4) * 0.01
R = np.eye(2)
P0 = np.diag([10.0, 10.0, 1000.0, 1000.0])


def run_paper(frames, coast):
    tracks = []  # dict(id, x, P, size, missing)
    next_id = 1
    out = []
    for fi, det in enumerate(frames, start=1):
        prev = []
        for t in tracks:
            prev.append([t["x"][0] - t["size"][0] / 2, t["x"][1] - t["size"][1] / 2, *t["size"]])
            t["x"] = F @ t["x"]
            t["P"] = F @ t["P"] @ F.T + Q
        n, m = len(tracks), len(det)
        matches = []
        if n and m:
            ious = iou_matrix(np.array(prev), det[:, :4])
            centers = det[:, :2] + det[:, 2:4] / 2
            d2 = np.zeros((n, m))
            for i, t in enumerate(tracks):
                s_inv = np.linalg.inv(H @ t["P"] @ H.T + R)
                y = centers - t["x"][:2]
                d2[i] = np.einsum("ij,jk,ik->i", y, s_inv, y)
            cost = 0.7 * (1 - ious) + 0.3 * np.minimum(np.sqrt(d2 / 9.21), 1)
            matches = assign(cost, (ious >= 0.5) & (d2 <= 9.21))
        used = set()
        for r, k in matches:
            t = tracks[r]
            z = det[k, :2] + det[k, 2:4] / 2
            s = H @ t["P"] @ H.T + R
            gain = t["P"] @ H.T @ np.linalg.inv(s)
            t["x"] = t["x"] + gain @ (z - H @ t["x"])
            t["P"] = (np.eye(4) - gain @ H) @ t["P"]
            t["size"] = det[k, 2:4].copy()
            t["missing"] = 0
            used.add(k)
            c = t["x"][:2]
            out.append((fi, t["id"], c[0] - t["size"][0] / 2, c[1] - t["size"][1] / 2, *t["size"], det[k, 4]))
        matched = {r for r, _ in matches}
        for r, t in enumerate(tracks):
            if r not in matched:
                t["missing"] += 1
        tracks = [t for t in tracks if t["missing"] <= coast]
        for k in range(m):
            if k not in used:
                c = det[k, :2] + det[k, 2:4] / 2
                tracks.append(dict(id=next_id, x=np.array([c[0], c[1], 0.0, 0.0]), P=P0.copy(),
                                   size=det[k, 2:4].copy(), missing=0))
                out.append((fi, next_id, *det[k, :4], det[k, 4]))
                next_id += 1
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("det")
    ap.add_argument("out")
    ap.add_argument("--mode", choices=["iou", "paper"], required=True)
    ap.add_argument("--coast", type=int)
    ap.add_argument("--gate", type=float, default=0.3)
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    frames = load(a.det)
    t0 = time.perf_counter()
    for _ in range(max(1, a.repeat)):
        if a.mode == "iou":
            out = run_iou(frames, a.gate, 5 if a.coast is None else a.coast)
        else:
            out = run_paper(frames, 10 if a.coast is None else a.coast)
    dt = (time.perf_counter() - t0) / max(1, a.repeat)
    with open(a.out, "w") as f:
        for r in out:
            f.write("%d,%d,%.2f,%.2f,%.2f,%.2f,%.3f,-1,-1,-1\n" % r)
    print(f"{a.mode}: {len(frames)} frames, {len(out)} rows, {dt * 1000:.2f} ms per run", file=sys.stderr)


if __name__ == "__main__":
    main()
