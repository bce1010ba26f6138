#!/usr/bin/env python3
"""The peer of `timtam build`'s registration: a chain of OpenCV ECC registrations.

What an engineer with OpenCV and SciPy would write to straighten a ceiling survey: each
reference frame's ceiling-plane patch around its camera (`cv2.remap` through the lens
model, `cv2.projectPoints` / `cv2.fisheye.projectPoints`), high-passed, registered to
the patches of the next two frames of its camera with `cv2.findTransformECC`
(Euclidean, coarse to fine on a pyramid, seeded by odometry), and every pose solved
from odometry, the registrations and the anchors with `scipy.optimize.least_squares`.
Prints the reference poses' error against the survey's ground truth, the registration
time per pair, and writes the poses as `reference_poses.csv` into `--out` when given.

    python3 scripts/ecc_chain.py SURVEY [--out DIR] [--resolution-m 0.005]
        [--patch-m 3.0 2.2] [--levels 3] [--highpass-px 60] [--next 2]
        [--anchor-sigma-m 0.005] [--anchor-sigma-rad 0.003]

Needs opencv-python-headless, numpy and scipy.
"""

import argparse
import csv
import json
import math
import os
import time

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def number(row, key):
    value = row.get(key, "")
    return float(value) if value not in ("", None) else None


class Camera:
    def __init__(self, c, resolution_m, patch_m):
        self.h = c["ceiling_distance_m"]
        self.k = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], float)
        self.model = c["model"]
        d = list(c.get("distortion", []))
        self.d = np.array(d + [0.0] * ((4 if self.model == "fisheye" else 5) - len(d)), float)
        m = c.get("mount", {})
        self.mount = (m.get("x", 0.0), m.get("y", 0.0), m.get("theta", 0.0))
        # Patch pixel (col, row) sees the ceiling point (forward, left) = r (col - c0, row - r0).
        cols, rows = int(round(patch_m[0] / resolution_m)), int(round(patch_m[1] / resolution_m))
        self.size = (cols, rows)
        self.centre = ((cols - 1) / 2, (rows - 1) / 2)
        grid_c, grid_r = np.meshgrid(np.arange(cols), np.arange(rows))
        forward = (grid_c - self.centre[0]) * resolution_m
        left = (grid_r - self.centre[1]) * resolution_m
        points = np.stack([forward / self.h, left / self.h, np.ones_like(forward)], -1).reshape(-1, 1, 3)
        if self.model == "fisheye":
            pixels, _ = cv2.fisheye.projectPoints(points, np.zeros(3), np.zeros(3), self.k, self.d)
        else:
            pixels, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), self.k, self.d)
        pixels = pixels.reshape(rows, cols, 2).astype(np.float32)
        self.map_x, self.map_y = pixels[..., 0], pixels[..., 1]
        inside = (
            (self.map_x >= 0) & (self.map_x <= c["width"] - 1)
            & (self.map_y >= 0) & (self.map_y <= c["height"] - 1)
        )
        self.mask = inside.astype(np.uint8)


def compose(a, b):
    x, y, t = a
    c, s = math.cos(t), math.sin(t)
    return (x + c * b[0] - s * b[1], y + s * b[0] + c * b[1], t + b[2])


def inverse(a):
    x, y, t = a
    c, s = math.cos(t), math.sin(t)
    return (-c * x - s * y, s * x - c * y, -t)


def between(a, b):
    return compose(inverse(a), b)


def patch_of(survey, row, camera, highpass_px):
    image = cv2.imread(os.path.join(survey, row["image"]), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise SystemExit(f"{survey}/{row['image']}: cannot be read")
    patch = cv2.remap(image.astype(np.float32), camera.map_x, camera.map_y, cv2.INTER_LINEAR)
    sigma = highpass_px / 6.0
    patch = patch - cv2.GaussianBlur(patch, (0, 0), sigma)
    return patch.astype(np.float32)


def ecc(template, image, mask, guess_px, levels):
    """The Euclidean warp (2x3, template pixel -> image pixel), coarse to fine."""
    warp = guess_px.astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
    pyramid = [(template, image, mask)]
    for _ in range(levels - 1):
        t, i, m = pyramid[-1]
        pyramid.append((cv2.pyrDown(t), cv2.pyrDown(i), cv2.resize(m, (t.shape[1] // 2 + t.shape[1] % 2, t.shape[0] // 2 + t.shape[0] % 2), interpolation=cv2.INTER_NEAREST)))
    scale = 2.0 ** (levels - 1)
    warp[:, 2] /= scale
    for level in reversed(range(levels)):
        t, i, m = pyramid[level]
        _, warp = cv2.findTransformECC(t, i, warp, cv2.MOTION_EUCLIDEAN, criteria, m, 5)
        if level:
            warp[:, 2] *= 2.0
    return warp


def main():
    cv2.setNumThreads(1)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("survey")
    parser.add_argument("--out")
    parser.add_argument("--resolution-m", type=float, default=0.005)
    parser.add_argument("--patch-m", type=float, nargs=2, default=[3.0, 2.2])
    parser.add_argument("--levels", type=int, default=3)
    parser.add_argument("--highpass-px", type=float, default=60.0)
    parser.add_argument("--next", type=int, default=2)
    parser.add_argument("--anchor-sigma-m", type=float, default=0.005)
    parser.add_argument("--anchor-sigma-rad", type=float, default=0.003)
    args = parser.parse_args()
    r = args.resolution_m
    with open(os.path.join(args.survey, "survey.json")) as f:
        manifest = json.load(f)
    cameras = {c["id"]: Camera(c, r, args.patch_m) for c in manifest["cameras"]}
    frames = [f for f in read_csv(os.path.join(args.survey, "frames.csv")) if f["role"] == "reference"]
    frames.sort(key=lambda f: (f["camera"], float(f["time_s"] or 0)))
    index = {f["frame_id"]: k for k, f in enumerate(frames)}
    odom = [(number(f, "odom_x"), number(f, "odom_y"), number(f, "odom_theta")) for f in frames]
    anchors = []
    anchor_path = os.path.join(args.survey, "anchors.csv")
    if os.path.exists(anchor_path):
        for a in read_csv(anchor_path):
            if a["frame_id"] in index:
                anchors.append((index[a["frame_id"]], number(a, "x"), number(a, "y"), number(a, "theta")))

    # Registrations: each frame to its next `--next` of the same camera and level.
    edges, seconds, pairs = [], 0.0, 0
    patches = {}
    for k, f in enumerate(frames):
        camera = cameras[f["camera"]]
        for j in range(k + 1, min(k + 1 + args.next, len(frames))):
            g = frames[j]
            if g["camera"] != f["camera"] or g["level"] != f["level"]:
                break
            for n in (k, j):
                if n not in patches:
                    patches[n] = patch_of(args.survey, frames[n], camera, args.highpass_px)
            start = time.perf_counter()
            mount = camera.mount
            # Camera b in camera a's axes, from odometry.
            cam_a = compose(odom[k], mount)
            cam_b = compose(odom[j], mount)
            a_from_b = between(cam_a, cam_b)
            # Template a's pixel p (a's axes p_a = r (p - c)) shows the point b sees at
            # p_b = b_from_a p_a: the warp template(a) -> image(b) in pixels.
            b_from_a = inverse(a_from_b)
            c, s = math.cos(b_from_a[2]), math.sin(b_from_a[2])
            rot = np.array([[c, -s], [s, c]])
            centre = np.array(camera.centre)
            t = rot @ (-centre) + np.array(b_from_a[:2]) / r + centre
            guess = np.hstack([rot, t[:, None]])
            pairs += 1
            try:
                warp = ecc(patches[k], patches[j], camera.mask, guess, args.levels)
            except cv2.error:
                seconds += time.perf_counter() - start
                continue
            seconds += time.perf_counter() - start
            theta = math.atan2(warp[1, 0], warp[0, 0])
            rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
            b_from_a_px = warp[:, 2] - centre + rot @ centre
            b_from_a = (b_from_a_px[0] * r, b_from_a_px[1] * r, theta)
            a_from_b = inverse(b_from_a)
            # As vehicles: mount · (a_from_b) · mount⁻¹.
            vehicle = compose(compose(mount, a_from_b), inverse(mount))
            edges.append((k, j, vehicle))
        for n in [n for n in patches if n < k]:
            del patches[n]

    # The pose solve: odometry (2 cm + 2 % of the step, 0.5 mrad + 1 % of the turn),
    # registrations (0.5 mm, 0.05 mrad) and anchors (as `timtam build` weighs them by
    # default, 5 mm and 3 mrad; `--anchor-sigma-m 0.0001` for exact anchors).
    n = len(frames)
    start_poses = np.array(odom, float)
    if anchors:
        first = anchors[0]
        shift = compose((first[1], first[2], first[3] or 0.0), inverse(odom[first[0]]))
        start_poses = np.array([compose(shift, o) for o in odom])
    odo = []
    for k in range(n - 1):
        if frames[k]["camera"] == frames[k + 1]["camera"]:
            step = between(odom[k], odom[k + 1])
            odo.append((k, k + 1, step, 0.02 + 0.02 * math.hypot(step[0], step[1]), 5e-4 + 0.01 * abs(step[2])))
    relative = [(a, b, z, 5e-4, 5e-5) for a, b, z in edges] + odo
    sigma_m, sigma_rad = args.anchor_sigma_m, args.anchor_sigma_rad

    def residuals(p):
        poses = p.reshape(n, 3)
        out = []
        for a, b, z, sm, sr in relative:
            rel = between(poses[a], poses[b])
            out += [(rel[0] - z[0]) / sm, (rel[1] - z[1]) / sm, math.remainder(rel[2] - z[2], math.tau) / sr]
        for k, x, y, t in anchors:
            out += [(poses[k][0] - x) / sigma_m, (poses[k][1] - y) / sigma_m]
            if t is not None:
                out.append(math.remainder(poses[k][2] - t, math.tau) / sigma_rad)
        return np.array(out)

    anchor_rows = sum(2 + (t is not None) for *_, t in anchors)
    sparsity = lil_matrix((3 * len(relative) + anchor_rows, 3 * n), dtype=int)
    row = 0
    for a, b, *_ in relative:
        sparsity[row:row + 3, 3 * a:3 * a + 3] = 1
        sparsity[row:row + 3, 3 * b:3 * b + 3] = 1
        row += 3
    for k, _, _, t in anchors:
        rows = 2 + (t is not None)
        sparsity[row:row + rows, 3 * k:3 * k + 3] = 1
        row += rows
    solved = least_squares(residuals, start_poses.ravel(), jac_sparsity=sparsity, x_scale="jac", method="trf")
    poses = solved.x.reshape(n, 3)

    errors = []
    for f, p in zip(frames, poses):
        gx, gy = number(f, "gt_x"), number(f, "gt_y")
        if gx is not None:
            errors.append(math.hypot(p[0] - gx, p[1] - gy))
    print(
        f"{len(edges)} of {pairs} pairs registered, {1e3 * seconds / max(pairs, 1):.1f} ms a pair on one thread"
    )
    if errors:
        e = np.array(errors) * 1e3
        print(
            f"reference poses against ground truth: {math.sqrt(np.mean(e ** 2)):.2f} mm RMS, "
            f"{np.median(e):.2f} mm median, {e.max():.2f} mm max ({len(e)} frames)"
        )
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "reference_poses.csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame_id", "x", "y", "theta"])
            for fr, p in zip(frames, poses):
                w.writerow([fr["frame_id"], f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.8f}"])


if __name__ == "__main__":
    main()
