#!/usr/bin/env python3
"""The Python peer that canopy's ingest benchmarks are compared with (benches/ingest_e2e.py,
benches/ingest.rs).

What robot-learning pipelines do today: `rosbags` to read the bag, numpy to deproject and crop,
Open3D's exact `farthest_point_down_sample`, poses as-of by `searchsorted`. Same work as canopy
on the same bag, with every parameter read from the same pipeline file ([ingest]: topics, rate_hz,
depth_scale, depth range, crop box, n_points): the depth frame of each tick (tick k takes the
newest frame in (t_k - 1/rate, t_k], ARCHITECTURE.md "Time alignment"), base frame via /tf_static,
crop box, N points, the EE pose and gripper at the frame's stamp. Colour is not read.

    python ingest_peer.py BAG PIPELINE.toml [--picks OUT.npz]   -> prints "frames seconds"

--picks saves per kept frame its depth stamp, its cropped point count and the N picks in the base
frame (FPS selection order), for the benchmark's equality check against canopy's dataset.
"""
import argparse
import math
import pathlib
import time
import tomllib

import numpy as np
import open3d as o3d
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore


def quat_to_matrix(x, y, z, w):
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def stamp_ns(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def tick_of(d, rate_hz):
    """The smallest k with round(k * 1e9 / rate) >= d (canopy's src/sync/ticks.rs rule)."""
    k = max(math.ceil(d * rate_hz / 1e9), 0)
    while k > 0 and round((k - 1) * 1e9 / rate_hz) >= d:
        k -= 1
    while round(k * 1e9 / rate_hz) < d:
        k += 1
    return k


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("pipeline")
    ap.add_argument("--picks")
    args = ap.parse_args()
    cfg = tomllib.loads(pathlib.Path(args.pipeline).read_text())["ingest"]
    n = int(cfg["n_points"])
    lo = np.array(cfg["crop_min"], dtype=np.float32)
    hi = np.array(cfg["crop_max"], dtype=np.float32)
    zmin, zmax = np.float32(cfg["depth_min_m"]), np.float32(cfg["depth_max_m"])
    scale, rate = np.float32(cfg["depth_scale"]), float(cfg["rate_hz"])
    store = get_typestore(Stores.ROS2_HUMBLE)
    t0 = time.perf_counter()
    with AnyReader([pathlib.Path(args.bag)], default_typestore=store) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        small = [by_topic[cfg[k]] for k in ("ee_pose_topic", "gripper_topic", "camera_info_topic")]
        small.append(by_topic["/tf_static"])
        edges, pose_t, poses, grip_t, grips, info = {}, [], [], [], [], None
        for conn, _t, raw in reader.messages(connections=small):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf_static":
                for tr in msg.transforms:
                    r, p = tr.transform.rotation, tr.transform.translation
                    T = np.eye(4)
                    T[:3, :3] = quat_to_matrix(r.x, r.y, r.z, r.w)
                    T[:3, 3] = [p.x, p.y, p.z]
                    edges[tr.child_frame_id] = (tr.header.frame_id, T)
            elif conn.topic == cfg["ee_pose_topic"]:
                pose_t.append(stamp_ns(msg.header))
                p, q = msg.pose.position, msg.pose.orientation
                poses.append([p.x, p.y, p.z, q.x, q.y, q.z, q.w])
            elif conn.topic == cfg["gripper_topic"]:
                grip_t.append(stamp_ns(msg.header))
                grips.append(float(np.sum(msg.position)))
            elif info is None:
                info = msg
        frame, T = info.header.frame_id, np.eye(4)
        while frame in edges and frame != cfg["base_frame"]:
            parent, E = edges[frame]
            T = E @ T
            frame = parent
        assert frame == cfg["base_frame"], f"/tf_static has no path to {cfg['base_frame']}"
        R, t = T[:3, :3], T[:3, 3]
        K = info.k
        w, h = info.width, info.height
        xs = ((np.arange(w, dtype=np.float32) - np.float32(K[2])) / np.float32(K[0]))
        ys = ((np.arange(h, dtype=np.float32) - np.float32(K[5])) / np.float32(K[4]))
        pose_t, poses, grip_t, grips = map(np.asarray, (pose_t, poses, grip_t, grips))
        kept = {"stamp": [], "cropped": [], "picks": []}

        def sample(img):
            dtype = ">u2" if img.is_bigendian else "<u2"
            d = np.frombuffer(bytes(img.data), dtype=dtype).reshape(h, w)
            z = d.astype(np.float32) / scale
            valid = (d != 0) & (z >= zmin) & (z <= zmax)
            zz = z[valid]
            vv, uu = np.nonzero(valid)
            cam = np.stack([xs[uu] * zz, ys[vv] * zz, zz], axis=1)
            base = (cam.astype(np.float64) @ R.T + t).astype(np.float32)
            keep = np.all((base >= lo) & (base <= hi), axis=1)
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cam[keep].astype(np.float64)))
            down = np.asarray(pcd.farthest_point_down_sample(n).points)
            stamp = stamp_ns(img.header)
            _pose = poses[max(np.searchsorted(pose_t, stamp, side="right") - 1, 0)]
            _grip = grips[max(np.searchsorted(grip_t, stamp, side="right") - 1, 0)]
            assert len(down) == n
            kept["stamp"].append(stamp)
            kept["cropped"].append(int(keep.sum()))
            kept["picks"].append((down @ R.T + t).astype(np.float32))

        # One pass: a frame is its tick's pick once the next frame falls in a later tick.
        first, pending = None, None
        depth = by_topic[cfg["depth_topic"]]
        for conn, _t, raw in reader.messages(connections=[depth]):
            img = reader.deserialize(raw, conn.msgtype)
            s = stamp_ns(img.header)
            first = s if first is None else first
            k = tick_of(s - first, rate)
            if pending is not None and pending[0] != k:
                sample(pending[1])
            pending = (k, img)
        if pending is not None:
            sample(pending[1])
        if "action_topic" not in cfg and kept["stamp"]:
            # The action of a frame is the next kept frame's state: the last frame has none and
            # is dropped, as canopy drops it (after sampling it, as canopy does).
            for v in kept.values():
                v.pop()
    print(len(kept["stamp"]), time.perf_counter() - t0)
    if args.picks:
        np.savez(args.picks, stamp=np.array(kept["stamp"], dtype=np.int64),
                 cropped=np.array(kept["cropped"], dtype=np.int64),
                 picks=np.array(kept["picks"], dtype=np.float32).reshape(-1, n, 3))


if __name__ == "__main__":
    main()
