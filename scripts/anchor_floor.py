#!/usr/bin/env python3
"""The reference pose error a survey's anchors leave even for an exact map.

Reads a simulated survey (`frames.csv` with `gt_*` columns, `anchors.csv`, surveyed
poses in `frames.csv`), cuts its reference frames into pieces (a level's frames in
time order, cut where the truth jumps more than 1.5 m: a gallery driven without
frames), moves each piece's true poses rigidly onto its anchors by weighted least
squares with the pose solve's anchor sigmas (5 mm, 0.17° unless given), and prints
each piece's and the whole survey's error. No registration can take the reference
poses nearer the truth than this: what is left is the anchors' own error. With
`--map MAP`, also the map's own error, and its shape's error (each piece of its
`reference_poses.csv` moved rigidly onto the truth: what the anchors cannot explain).

    python3 scripts/anchor_floor.py SURVEY [--map MAP] [--sigma-m 0.005] [--sigma-rad 0.003]

Needs numpy only.
"""

import argparse
import csv
import math
import os

import numpy as np

JUMP_M = 1.5


def read_csv(path):
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError as e:
        raise SystemExit(f"{path}: {e.strerror}")


def pieces_of(references, truth):
    pieces, current, previous = [], [], None
    for r in references:
        p = truth[r["frame_id"]][:2]
        if previous is not None and (
            r["level"] != previous[0] or math.dist(p, previous[1]) > JUMP_M
        ):
            pieces.append(current)
            current = []
        current.append(r["frame_id"])
        previous = (r["level"], p)
    if current:
        pieces.append(current)
    return pieces


def rigid_onto_anchors(ids, truth, anchors, sigma_m, sigma_rad):
    """Errors of the piece's truth moved (small rotation about its centre) onto its anchors."""
    centre = np.mean([truth[i][:2] for i in ids], axis=0)
    rows, rhs, weights = [], [], []
    for i in ids:
        if i not in anchors:
            continue
        (x, y, theta), (gx, gy, gt) = anchors[i], truth[i]
        dx, dy = gx - centre[0], gy - centre[1]
        rows += [[1, 0, -dy], [0, 1, dx]]
        rhs += [x - gx, y - gy]
        weights += [sigma_m**-2] * 2
        if theta is not None:
            rows.append([0, 0, 1])
            rhs.append(math.remainder(theta - gt, math.tau))
            weights.append(sigma_rad**-2)
    if not rows:
        return None
    a, b, w = np.array(rows, float), np.array(rhs), np.diag(weights)
    # Damped: a piece with one heading-free anchor keeps its true heading.
    tx, ty, omega = np.linalg.solve(a.T @ w @ a + 1e-6 * np.eye(3), a.T @ w @ b)
    errors = []
    for i in ids:
        dx, dy = truth[i][0] - centre[0], truth[i][1] - centre[1]
        errors.append(math.hypot(tx - omega * dy, ty + omega * dx))
    return errors


def shape_errors(ids, truth, estimate):
    """Errors of the piece's estimate after the best rigid move onto the truth."""
    g = np.array([truth[i][:2] for i in ids])
    e = np.array([estimate[i] for i in ids])
    gc, ec = g.mean(0), e.mean(0)
    u, _, vt = np.linalg.svd((e - ec).T @ (g - gc))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, d]) @ u.T
    moved = (r @ (e - ec).T).T + gc
    return list(np.hypot(*(moved - g).T))


def describe(errors):
    e = np.array(errors) * 1e3
    return f"{math.sqrt(np.mean(e * e)):.2f} mm RMS, {np.median(e):.2f} mm median, {e.max():.2f} mm max"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("survey")
    parser.add_argument("--map", help="a map folder built from the survey")
    parser.add_argument("--sigma-m", type=float, default=0.005)
    parser.add_argument("--sigma-rad", type=float, default=0.003)
    args = parser.parse_args()

    frames = read_csv(os.path.join(args.survey, "frames.csv"))
    if frames and "gt_x" not in frames[0]:
        raise SystemExit(f"{args.survey}/frames.csv: no ground truth (`gt_x`, `gt_y`, `gt_theta`)")
    references = [r for r in frames if r["role"] == "reference" and r.get("gt_x")]
    references.sort(key=lambda r: float(r["time_s"]))
    truth = {
        r["frame_id"]: (float(r["gt_x"]), float(r["gt_y"]), float(r["gt_theta"]))
        for r in references
    }
    heading = lambda v: float(v) if v else None
    anchors = {}
    for r in frames:
        if r["role"] == "reference" and r.get("x"):
            anchors[r["frame_id"]] = (float(r["x"]), float(r["y"]), heading(r["theta"]))
    anchors_csv = os.path.join(args.survey, "anchors.csv")
    if os.path.exists(anchors_csv):
        for r in read_csv(anchors_csv):
            anchors[r["frame_id"]] = (float(r["x"]), float(r["y"]), heading(r["theta"]))
    estimate = None
    if args.map:
        estimate = {
            r["frame_id"]: (float(r["x"]), float(r["y"]))
            for r in read_csv(os.path.join(args.map, "reference_poses.csv"))
        }

    floor, shape, total = [], [], []
    for ids in pieces_of(references, truth):
        errors = rigid_onto_anchors(ids, truth, anchors, args.sigma_m, args.sigma_rad)
        n_anchors = sum(1 for i in ids if i in anchors)
        line = f"{ids[0]}..{ids[-1]}: {len(ids)} frames, {n_anchors} anchors"
        if errors is None:
            print(f"{line}: no anchor")
            continue
        floor += errors
        line += f"; exact shape on the anchors {describe(errors)}"
        if estimate is not None and all(i in estimate for i in ids):
            shape += shape_errors(ids, truth, estimate)
            total += [math.dist(estimate[i], truth[i][:2]) for i in ids]
        print(line)
    if not floor:
        raise SystemExit("no anchored reference frame with ground truth")
    print(f"anchors' floor: {describe(floor)}")
    if total:
        print(f"map: {describe(total)}; its shape: {describe(shape)}")


if __name__ == "__main__":
    main()
