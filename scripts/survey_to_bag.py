#!/usr/bin/env python3
"""Writes a ROS 2 bag from a timtam survey log with the `rosbags` package's own writer
(MCAP or sqlite3 storage), the way a survey vehicle would have recorded it:

- the images on /camera/image_raw (sensor_msgs/msg/Image) or /camera/image/compressed
  (sensor_msgs/msg/CompressedImage, the survey's JPEG/PNG bytes as they are);
- /camera/camera_info (sensor_msgs/msg/CameraInfo) with the survey camera's K and D;
- /odom (nav_msgs/msg/Odometry, child frame base_link) at every image's stamp, and
  half-way between;
- /ground_truth (nav_msgs/msg/Odometry in the world frame) where the survey has it;
- /tf_static: base_link -> camera_optical from the camera's mount.

Faults for tests: --repeat N publishes each image N times 1/30 s apart (the vehicle
standing still), --encoding picks a raw encoding (including unsupported ones),
--swap-stamps I swaps the stamps of images I and I+1, --odom-gap A:B drops odometry
between seconds A and B, --no-camera-info, --tilt-deg tilts the camera forward.
--synthetic N writes N generated 640x480 mono8 frames instead (a bag of any size).

  python3 scripts/survey_to_bag.py assets/sample-survey /tmp/sample.mcap --images compressed
"""

import argparse
import csv
import json
import math
import pathlib
import random
import sys

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
Header = T["std_msgs/msg/Header"]
Time = T["builtin_interfaces/msg/Time"]


def stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns, frame):
    return Header(stamp=stamp(ns), frame_id=frame)


def quat_yaw(theta):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def odometry(ns, frame, child, x, y, theta):
    G = T
    pose = G["geometry_msgs/msg/Pose"](
        position=G["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=quat_yaw(theta)
    )
    twist = G["geometry_msgs/msg/Twist"](
        linear=G["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        angular=G["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
    )
    return G["nav_msgs/msg/Odometry"](
        header=header(ns, frame),
        child_frame_id=child,
        pose=G["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=G["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def camera_info(ns, cam, drop_model=None):
    model = {"pinhole": "plumb_bob", "fisheye": "equidistant"}[cam["model"]]
    if drop_model:
        model = drop_model
    k = [cam["fx"], 0.0, cam["cx"], 0.0, cam["fy"], cam["cy"], 0.0, 0.0, 1.0]
    p = [cam["fx"], 0.0, cam["cx"], 0.0, 0.0, cam["fy"], cam["cy"], 0.0, 0.0, 0.0, 1.0, 0.0]
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ns, "camera_optical"),
        height=cam["height"],
        width=cam["width"],
        distortion_model=model,
        d=np.array(cam.get("distortion", []), dtype=np.float64),
        k=np.array(k, dtype=np.float64),
        r=np.eye(3).flatten(),
        p=np.array(p, dtype=np.float64),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def tf_static(ns, mount, tilt_deg):
    G = T
    # base_link -> camera_optical: the optical frame's axes are timtam's camera axes
    # (x = image u = mount forward, y = image v = mount left, z = optical axis up),
    # yawed by the mount's theta, then tilted about the mount's left axis.
    half_yaw, half_tilt = mount["theta"] / 2, math.radians(tilt_deg) / 2
    qz = (math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw))  # (w, x, y, z)
    qy = (math.cos(half_tilt), 0.0, math.sin(half_tilt), 0.0)
    # Hamilton product qz * qy.
    aw, ax, ay, az = qz
    bw, bx, by, bz = qy
    q = (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )
    transform = G["geometry_msgs/msg/Transform"](
        translation=G["geometry_msgs/msg/Vector3"](x=mount["x"], y=mount["y"], z=1.1),
        rotation=G["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
    )
    ts = G["geometry_msgs/msg/TransformStamped"](
        header=header(ns, "base_link"), child_frame_id="camera_optical", transform=transform
    )
    return G["tf2_msgs/msg/TFMessage"](transforms=[ts])


def raw_image(ns, gray, encoding):
    h, w = gray.shape
    if encoding in ("mono8", "yuv422"):
        data, step = gray, w
    elif encoding == "mono16":
        data, step = (gray.astype(np.uint16) * 257).astype("<u2").view(np.uint8), 2 * w
    elif encoding in ("rgb8", "bgr8"):
        data, step = np.repeat(gray[:, :, None], 3, axis=2), 3 * w
    elif encoding in ("rgba8", "bgra8"):
        data = np.concatenate([np.repeat(gray[:, :, None], 3, axis=2), np.full((h, w, 1), 255, np.uint8)], axis=2)
        step = 4 * w
    else:
        raise SystemExit(f"unknown encoding {encoding}")
    return T["sensor_msgs/msg/Image"](
        header=header(ns, "camera_optical"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=np.ascontiguousarray(data).reshape(-1).view(np.uint8),
    )


class FoxgloveMcapWriter:
    """The `mcap` package's own writer (zstd-compressed chunks, summary and indexes),
    with the messages serialised by rosbags: a single .mcap file, as `ros2 bag record
    -s mcap` or Foxglove write them."""

    def __init__(self, path):
        from mcap.writer import CompressionType, Writer as McapWriter

        self.file = open(path, "wb")
        self.writer = McapWriter(self.file, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        self.writer.start(profile="ros2", library="survey_to_bag.py")
        self.schemas = {}

    def add_connection(self, topic, msgtype, typestore):
        if msgtype not in self.schemas:
            text, _ = typestore.generate_msgdef(msgtype, ros_version=2)
            self.schemas[msgtype] = self.writer.register_schema(
                name=msgtype, encoding="ros2msg", data=text.encode()
            )
        return self.writer.register_channel(topic=topic, message_encoding="cdr", schema_id=self.schemas[msgtype])

    def write(self, channel, ns, data):
        self.writer.add_message(channel_id=channel, log_time=ns, data=bytes(data), publish_time=ns)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.writer.finish()
        self.file.close()


def load_gray(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("L"), dtype=np.uint8)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("survey", nargs="?")
    ap.add_argument("out")
    ap.add_argument("--storage", choices=["mcap", "sqlite3", "mcap-zstd"], default="mcap",
                    help="rosbag2 folder with MCAP or sqlite3 storage (rosbags' writer), or one "
                    "zstd-chunked .mcap file (the mcap package's writer)")
    ap.add_argument("--images", choices=["raw", "compressed"], default="compressed")
    ap.add_argument("--encoding", default="mono8")
    ap.add_argument("--role", default="reference")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--swap-stamps", type=int, default=None)
    ap.add_argument("--odom-gap", default=None)
    ap.add_argument("--no-camera-info", action="store_true")
    ap.add_argument("--distortion-model", default=None)
    ap.add_argument("--tilt-deg", type=float, default=0.0)
    ap.add_argument("--synthetic", type=int, default=0)
    args = ap.parse_args()

    if args.synthetic:
        args.images = "raw"
    plugin = StoragePlugin.MCAP if args.storage == "mcap" else StoragePlugin.SQLITE3
    out = pathlib.Path(args.out)
    if args.storage == "mcap-zstd":
        opened = FoxgloveMcapWriter(out)
    else:
        opened = Writer(out, version=9, storage_plugin=plugin)
    with opened as writer:
        image_type = "sensor_msgs/msg/CompressedImage" if args.images == "compressed" else "sensor_msgs/msg/Image"
        image_topic = "/camera/image/compressed" if args.images == "compressed" else "/camera/image_raw"
        c_img = writer.add_connection(image_topic, image_type, typestore=TS)
        c_info = writer.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS)
        c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TS)
        c_gt = writer.add_connection("/ground_truth", "nav_msgs/msg/Odometry", typestore=TS)
        c_tf = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=TS)

        def put(conn, ns, msg, msgtype):
            writer.write(conn, ns, TS.serialize_cdr(msg, msgtype))

        if args.synthetic:
            cam = {"model": "pinhole", "fx": 300.0, "fy": 300.0, "cx": 319.5, "cy": 239.5,
                   "width": 640, "height": 480, "distortion": [0.0] * 5}
            mount = {"x": 0.0, "y": 0.0, "theta": 0.0}
            rows = None
        else:
            root = pathlib.Path(args.survey)
            manifest = json.loads((root / "survey.json").read_text())
            cam = manifest["cameras"][0]
            mount = cam.get("mount", {"x": 0.0, "y": 0.0, "theta": 0.0})
            with open(root / "frames.csv", newline="") as f:
                rows = [r for r in csv.DictReader(f) if r["role"] == args.role and r["camera"] == cam["id"]]
            rows.sort(key=lambda r: float(r["time_s"]))

        t0 = 1_700_000_000 * 1_000_000_000
        put(c_tf, t0, tf_static(t0, mount, args.tilt_deg), "tf2_msgs/msg/TFMessage")
        if not args.no_camera_info:
            put(c_info, t0, camera_info(t0, cam, args.distortion_model), "sensor_msgs/msg/CameraInfo")

        gap = tuple(float(v) for v in args.odom_gap.split(":")) if args.odom_gap else None
        if rows is None:
            rng = np.random.default_rng(1)
            base = rng.integers(0, 256, size=(480, 640 + 4 * args.synthetic), dtype=np.uint8)
            frames = [(i / 30.0, (i * 0.01, 0.0, 0.0), None, None) for i in range(args.synthetic)]
        else:
            frames = [
                (
                    float(r["time_s"]),
                    (float(r["odom_x"]), float(r["odom_y"]), float(r["odom_theta"])),
                    (float(r["gt_x"]), float(r["gt_y"]), float(r["gt_theta"])) if r.get("gt_x") else None,
                    root / r["image"],
                )
                for r in rows
            ]
        stamps = []
        for i, (t, _, _, _) in enumerate(frames):
            for k in range(args.repeat):
                stamps.append((i, int(round(t * 1e9)) + t0 + k * 33_333_333))
        image_stamps = [s for _, s in stamps]
        if args.swap_stamps is not None:
            j = args.swap_stamps
            image_stamps[j], image_stamps[j + 1] = image_stamps[j + 1], image_stamps[j]

        def odom_at(ns, pose, gt):
            rel = (ns - t0) * 1e-9
            if gap and gap[0] <= rel <= gap[1]:
                return
            put(c_odom, ns, odometry(ns, "odom", "base_link", *pose), "nav_msgs/msg/Odometry")
            if gt is not None:
                put(c_gt, ns, odometry(ns, "map", "base_link", *gt), "nav_msgs/msg/Odometry")

        prev = None
        for n, (i, ns_true) in enumerate(stamps):
            t, pose, gt, image = frames[i]
            ns_img = image_stamps[n]
            # Odometry half-way from the previous image, then at this image's stamp:
            # the vehicle stands still over repeats of a frame.
            if prev is not None and prev[0] != i:
                pns, ppose, pgt = prev[1], frames[prev[0]][1], frames[prev[0]][2]
                mid = (pns + ns_true) // 2
                w = (mid - pns) / (ns_true - pns)
                lerp = lambda a, b: tuple(a[j] + w * (b[j] - a[j]) for j in range(3))
                odom_at(mid, lerp(ppose, pose), lerp(pgt, gt) if gt and pgt else None)
            odom_at(ns_true, pose, gt)
            if image is None:
                data = np.ascontiguousarray(base[:, 4 * i : 4 * i + 640])
                put(c_img, ns_true, raw_image(ns_img, data, "mono8"), "sensor_msgs/msg/Image")
            elif args.images == "compressed":
                raw = image.read_bytes()
                fmt = "png" if raw[:4] == b"\x89PNG" else "jpeg"
                msg = T["sensor_msgs/msg/CompressedImage"](
                    header=header(ns_img, "camera_optical"), format=fmt, data=np.frombuffer(raw, dtype=np.uint8)
                )
                put(c_img, ns_true, msg, "sensor_msgs/msg/CompressedImage")
            else:
                put(c_img, ns_true, raw_image(ns_img, load_gray(image), args.encoding), "sensor_msgs/msg/Image")
            prev = (i, ns_true)
    print(out)


if __name__ == "__main__":
    sys.exit(main())
