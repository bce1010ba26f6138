#!/usr/bin/env python3
"""The mine plan and grid with the ecosystem's own tools: ezdxf writes and reads the
DXF, NumPy fits the survey-to-grid similarity, shapely measures the distances.

    plan_peer.py make SURVEY        control.csv, plan.dxf and plan.json into SURVEY: the
                                    survey's true route as each level's centreline
                                    (offset by a known wave), in a rotated, offset mine
                                    grid with seven-digit northings
    plan_peer.py check MAP SURVEY   plan-check's figures computed independently
    plan_peer.py readback FILE.dxf [MAP SURVEY]
                                    what ezdxf reads of timtam export-dxf's drawing (and
                                    how far its trajectory's vertices lie from the map's
                                    reference poses taken into the grid by NumPy's fit)

Each prints one JSON object.
"""

import csv
import json
import math
import sys
from pathlib import Path

import ezdxf
import numpy as np
from shapely.geometry import LineString, MultiLineString, Point

# The grid the plan is drawn in: survey -> grid.
ROTATION = 0.6135
SCALE = 1.00025
E0, N0 = 478_123.456, 7_012_345.678
# The centreline as drawn runs off the true route by this wave (metres, metres).
WAVE_AMPLITUDE, WAVE_LENGTH = 0.12, 9.0


def to_grid(x, y):
    c, s = math.cos(ROTATION), math.sin(ROTATION)
    return SCALE * (c * x - s * y) + E0, SCALE * (s * x + c * y) + N0


def frames(survey):
    with open(Path(survey) / "frames.csv", newline="") as f:
        return list(csv.DictReader(f))


def make(survey):
    survey = Path(survey)
    rows = [r for r in frames(survey) if r["role"] == "reference"]
    rows.sort(key=lambda r: float(r["time_s"]))
    by_level = {}
    for r in rows:
        by_level.setdefault(r["level"] or None, []).append(
            (float(r["gt_x"]), float(r["gt_y"]))
        )
    # Control points: five true positions spread over the survey, with millimetres
    # of survey error in the grid.
    rng = np.random.default_rng(7)
    picks = [rows[int(i)] for i in np.linspace(0, len(rows) - 1, 5)]
    with open(survey / "control.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point_id", "x", "y", "grid_e", "grid_n", "grid_z", "level"])
        for k, r in enumerate(picks):
            x, y = float(r["gt_x"]), float(r["gt_y"])
            e, n = to_grid(x, y)
            de, dn = rng.normal(0.0, 0.002, 2)
            w.writerow([f"CP{k + 1}", x, y, f"{e + de:.4f}", f"{n + dn:.4f}", "-312.5", r["level"]])

    doc = ezdxf.new("R2013")
    doc.header["$INSUNITS"] = 6
    msp = doc.modelspace()
    layers = {}
    for level, points in by_level.items():
        name = f"{level or 'MINE'}_CL"
        wall = f"{level or 'MINE'}_WALLS"
        doc.layers.add(name)
        doc.layers.add(wall)
        layers[name] = {"kind": "centreline", "level": level}
        layers[wall] = {"kind": "wall", "level": level}
        # Every fourth true position, moved sideways by the wave.
        route = points[::4] + [points[-1]]
        drawn = []
        along = 0.0
        for i, (x, y) in enumerate(route):
            if i:
                along += math.hypot(x - route[i - 1][0], y - route[i - 1][1])
            a = route[min(i + 1, len(route) - 1)]
            b = route[max(i - 1, 0)]
            h = math.atan2(a[1] - b[1], a[0] - b[0])
            off = WAVE_AMPLITUDE * math.sin(2 * math.pi * along / WAVE_LENGTH)
            drawn.append(to_grid(x - off * math.sin(h), y + off * math.cos(h)))
        half = len(drawn) // 2
        # The first half as an LWPOLYLINE, the second as a 3-D POLYLINE with heights,
        # the joint between them as a LINE inside a block INSERTed on the layer.
        msp.add_lwpolyline(drawn[: half + 1], dxfattribs={"layer": name})
        msp.add_polyline3d(
            [(e, n, -312.5 - 0.01 * i) for i, (e, n) in enumerate(drawn[half + 1 :])],
            dxfattribs={"layer": name},
        )
        block = doc.blocks.new(name=f"JOINT_{name}", base_point=(0, 0))
        (e0, n0), (e1, n1) = drawn[half], drawn[half + 1]
        block.add_line((0, 0), (e1 - e0, n1 - n0), dxfattribs={"layer": "0"})
        msp.add_blockref(f"JOINT_{name}", (e0, n0), dxfattribs={"layer": name})
        # Walls 2.5 m either side of the first stretch, an arc and a circle on them.
        line = LineString(drawn)
        for side in (-2.5, 2.5):
            off = line.offset_curve(side)
            if not off.is_empty and off.geom_type == "LineString":
                msp.add_lwpolyline(list(off.coords), dxfattribs={"layer": wall})
        msp.add_arc(drawn[0], radius=3.0, start_angle=30, end_angle=120, dxfattribs={"layer": wall})
        msp.add_circle(drawn[-1], radius=1.5, dxfattribs={"layer": wall})
    doc.layers.add("TEXTS")
    msp.add_text("DRIFT 1", dxfattribs={"layer": "TEXTS", "height": 0.5}).set_placement(
        to_grid(float(rows[0]["gt_x"]), float(rows[0]["gt_y"]))
    )
    msp.add_mtext("planned 2026", dxfattribs={"layer": "TEXTS"})
    doc.layers.add("EMPTY_LAYER")
    doc.saveas(survey / "plan.dxf")
    with open(survey / "plan.json", "w") as f:
        json.dump({"layers": layers}, f, indent=2)
    print(json.dumps({"layers": layers, "control": len(picks)}))


def read_control(survey):
    with open(Path(survey) / "control.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    src = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    dst = np.array([[float(r["grid_e"]), float(r["grid_n"])] for r in rows])
    return [r["point_id"] for r in rows], src, dst


def fit_similarity(src, dst):
    """Least squares e = a x - b y + c, n = b x + a y + d, as a linear system."""
    n = len(src)
    A = np.zeros((2 * n, 4))
    rhs = np.zeros(2 * n)
    ms, md = src.mean(0), dst.mean(0)
    s, d = src - ms, dst - md
    A[0::2] = np.column_stack([s[:, 0], -s[:, 1], np.ones(n), np.zeros(n)])
    A[1::2] = np.column_stack([s[:, 1], s[:, 0], np.zeros(n), np.ones(n)])
    rhs[0::2], rhs[1::2] = d[:, 0], d[:, 1]
    (a, b, c, dd), *_ = np.linalg.lstsq(A, rhs, rcond=None)

    def apply(p):
        q = np.asarray(p) - ms
        return np.column_stack(
            [a * q[:, 0] - b * q[:, 1] + c + md[0], b * q[:, 0] + a * q[:, 1] + dd + md[1]]
        )

    return apply, math.hypot(a, b), math.atan2(b, a)


def centrelines(plan_path, kinds):
    doc = ezdxf.readfile(plan_path)
    lines = {}
    for e in doc.modelspace():
        layer = e.dxf.layer
        spec = kinds.get(layer)
        if not spec or spec["kind"] != "centreline":
            continue
        if e.dxftype() == "INSERT":
            parts = [v for v in e.virtual_entities()]
        else:
            parts = [e]
        for p in parts:
            if p.dxftype() == "LINE":
                pts = [(p.dxf.start.x, p.dxf.start.y), (p.dxf.end.x, p.dxf.end.y)]
            elif p.dxftype() == "LWPOLYLINE":
                pts = [(x, y) for x, y, *_ in p.get_points()]
            elif p.dxftype() == "POLYLINE":
                pts = [(v.dxf.location.x, v.dxf.location.y) for v in p.vertices]
            else:
                continue
            lines.setdefault(spec["level"], []).append(LineString(pts))
    return {k: MultiLineString(v) for k, v in lines.items()}


def check(map_dir, survey):
    map_dir, survey = Path(map_dir), Path(survey)
    ids, src, dst = read_control(survey)
    apply, scale, rotation = fit_similarity(src, dst)
    residuals = np.hypot(*(apply(src) - dst).T)
    kinds = json.loads((survey / "plan.json").read_text())["layers"]
    lines = centrelines(survey / "plan.dxf", kinds)
    level = {r["frame_id"]: r["level"] or None for r in frames(survey)}
    with open(map_dir / "reference_poses.csv", newline="") as f:
        poses = list(csv.DictReader(f))
    xy = np.array([[float(p["x"]), float(p["y"])] for p in poses])
    grid = apply(xy)
    per_level = {}
    for p, (e, n) in zip(poses, grid):
        lv = level[p["frame_id"]]
        d = lines[lv].distance(Point(e, n))
        per_level.setdefault(lv, []).append(d)
    every = np.concatenate([np.array(v) for v in per_level.values()])
    print(
        json.dumps(
            {
                "scale": scale,
                "rotation_rad": rotation,
                "control": dict(zip(ids, residuals.tolist())),
                "frames": int(every.size),
                "rmse_m": float(np.sqrt(np.mean(every**2))),
                "max_abs_offset_m": float(every.max()),
                "levels": {
                    str(k): {"frames": len(v), "rmse_m": float(np.sqrt(np.mean(np.square(v))))}
                    for k, v in per_level.items()
                },
            }
        )
    )


def readback(path, map_dir=None, survey=None):
    doc = ezdxf.readfile(path)
    auditor = doc.audit()
    msp = doc.modelspace()
    out = {
        "dxfversion": doc.dxfversion,
        "audit_errors": len(auditor.errors),
        "layers": sorted(l.dxf.name for l in doc.layers),
        "trajectories": [],
        "points": {},
        "texts": 0,
        "closed": {},
    }
    for e in msp:
        t = e.dxftype()
        layer = e.dxf.layer
        if t == "LWPOLYLINE" and layer == "TIMTAM_TRAJECTORY":
            out["trajectories"].append([[x, y] for x, y, *_ in e.get_points()])
        elif t == "LWPOLYLINE":
            out["closed"].setdefault(layer, []).append(bool(e.closed))
        elif t == "POINT":
            out["points"].setdefault(layer, 0)
            out["points"][layer] += 1
        elif t == "TEXT":
            out["texts"] += 1
    if map_dir:
        _, src, dst = read_control(survey)
        apply, _, _ = fit_similarity(src, dst)
        with open(Path(map_dir) / "reference_poses.csv", newline="") as f:
            poses = np.array([[float(p["x"]), float(p["y"])] for p in csv.DictReader(f)])
        expected = apply(poses)
        vertices = np.array([v for t in out["trajectories"] for v in t])
        nearest = [float(np.min(np.hypot(*(vertices - p).T))) for p in expected]
        out["vertices"] = int(len(vertices))
        out["poses"] = int(len(expected))
        out["max_vertex_error_m"] = max(nearest)
    out["trajectories"] = len(out["trajectories"])
    print(json.dumps(out))


if __name__ == "__main__":
    command, *args = sys.argv[1:]
    {"make": make, "check": check, "readback": readback}[command](*args)
