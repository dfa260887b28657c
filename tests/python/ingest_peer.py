#!/usr/bin/env python3
"""The Python peer that canopy's ingest benchmark is compared with (benches/ingest.rs).

What robot-learning pipelines do today: `rosbags` to read the bag, numpy to deproject and crop,
Open3D's exact `farthest_point_down_sample`, poses as-of by `searchsorted`. Same work as canopy
on the same bag: every depth frame (the bench bags have one per tick), base frame via /tf_static,
crop box, N points, the EE pose and gripper at the frame's stamp.

    python ingest_peer.py BAG N_POINTS CROP_MIN(x,y,z) CROP_MAX(x,y,z)   -> prints "frames seconds"
"""
import sys
import time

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


def main():
    bag, n = sys.argv[1], int(sys.argv[2])
    lo = np.array([float(v) for v in sys.argv[3].split(",")], dtype=np.float32)
    hi = np.array([float(v) for v in sys.argv[4].split(",")], dtype=np.float32)
    store = get_typestore(Stores.ROS2_HUMBLE)
    t0 = time.perf_counter()
    with AnyReader([__import__("pathlib").Path(bag)], default_typestore=store) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        small = [by_topic[t] for t in ("/tf_static", "/franka/ee_pose", "/franka/gripper/joint_states",
                                       "/camera/aligned_depth_to_color/camera_info")]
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
            elif conn.topic == "/franka/ee_pose":
                pose_t.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                p, q = msg.pose.position, msg.pose.orientation
                poses.append([p.x, p.y, p.z, q.x, q.y, q.z, q.w])
            elif conn.topic == "/franka/gripper/joint_states":
                grip_t.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                grips.append(float(np.sum(msg.position)))
            elif info is None:
                info = msg
        frame, T = info.header.frame_id, np.eye(4)
        while frame in edges:
            parent, E = edges[frame]
            T = E @ T
            frame = parent
        R, t = T[:3, :3], T[:3, 3]
        K = info.k
        w, h = info.width, info.height
        xs = ((np.arange(w, dtype=np.float32) - np.float32(K[2])) / np.float32(K[0]))
        ys = ((np.arange(h, dtype=np.float32) - np.float32(K[5])) / np.float32(K[4]))
        pose_t, poses, grip_t, grips = map(np.asarray, (pose_t, poses, grip_t, grips))
        frames = 0
        depth = by_topic["/camera/aligned_depth_to_color/image_raw"]
        for conn, _t, raw in reader.messages(connections=[depth]):
            img = reader.deserialize(raw, conn.msgtype)
            d = np.frombuffer(bytes(img.data), dtype="<u2").reshape(h, w)
            z = d.astype(np.float32) / np.float32(1000.0)
            valid = (d != 0) & (z >= 0.1) & (z <= 2.0)
            zz = z[valid]
            vv, uu = np.nonzero(valid)
            cam = np.stack([xs[uu] * zz, ys[vv] * zz, zz], axis=1)
            base = (cam.astype(np.float64) @ R.T + t).astype(np.float32)
            keep = np.all((base >= lo) & (base <= hi), axis=1)
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cam[keep].astype(np.float64)))
            down = pcd.farthest_point_down_sample(n)
            stamp = img.header.stamp.sec * 10**9 + img.header.stamp.nanosec
            _pose = poses[max(np.searchsorted(pose_t, stamp, side="right") - 1, 0)]
            _grip = grips[max(np.searchsorted(grip_t, stamp, side="right") - 1, 0)]
            assert len(down.points) == n
            frames += 1
    print(frames, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
