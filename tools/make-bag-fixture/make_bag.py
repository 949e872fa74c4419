#!/usr/bin/env python3
"""Writes a real RealSense .bag from simulator frames, with librealsense itself.

Input: a `pepper sim sequence` directory (color/NNNNNN.png RGB8, depth/NNNNNN.png 16-bit depth
units, intrinsics.json with RealSense field names). Output: a bag with a depth and a color
stream, the given intrinsics, identity depth-to-color extrinsics (the sim renders depth aligned
to color), optionally downscaled so that the committed fixture stays small.

librealsense's software_device + recorder writes the same rosbag layout a D435i recording has,
so the capture stage's `bag` backend plays it through the real librealsense path.

Usage: make_bag.py SEQUENCE_DIR OUT.bag [--frames N] [--scale 0.375]
Needs: pip install -r tools/make-bag-fixture/requirements.txt
"""
import argparse
import json
import os
import sys

import numpy as np
import pyrealsense2 as rs
from PIL import Image


def fnv1a64(data: bytes) -> int:
    # Vectorised FNV-1a would need numba; frames are small enough for a plain loop over 8 KiB
    # chunks of a numpy view.
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("sequence")
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--scale", type=float, default=0.5)
    args = ap.parse_args()

    with open(os.path.join(args.sequence, "intrinsics.json")) as f:
        k = json.load(f)
    w, h = int(round(k["width"] * args.scale)), int(round(k["height"] * args.scale))
    fps = int(k.get("fps", 30))
    depth_scale = float(k.get("depth_scale", 0.001))

    intr = rs.intrinsics()
    intr.width, intr.height = w, h
    intr.fx, intr.fy = k["fx"] * args.scale, k["fy"] * args.scale
    intr.ppx, intr.ppy = k["ppx"] * args.scale, k["ppy"] * args.scale
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = [float(c) for c in k["coeffs"]]

    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")

    dvs = rs.video_stream()
    dvs.type, dvs.index, dvs.uid = rs.stream.depth, 0, 0
    dvs.width, dvs.height, dvs.fps, dvs.bpp = w, h, fps, 2
    dvs.fmt, dvs.intrinsics = rs.format.z16, intr
    depth_profile = depth_sensor.add_video_stream(dvs)

    cvs = rs.video_stream()
    cvs.type, cvs.index, cvs.uid = rs.stream.color, 0, 1
    cvs.width, cvs.height, cvs.fps, cvs.bpp = w, h, fps, 3
    cvs.fmt, cvs.intrinsics = rs.format.rgb8, intr
    color_profile = color_sensor.add_video_stream(cvs)

    ext = rs.extrinsics()
    ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    ext.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, ext)

    depth_sensor.add_read_only_option(rs.option.depth_units, depth_scale)
    dev.register_info(rs.camera_info.name, "pepper-sim D435i (software device)")
    dev.register_info(rs.camera_info.serial_number, "000000000000")

    recorder = rs.recorder(args.out, dev, True)
    depth_q, color_q = rs.frame_queue(), rs.frame_queue()
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(depth_q)
    color_sensor.start(color_q)

    expect = {
        "width": w, "height": h, "fps": fps, "depth_scale": depth_scale,
        "fx": intr.fx, "fy": intr.fy, "ppx": intr.ppx, "ppy": intr.ppy, "coeffs": list(intr.coeffs),
        "model": "brown_conrady", "frames": [],
    }
    names = sorted(os.listdir(os.path.join(args.sequence, "color")))[: args.frames]
    if not names:
        print("no frames in", args.sequence, file=sys.stderr)
        return 1
    for i, name in enumerate(names):
        color = Image.open(os.path.join(args.sequence, "color", name)).convert("RGB")
        depth = Image.open(os.path.join(args.sequence, "depth", name))
        color = np.ascontiguousarray(np.asarray(color.resize((w, h), Image.BILINEAR), dtype=np.uint8))
        # Nearest keeps depth holes as holes and never blends foreground into background.
        depth = np.ascontiguousarray(np.asarray(depth.resize((w, h), Image.NEAREST)).astype(np.uint16))
        t_ms = i * 1000.0 / fps
        expect["frames"].append({
            "index": i, "timestamp_ms": t_ms,
            "color_fnv1a64": fnv1a64(color.tobytes()),
            "depth_fnv1a64": fnv1a64(depth.astype("<u2").tobytes()),
            "depth_nonzero": int((depth > 0).sum()),
        })
        for sensor, profile, data, bpp in (
            (depth_sensor, depth_profile, depth, 2),
            (color_sensor, color_profile, color, 3),
        ):
            f = rs.software_video_frame()
            f.pixels = data
            f.bpp = bpp
            f.stride = w * bpp
            f.timestamp = t_ms
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = i + 1
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
        depth_q.wait_for_frame(1000)
        color_q.wait_for_frame(1000)
        print(f"[make-bag] frame {i + 1}/{len(names)}", file=sys.stderr)

    depth_sensor.stop()
    color_sensor.stop()
    depth_sensor.close()
    color_sensor.close()
    del recorder
    with open(args.out + ".expect.json", "w") as f:
        json.dump(expect, f, indent=1)
    print(f"[make-bag] wrote {args.out}: {len(names)} frames {w}x{h} @ {fps} FPS", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
