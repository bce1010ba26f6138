#!/usr/bin/env python3
"""Fits the `calibrated` refinement confidence's shipped model (core/src/gate.rs).

Reads `timtam eval --json` reports of surveys with ground truth, takes every query's
fit features (`results[].fit`) and whether its best fit lies within 10 cm of the truth,
and fits a logistic model on the features' inputs (fits whose basin stands out at
neither level are left out: their confidence is 0 by rule) (the same transform as
`FitFeatures::inputs`) by Newton's method with a light ridge penalty. Prints the
constants to paste into gate.rs, the fit's reliability (predicted against
observed, in ten bins) and, with `--holdout PATTERN`, the same for the reports whose
path contains PATTERN after fitting on the others.

    python3 scripts/calibrate_confidence.py eval/*.json [--holdout -8-]

Needs numpy only.
"""

import json
import math
import sys

import numpy as np

SUCCESS_M = 0.10
RIDGE = 1e-3


def inputs(fit):
    ln = lambda x: math.log1p(max(x, 0.0))
    return [
        fit["ratio"],
        ln(fit["margin_sigmas"]),
        ln(fit["depth_sigmas"]),
        fit["full_margin"],
        fit["overlap"],
        ln(100.0 * fit["sharpness"]),
        fit["search_cells"],
    ]


def load(paths):
    rows = []
    for path in paths:
        with open(path) as f:
            report = json.load(f)
        for r in report.get("results", []):
            gt, refined, fit = r.get("gt"), r.get("refined"), r.get("fit")
            if gt is None or fit is None or r.get("score") is None:
                continue
            # No basin stands out at either level: the confidence is 0 by rule.
            if fit["ratio"] <= 1e-9 and fit["full_margin"] <= 1e-9:
                continue
            error = math.hypot(refined[0] - gt[0], refined[1] - gt[1])
            rows.append((path, inputs(fit), error < SUCCESS_M))
    return rows


def fit_logistic(x, y):
    x1 = np.hstack([x, np.ones((len(x), 1))])
    w = np.zeros(x1.shape[1])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-(x1 @ w)))
        g = x1.T @ (p - y) + RIDGE * np.r_[w[:-1], 0.0]
        h = (x1 * (p * (1 - p))[:, None]).T @ x1 + RIDGE * np.eye(len(w))
        step = np.linalg.solve(h, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w[:-1], w[-1]


def predict(x, weights, bias):
    return 1.0 / (1.0 + np.exp(-(x @ weights + bias)))


def reliability(p, y, label):
    print(f"{label}: {len(y)} queries, {int(y.sum())} within {SUCCESS_M} m")
    print("  predicted   observed   queries")
    for lo in np.arange(0.0, 1.0, 0.1):
        sel = (p >= lo) & (p < lo + 0.1 + (1e-9 if lo >= 0.9 else 0))
        if sel.sum():
            print(f"  {lo:.1f}-{lo + 0.1:.1f}     {y[sel].mean():.3f}      {int(sel.sum())}")
    order = np.argsort(-p)
    pos, neg = y.sum(), len(y) - y.sum()
    if pos and neg:
        # Mann-Whitney AUC.
        ranks = np.empty(len(p))
        ranks[np.argsort(p)] = np.arange(1, len(p) + 1)
        auc = (ranks[y == 1].sum() - pos * (pos + 1) / 2) / (pos * neg)
        print(f"  AUC {auc:.3f}")
    for t in (0.5, 0.8, 0.9, 0.95):
        applied = p >= t
        wrong = int((applied & (y == 0)).sum())
        print(f"  threshold {t}: {int(applied.sum())} applied, {wrong} of them wrong, "
              f"{int((applied & (y == 1)).sum())} of {int(pos)} right fits applied")
    del order


def main(argv):
    holdout = None
    paths = []
    it = iter(argv)
    for a in it:
        if a == "--holdout":
            holdout = next(it)
        else:
            paths.append(a)
    rows = load(paths)
    if not rows:
        sys.exit("no results with ground truth and fit features")
    x = np.array([r[1] for r in rows])
    y = np.array([1.0 if r[2] else 0.0 for r in rows])
    if holdout:
        test = np.array([holdout in r[0] for r in rows])
        w, b = fit_logistic(x[~test], y[~test])
        reliability(predict(x[~test], w, b), y[~test], "training reports")
        reliability(predict(x[test], w, b), y[test], f"held-out reports ({holdout})")
    w, b = fit_logistic(x, y)
    reliability(predict(x, w, b), y, "all reports")
    # `ConfidenceModel::SHIPPED` in core/src/gate.rs.
    print("weights: [" + ", ".join(f"{v:.4}" for v in w) + "],")
    print(f"bias: {b:.4},")


if __name__ == "__main__":
    main(sys.argv[1:])
