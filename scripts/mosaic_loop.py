#!/usr/bin/env python3
"""The peer of `timtam build`'s throughput: a plain OpenCV + NumPy mosaic loop.

What an engineer would write to mosaic a ceiling survey whose poses are known: each
reference frame decoded (`cv2.imread`), warped onto a 1 cm ceiling grid around its pose
in one `cv2.remap` (the lens through `cv2.projectPoints` / `cv2.fisheye.projectPoints`,
computed once per camera for a patch in camera axes, then turned and shifted per
frame with `cv2.warpAffine` of the coordinate maps), normalised by its local mean and
deviation (`cv2.boxFilter`), and accumulated into a NumPy mosaic (sum and count). The
poses are the survey's ground truth (`gt_x, gt_y, gt_theta`), so no registration is
done: this is the loop without the work that makes the map straight.

    python3 scripts/mosaic_loop.py SURVEY [--resolution-m 0.01] [--threads 1] [--out PNG]

Prints frames per second. Needs opencv-python-headless and numpy.
"""

import argparse
import csv
import json
import math
import os
import time

import cv2
import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("survey")
    parser.add_argument("--resolution-m", type=float, default=0.01)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--patch-px", type=int, default=21)
    parser.add_argument("--out", help="write the mosaic as a PNG")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    r = args.resolution_m
    with open(os.path.join(args.survey, "survey.json")) as f:
        cameras = {c["id"]: c for c in json.load(f)["cameras"]}
    with open(os.path.join(args.survey, "frames.csv"), newline="") as f:
        frames = [row for row in csv.DictReader(f) if row["role"] == "reference"]
    start = time.perf_counter()
    # Per camera: the camera pixel each ceiling point (forward, left) of a square patch
    # around it is seen at.
    lens = {}
    for cid, c in cameras.items():
        h = c["ceiling_distance_m"]
        k = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], float)
        d = np.array(c.get("distortion", []), float)
        half = 1.2 * h * max(c["width"] / c["fx"], c["height"] / c["fy"]) / 2
        n = int(2 * half / r)
        g = (np.arange(n) - n / 2 + 0.5) * r
        forward, left = np.meshgrid(g, g)
        points = np.stack([forward / h, left / h, np.ones_like(forward)], -1).reshape(-1, 1, 3)
        if c["model"] == "fisheye":
            px, _ = cv2.fisheye.projectPoints(points, np.zeros(3), np.zeros(3), k, d[:4])
        else:
            px, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), k, d)
        px = px.reshape(n, n, 2).astype(np.float32)
        lens[cid] = (px[..., 0].copy(), px[..., 1].copy(), n, c)
    poses = [(float(f["gt_x"]), float(f["gt_y"]), float(f["gt_theta"])) for f in frames]
    xs = [p[0] for p in poses]
    ys = [p[1] for p in poses]
    margin = max(l[2] for l in lens.values()) * r
    x0, y1 = min(xs) - margin, max(ys) + margin
    width = int((max(xs) + margin - x0) / r)
    height = int((y1 - (min(ys) - margin)) / r)
    total = np.zeros((height, width), np.float32)
    count = np.zeros((height, width), np.float32)
    for f, (x, y, theta) in zip(frames, poses):
        image = cv2.imread(os.path.join(args.survey, f["image"]), cv2.IMREAD_GRAYSCALE)
        if image is None:
            continue
        map_x, map_y, n, c = lens[f["camera"]]
        m = c.get("mount", {})
        cx = x + math.cos(theta) * m.get("x", 0) - math.sin(theta) * m.get("y", 0)
        cy = y + math.sin(theta) * m.get("x", 0) + math.cos(theta) * m.get("y", 0)
        ct = theta + m.get("theta", 0)
        # Mosaic pixel (col, row) is world (x0 + col r, y1 - row r); the patch pixel
        # (i, j) is camera (forward, left) = ((i - n/2) r, (j - n/2) r). The patch
        # around the camera in world-aligned axes: rotate the maps by the heading.
        col0 = int((cx - x0) / r - n / 2)
        row0 = int((y1 - cy) / r - n / 2)
        rot = cv2.getRotationMatrix2D((n / 2, n / 2), -math.degrees(ct), 1.0)
        # World-aligned patch pixel (a, b) looks up camera-axes patch pixel rot·(a, b):
        # the rows flip (north up).
        wx = cv2.warpAffine(map_x, rot, (n, n), flags=cv2.INTER_LINEAR, borderValue=-1)
        wy = cv2.warpAffine(map_y, rot, (n, n), flags=cv2.INTER_LINEAR, borderValue=-1)
        wx, wy = wx[::-1], wy[::-1]
        patch = cv2.remap(image, wx, wy, cv2.INTER_LINEAR, borderValue=0).astype(np.float32)
        valid = ((wx >= 0) & (wy >= 0)).astype(np.float32)
        k = (args.patch_px, args.patch_px)
        mean = cv2.boxFilter(patch, -1, k)
        var = cv2.boxFilter(patch * patch, -1, k) - mean * mean
        normalised = np.clip(128 + 32 * (patch - mean) / np.sqrt(np.maximum(var, 1.0)), 0, 255)
        rows = slice(max(row0, 0), min(row0 + n, height))
        cols = slice(max(col0, 0), min(col0 + n, width))
        pr = slice(rows.start - row0, rows.stop - row0)
        pc = slice(cols.start - col0, cols.stop - col0)
        total[rows, cols] += (normalised * valid)[pr, pc]
        count[rows, cols] += valid[pr, pc]
    mosaic = np.where(count > 0, total / np.maximum(count, 1), 0).astype(np.uint8)
    seconds = time.perf_counter() - start
    if args.out:
        cv2.imwrite(args.out, mosaic)
    print(
        f"{len(frames)} frames in {seconds:.2f} s: {len(frames) / seconds:.1f} frames/s "
        f"on {args.threads} thread(s), mosaic {mosaic.shape[1]}x{mosaic.shape[0]} px"
    )


if __name__ == "__main__":
    main()
