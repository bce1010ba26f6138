#!/usr/bin/env python3
"""Makes a survey's query frames harder, the way a real drive does, with OpenCV.

Copies SURVEY to OUT and rewrites every query frame's image:
- motion blur of `--blur-m` metres on the back along the camera's forward axis
  (image u, spec 2), a line kernel as long as that distance in pixels at the ceiling
  distance of the frame's camera;
- a changed day: the exposure's gain (`--gain`), a lamp that lights one side of the
  frame more than the other (`--lamp`, the ratio across the width), and dust: small
  dark specks on the lens (`--dust`, the fraction of pixels), fixed per camera.
Reference frames are left alone, so the map is the one the first day made.

    python3 scripts/harsh_queries.py SURVEY OUT --blur-m 0.025 --gain 1.3 --lamp 0.3 --dust 0.002

Needs numpy and opencv-python.
"""

import argparse
import csv
import json
import pathlib
import shutil
import sys

import cv2
import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("survey", type=pathlib.Path)
    ap.add_argument("out", type=pathlib.Path)
    ap.add_argument("--blur-m", type=float, default=0.025)
    ap.add_argument("--gain", type=float, default=1.3)
    ap.add_argument("--lamp", type=float, default=0.3)
    ap.add_argument("--dust", type=float, default=0.002)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    shutil.copytree(args.survey, args.out)
    manifest = json.loads((args.out / "survey.json").read_text())
    cameras = {c["id"]: c for c in manifest["cameras"]}
    rng = np.random.default_rng(args.seed)
    dust = {}
    for cid, c in cameras.items():
        w, h = c["width"], c["height"]
        mask = np.ones((h, w), np.float32)
        for _ in range(int(args.dust * w * h / 20) + 1):
            x, y = rng.integers(0, w), rng.integers(0, h)
            cv2.circle(mask, (int(x), int(y)), int(rng.integers(1, 4)), 0.55, -1)
        dust[cid] = cv2.GaussianBlur(mask, (0, 0), 1.0)
    written = 0
    with open(args.out / "frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["role"] != "query":
                continue
            c = cameras[row["camera"]]
            path = args.out / row["image"]
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                sys.exit(f"{path}: cannot read the image")
            # Metres on the back per pixel at the image centre: distance / focal length.
            m_per_px = c["ceiling_distance_m"] / c["fx"]
            length = max(1, int(round(args.blur_m / m_per_px)))
            kernel = np.zeros((1, length), np.float32)
            kernel[0, :] = 1.0 / length
            out = cv2.filter2D(img.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)
            h, w = out.shape
            lamp = np.linspace(1.0 - args.lamp / 2, 1.0 + args.lamp / 2, w, dtype=np.float32)
            out = out * args.gain * lamp[None, :] * dust[row["camera"]]
            out = np.clip(out, 0, 255).astype(np.uint8)
            if not cv2.imwrite(str(path), out):
                sys.exit(f"{path}: cannot write the image")
            written += 1
    print(f"{args.out}: {written} query frames made harder")


if __name__ == "__main__":
    main()
