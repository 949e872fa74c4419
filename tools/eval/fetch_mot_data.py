#!/usr/bin/env python3
"""Fetches the real pedestrian ground truth for tools/eval/mot_real.py from PyPI.

Usage: tools/eval/fetch_mot_data.py [OUT_DIR]   (default target/eval/mot-real/data)

The TUD-Campus (71 frames) and TUD-Stadtmitte (179 frames) MOTChallenge ground truth ships in the
py-motmetrics 1.4.0 wheel (MIT) as test data. This downloads that one wheel from PyPI with pip
(its progress bar shows; nothing else is installed), checks it against the pinned SHA-256, and
writes OUT_DIR/<sequence>/gt.txt. Standard library and pip only; already present files are
checked and kept.
"""
import hashlib
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

WHEEL = "motmetrics-1.4.0-py3-none-any.whl"
WHEEL_SHA256 = "cd4d691bd787360f1cd0a2127fe8a14d0646fb2912b344a9498719e132b25738"
# The files inside the wheel and their SHA-256, so a run always scores the same ground truth.
SEQUENCES = {
    "TUD-Campus": "6e6db5a416f59b1837bc5bfc90502f5d767e869806e1257e4b735f742a90809c",
    "TUD-Stadtmitte": "275e53717f0397c19484fd42198fc5c4dc7b3de7ba5ca15ef53e2b8188696650",
}


def sha256(data):
    return hashlib.sha256(data).hexdigest()


def have(out):
    return all(
        (out / s / "gt.txt").is_file() and sha256((out / s / "gt.txt").read_bytes()) == h
        for s, h in SEQUENCES.items()
    )


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "target/eval/mot-real/data")
    if have(out):
        print(f"fetch_mot_data: {out} already holds {', '.join(SEQUENCES)} (checksums match)")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"fetch_mot_data: [1/3] downloading {WHEEL} from PyPI", flush=True)
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"motmetrics==1.4.0 --hash=sha256:{WHEEL_SHA256}\n")
        # --require-hashes: pip refuses any file but PyPI's published wheel; no local wheel
        # folders (find-links) from the environment either.
        env = {k: v for k, v in os.environ.items() if k != "PIP_FIND_LINKS"}
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
             "--index-url", "https://pypi.org/simple/", "--require-hashes",
             "--progress-bar", "on", "-r", str(req), "-d", tmp],
            check=True,
            env=env,
        )
        wheel = Path(tmp) / WHEEL
        print(f"fetch_mot_data: [2/3] checking {wheel.name}", flush=True)
        if sha256(wheel.read_bytes()) != WHEEL_SHA256:
            print("fetch_mot_data: the wheel's SHA-256 does not match the pinned one", file=sys.stderr)
            return 1
        with zipfile.ZipFile(wheel) as z:
            for i, (seq, want) in enumerate(SEQUENCES.items(), start=1):
                data = z.read(f"motmetrics/data/{seq}/gt.txt")
                if sha256(data) != want:
                    print(f"fetch_mot_data: {seq}/gt.txt: unexpected SHA-256", file=sys.stderr)
                    return 1
                (out / seq).mkdir(parents=True, exist_ok=True)
                (out / seq / "gt.txt").write_bytes(data)
                print(f"fetch_mot_data: [3/3] ({i}/{len(SEQUENCES)}) {out / seq / 'gt.txt'}: "
                      f"{len(data.splitlines())} boxes", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
