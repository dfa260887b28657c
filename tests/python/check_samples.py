#!/usr/bin/env python3
"""Decode canopy-synth's bags with independent readers and compare every field with what the
generator put in, not with bytes canopy wrote.

    canopy-synth --out /tmp/regen --episodes 4 --seed 0 --values-out /tmp/values.json
    canopy-synth --rgbd data_samples/real/rgbd/tum_sample --out /tmp/tum --format sqlite3 \\
        --base-transform "0.1 0.2 0.3 0 0 0 1"
    python tests/python/check_samples.py data_samples/bags --values /tmp/values.json \\
        --rgbd data_samples/real/rgbd/tum_sample /tmp/tum --base-transform "0.1 0.2 0.3 0 0 0 1"

(.ci/run does this for the samples and two packed folders; every message type must appear.)

Readers: rosbag2 sqlite3 folders with `rosbags` (its own Humble type store, not our schema text),
bare .mcap files with `mcap` + `mcap-ros2-support` (which parse the `ros2msg` schemas the file
carries). Every message of every topic is decoded: PoseStamped, JointState, CameraInfo, TFMessage,
Image and (packed folders) CompressedImage.

Synthetic samples (`ROOT` with `manifest.json`): `--values` is the generator's own record of each
message (`canopy-synth --values-out`, noted from the generator's inputs: the scripted TCP pose as
a rotation matrix and position, the gripper width, the pinhole intrinsics, the camera extrinsic,
hashes and sums of the rendered depth / colour values before they were packed). The committed
samples are what the generator makes from seed 0 (a Rust test regenerates them byte for byte), so
the values of a fresh run describe them. Checked per message: log time, header stamp and frame;
positions exactly; the quaternion's rotation matrix (computed here) within 1e-12 of the
generator's matrix, |q| = 1 and w >= 0; JointState names and positions = width / 2 (exactly);
CameraInfo K, P, R, D exactly from fx, fy, cx, cy; /tf_static's chain base -> camera_link ->
optical frame multiplied here equals the generator's camera_to_base within 1e-12, with the REP-103
optical rotation; image size, encoding, and the decoded pixel values (byte order and row step
honoured) hash and sum to the rendered values. `manifest.json`'s types and counts are checked too.

Packed real folders (`--rgbd FOLDER BAG`, packed with `--base-transform`): the generator's script
(src/synth/rgbd.rs, `write_rgbd`, default settings) is recomputed here: stamps start + round(s *
1e9) ns for poses every 0.02 s and gripper every 0.05 s up to duration + 0.2 s and frames at 0.001 +
i / 10 s, log time stamp + 2 ms (colour + 3 ms); EE pose = scripted_tcp(t), target pose =
scripted_tcp(t + 0.1), gripper width 0.04 + 0.035 cos(0.8 t); depth = the depth file's values as
read here (16UC1, big-endian); CompressedImage data = the colour file's bytes, format by its type.
"""
import argparse
import hashlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import rgbd_ref as rr  # noqa: E402

ROT_TOL = 1e-12
BASE_FRAME = "panda_link0"
LINK_FRAME = "camera_link"
OPTICAL_FRAME = "camera_color_optical_frame"
OPTICAL_IN_LINK = (-0.5, 0.5, -0.5, 0.5)
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]
TOPICS = {
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "color": "/camera/color/image_raw",
    "color_compressed": "/camera/color/image_raw/compressed",
    "info": "/camera/aligned_depth_to_color/camera_info",
    "ee": "/franka/ee_pose",
    "target": "/franka/target_pose",
    "gripper": "/franka/gripper/joint_states",
    "tf_static": "/tf_static",
}


def read_rosbag2(path: Path):
    """{topic: (type, [(log_ns, message)])} with rosbags' own type definitions."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, t, raw in reader.messages(connections=reader.connections):
            entry = out.setdefault(conn.topic, (conn.msgtype, [], hashlib.sha256()))
            entry[1].append((t, reader.deserialize(raw, conn.msgtype)))
            entry[2].update(raw)
    return out


def read_mcap(path: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            entry = out.setdefault(channel.topic, (schema.name, [], hashlib.sha256()))
            entry[1].append((message.log_time, decoded))
            entry[2].update(message.data)
    return out


def read_bag(path: Path):
    return read_mcap(path) if path.suffix == ".mcap" else read_rosbag2(path)


class Checker:
    def __init__(self):
        self.failures, self.checked = [], 0

    def eq(self, where, what, got, want):
        self.checked += 1
        if got != want:
            self.failures.append(f"{where}: {what} {got!r} != {want!r}")
            return False
        return True

    def close(self, where, what, got, want, tol):
        self.checked += 1
        err = float(np.max(np.abs(np.asarray(got, dtype=np.float64) - np.asarray(want, dtype=np.float64))))
        if not err <= tol:
            self.failures.append(f"{where}: {what} off by {err:e} (> {tol:e}): {got!r} vs {want!r}")


def stamp_ns(header):
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def quat_matrix(q):
    """Rotation matrix of a unit quaternion (x, y, z, w), the textbook formula in numpy."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def floats(v):
    return [float(x) for x in v]


def check_header(c, where, msg, log_ns, want):
    c.eq(where, "log time", int(log_ns), want["log_ns"])
    c.eq(where, "stamp", stamp_ns(msg.header), want["stamp_ns"])
    if "frame_id" in want:
        c.eq(where, "frame_id", msg.header.frame_id, want["frame_id"])


def check_pose(c, where, msg, position, rotation):
    p, q = msg.pose.position, msg.pose.orientation
    c.eq(where, "position", [p.x, p.y, p.z], floats(position))
    quat = [q.x, q.y, q.z, q.w]
    c.close(where, "|q|", math.sqrt(sum(v * v for v in quat)), 1.0, 1e-15 * 4)
    c.eq(where, "w >= 0", q.w >= 0, True)
    c.close(where, "rotation", quat_matrix(quat), rotation, ROT_TOL)


def check_gripper(c, where, msg, width):
    c.eq(where, "names", list(msg.name), FINGERS)
    c.eq(where, "positions", floats(msg.position), [width / 2.0, width / 2.0])
    c.eq(where, "velocity/effort", (len(msg.velocity), len(msg.effort)), (0, 0))


def check_camera_info(c, where, msg, w, h, fx, fy, cx, cy):
    c.eq(where, "size", (msg.width, msg.height), (w, h))
    c.eq(where, "distortion_model", msg.distortion_model, "plumb_bob")
    c.eq(where, "D", floats(msg.d), [0.0] * 5)
    c.eq(where, "K", floats(msg.k), [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    c.eq(where, "R", floats(msg.r), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    c.eq(where, "P", floats(msg.p), [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    c.eq(where, "binning", (msg.binning_x, msg.binning_y), (0, 0))


def check_tf_static(c, where, msg, stamp, rotation, translation):
    tfs = list(msg.transforms)
    if not c.eq(where, "transforms", len(tfs), 2):
        return
    chain = [(BASE_FRAME, LINK_FRAME), (LINK_FRAME, OPTICAL_FRAME)]
    got = []
    for ts, (parent, child) in zip(tfs, chain):
        c.eq(where, "parent -> child", (ts.header.frame_id, ts.child_frame_id), (parent, child))
        c.eq(where, "stamp", stamp_ns(ts.header), stamp)
        tr, q = ts.transform.translation, ts.transform.rotation
        got.append((ts.header.frame_id, ts.child_frame_id, [tr.x, tr.y, tr.z], [q.x, q.y, q.z, q.w]))
    c.close(where, "optical in camera_link", got[1][3], OPTICAL_IN_LINK, 1e-15)
    c.eq(where, "optical translation", floats(got[1][2]), [0.0, 0.0, 0.0])
    # Multiplied here with the textbook matrices (not canopy's TF code).
    r_bl, r_lo = quat_matrix(got[0][3]), quat_matrix(got[1][3])
    c.close(where, "camera_to_base rotation", r_bl @ r_lo, rotation, ROT_TOL)
    t = r_bl @ np.array(got[1][2]) + np.array(got[0][2])
    c.close(where, "camera_to_base translation", t, translation, ROT_TOL)


def image_values(c, where, msg):
    """The decoded pixel values of an Image (row step and byte order honoured)."""
    bpp = {"16UC1": 2, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}[msg.encoding]
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    c.eq(where, "data length", len(data), msg.step * msg.height)
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, : msg.width * bpp]
    if msg.encoding == "16UC1":
        return np.frombuffer(rows.tobytes(), dtype=">u2" if msg.is_bigendian else "<u2").reshape(
            msg.height, msg.width)
    return rows.reshape(msg.height, msg.width, bpp)


def check_image_values(c, where, msg, want):
    c.eq(where, "size", (msg.width, msg.height), (want["width"], want["height"]))
    c.eq(where, "encoding", msg.encoding, want["encoding"])
    values = image_values(c, where, msg)
    if want["encoding"] == "16UC1":
        raw = values.astype("<u2").tobytes()
    else:
        raw = values.astype(np.uint8).tobytes()
    c.eq(where, "rendered values sha256", hashlib.sha256(raw).hexdigest(), want["values_sha256"])
    c.eq(where, "rendered values sum", int(values.astype(np.int64).sum()), want["values_sum"])


def check_synthetic(c, root: Path, values_path: Path):
    manifest = json.loads((root / "manifest.json").read_text())
    values = json.loads(values_path.read_text())
    c.eq("values", "seed", values["seed"], manifest["seed"])
    c.eq("values", "episodes", sorted(values["episodes"]), sorted(manifest["episodes"]))
    types = {}
    for name, expected in sorted(manifest["episodes"].items()):
        got = read_bag(root / name)
        want = values["episodes"][name]
        c.eq(name, "topics", sorted(got), sorted(expected["topics"]))
        c.eq(name, "topics with values", sorted(want), sorted(expected["topics"]))
        for topic in sorted(set(got) & set(want)):
            msgtype, msgs, cdr = got[topic]
            c.eq(f"{name} {topic}", "type", msgtype, expected["topics"][topic]["type"])
            c.eq(f"{name} {topic}", "count", len(msgs), expected["topics"][topic]["count"])
            c.eq(f"{name} {topic}", "count (values)", len(msgs), len(want[topic]))
            c.eq(f"{name} {topic}", "serialized bytes", cdr.hexdigest(),
                 expected["topics"][topic]["cdr_sha256"])
            types.setdefault(msgtype, 0)
            for i, ((log_ns, msg), v) in enumerate(zip(msgs, want[topic])):
                where = f"{name} {topic} message {i} (0-based, log order)"
                types[msgtype] += 1
                if topic == TOPICS["tf_static"]:
                    c.eq(where, "log time", int(log_ns), v["log_ns"])
                    check_tf_static(c, where, msg, v["stamp_ns"], v["camera_to_base"]["rotation"],
                                    v["camera_to_base"]["translation"])
                    continue
                check_header(c, where, msg, log_ns, v)
                if topic == TOPICS["ee"]:
                    check_pose(c, where, msg, v["position"], v["rotation"])
                elif topic == TOPICS["gripper"]:
                    check_gripper(c, where, msg, v["width"])
                elif topic == TOPICS["info"]:
                    check_camera_info(c, where, msg, v["width"], v["height"], v["fx"], v["fy"],
                                      v["cx"], v["cy"])
                elif topic in (TOPICS["depth"], TOPICS["color"]):
                    check_image_values(c, where, msg, v)
                else:
                    c.failures.append(f"{where}: no check for this topic")
        print(f"{name}: {sum(len(m[1]) for m in got.values())} messages decoded and compared")
    return types


def scripted_tcp(t):
    """src/synth/rgbd.rs scripted_tcp: (rotation, position, gripper width) at t seconds."""
    a = 0.6 * t
    c, s = math.cos(0.3 * a), math.sin(0.3 * a)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rot = rz @ np.diag([1.0, -1.0, -1.0])
    pos = [0.5 + 0.05 * math.cos(a), 0.05 * math.sin(a), 0.3]
    return rot, pos, 0.04 + 0.035 * math.cos(0.8 * t)


def check_packed(c, folder: Path, bag: Path, base_transform):
    intr, frames = rr.folder_frames(str(folder))
    got = read_bag(bag)
    t0, dt, n = 1_765_000_000_000_000_000, 0.1, len(frames)
    duration = n * dt

    def ns(s):
        return t0 + int(rr.rust_round(s * 1e9))

    def steps(period):
        k, out = 0, []
        while k * period <= duration + 0.2:
            out.append(ns(k * period))
            k += 1
        return out

    want_topics = {TOPICS[k] for k in ("depth", "color_compressed", "info", "ee", "target",
                                       "gripper", "tf_static")}
    c.eq(str(bag), "topics", sorted(got), sorted(want_topics))
    types = {}
    for topic in sorted(set(got) & want_topics):
        types[got[topic][0]] = types.get(got[topic][0], 0) + len(got[topic][1])
    name = bag.name
    # /tf_static: the chain is the asked-for camera_to_base.
    tf = got.get(TOPICS["tf_static"], (None, [], None))[1]
    if c.eq(name, "/tf_static messages", len(tf), 1):
        q = np.array(base_transform[3:]) / np.linalg.norm(base_transform[3:])
        c.eq(name, "/tf_static log time", int(tf[0][0]), t0)
        check_tf_static(c, f"{name} /tf_static", tf[0][1], t0, quat_matrix(q), base_transform[:3])
    for topic, ahead in ((TOPICS["ee"], 0.0), (TOPICS["target"], 0.1)):
        msgs = got.get(topic, (None, [], None))[1]
        stamps = steps(0.02)
        c.eq(name, f"{topic} count", len(msgs), len(stamps))
        for i, ((log_ns, msg), st) in enumerate(zip(msgs, stamps)):
            where = f"{name} {topic} message {i}"
            check_header(c, where, msg, log_ns, {"log_ns": st + 2_000_000, "stamp_ns": st,
                                                 "frame_id": BASE_FRAME})
            rot, pos, _ = scripted_tcp((st - t0) * 1e-9 + ahead)
            p = msg.pose.position
            c.close(where, "position", [p.x, p.y, p.z], pos, ROT_TOL)
            q = msg.pose.orientation
            c.close(where, "rotation", quat_matrix([q.x, q.y, q.z, q.w]), rot, ROT_TOL)
            c.eq(where, "w >= 0", q.w >= 0, True)
    msgs = got.get(TOPICS["gripper"], (None, [], None))[1]
    stamps = steps(0.05)
    c.eq(name, "gripper count", len(msgs), len(stamps))
    for i, ((log_ns, msg), st) in enumerate(zip(msgs, stamps)):
        where = f"{name} gripper message {i}"
        check_header(c, where, msg, log_ns, {"log_ns": st + 2_000_000, "stamp_ns": st, "frame_id": ""})
        width = scripted_tcp((st - t0) * 1e-9)[2]
        c.eq(where, "names", list(msg.name), FINGERS)
        c.close(where, "positions", floats(msg.position), [width / 2, width / 2], ROT_TOL)
    frame_stamps = [ns(0.001 + i * dt) for i in range(n)]
    for topic in (TOPICS["info"], TOPICS["depth"], TOPICS["color_compressed"]):
        msgs = got.get(topic, (None, [], None))[1]
        c.eq(name, f"{topic} count", len(msgs), n)
        for i, ((log_ns, msg), st, (_fname, depth_path, color_path)) in enumerate(
                zip(msgs, frame_stamps, frames)):
            where = f"{name} {topic} message {i}"
            log = st + (3_000_000 if topic == TOPICS["color_compressed"] else 2_000_000)
            check_header(c, where, msg, log_ns, {"log_ns": log, "stamp_ns": st,
                                                 "frame_id": OPTICAL_FRAME})
            if topic == TOPICS["info"]:
                check_camera_info(c, where, msg, intr["width"], intr["height"], intr["fx"],
                                  intr["fy"], intr["cx"], intr["cy"])
            elif topic == TOPICS["depth"]:
                c.eq(where, "encoding / big-endian", (msg.encoding, msg.is_bigendian), ("16UC1", 1))
                values = image_values(c, where, msg)
                c.eq(where, "depth values = the file's",
                     bool(np.array_equal(values, rr.read_depth(depth_path))), True)
            else:
                data = Path(color_path).read_bytes()
                c.eq(where, "data = the file's bytes", bytes(msg.data) == data, True)
                fmt = "rgb8; png compressed rgb8" if data.startswith(b"\x89PNG") else \
                    "rgb8; jpeg compressed bgr8"
                c.eq(where, "format", msg.format, fmt)
    print(f"{name}: {sum(len(m[1]) for m in got.values())} messages decoded and compared "
          f"with {folder}")
    return types


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", nargs="?", help="synthetic samples folder (with manifest.json)")
    ap.add_argument("--values", type=Path, help="canopy-synth --values-out of the same samples")
    ap.add_argument("--rgbd", nargs=2, action="append", default=[], metavar=("FOLDER", "BAG"),
                    help="a real RGB-D folder and the bag canopy-synth --rgbd packed it into")
    ap.add_argument("--base-transform", default="0 0 0 0 0 0 1",
                    help="the --base-transform the folders were packed with")
    args = ap.parse_args()
    c = Checker()
    types = {}
    if args.root:
        if not args.values:
            ap.error("synthetic samples need --values (canopy-synth --values-out)")
        for k, v in check_synthetic(c, Path(args.root), args.values).items():
            types[k] = types.get(k, 0) + v
    base_transform = [float(v) for v in args.base_transform.split()]
    for folder, bag in args.rgbd:
        for k, v in check_packed(c, Path(folder), Path(bag), base_transform).items():
            types[k] = types.get(k, 0) + v
    for k in sorted(types):
        print(f"  {k}: {types[k]} messages")
    required = ["geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/JointState",
                "sensor_msgs/msg/CameraInfo", "tf2_msgs/msg/TFMessage", "sensor_msgs/msg/Image"]
    if args.rgbd:
        required.append("sensor_msgs/msg/CompressedImage")
    for want in required:
        if not types.get(want):
            c.failures.append(f"no {want} message was decoded")
    for f in c.failures[:50]:
        print("FAIL", f)
    print(f"{c.checked - len(c.failures)} checks passed, {len(c.failures)} failed")
    return 1 if c.failures or c.checked == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
