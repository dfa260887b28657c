"""Independent reference for canopy's deprojection, camera -> base transform, crop and farthest point
sampling, on real RGB-D frames.

Made the committed files with (from the repository root, canopy-synth built):

    apt-get install libusb-1.0-0            # needed before `import open3d`
    python3 -m venv /tmp/o3d && /tmp/o3d/bin/pip install -r tests/python/requirements.txt
    /tmp/o3d/bin/python tests/python/fps_reference.py --synth target/release/canopy-synth
                                            # writes tests/data/fps_reference/*.json
    /tmp/o3d/bin/python tests/python/fps_reference.py --synth ... --check
                                            # recomputes and compares with the committed files (CI)
    /tmp/o3d/bin/python tests/python/fps_reference.py --bench     # times Open3D on the bench clouds

The camera extrinsic is not the identity and does not come from this script: `canopy-synth --rgbd
--base-transform BASE_TRANSFORM` packs a folder into a bag, and the reference reads that bag's
`/tf_static` (base -> camera_link -> optical frame) with rosbags and multiplies the chain in
numpy (rgbd_ref.camera_to_base_from_tf: canopy's documented TF arithmetic). The camera looks
down 28 degrees, turned 12 degrees, from 1.3 m; CROP_MIN/CROP_MAX keep a 2.6 x 2.2 x 1.3 m box of
the scene in front of it (cutting 25-75% of each frame's points).

For every frame under data_samples/real/rgbd/ it deprojects the depth image in numpy with canopy's
fixed f32 arithmetic (rgbd_ref.deproject), keeps raw != 0 with 0 <= f64(z) <= 10 m in row-major
pixel order, maps the points to the base frame with canopy's precision (f64 sums of the f32
camera point, rounded to f32: rgbd_ref.to_base), keeps those inside the inclusive box compared in
f64 (rgbd_ref.in_box; an f32 comparison would move points that lie on a face), and runs Open3D's
`PointCloud.farthest_point_down_sample(256, start_index=0)` on the cropped list's camera-frame
coordinates (as f64 copies of the f32 values; canopy samples in the camera frame too, so the picks
do not depend on the extrinsic's rounding). Open3D returns the picked points in index order, not
selection order, so they are mapped back to indices of the cropped list (coordinates are unique in
a depth frame: checked). Open3D's loop (cpp/open3d/geometry/PointCloud.cpp,
FarthestPointDownSample) starts at `start_index` (default 0), keeps f64 min squared distances and
takes the first (lowest-index) maximum: canopy's definition; its squared norm sums x, y, z in
canopy's order (checked on a one-ulp case first). A second, numpy, textbook FPS gives the
selection order and must give the same set.

Each tests/data/fps_reference/<frame>.json holds the frame's settings, the `base_transform`, the
`/tf_static` transforms read back and the `camera_to_base` numpy made of them, `valid_count`
(points after the depth test and the crop), `picks_sorted` (Open3D's picks as sorted indices into
the cropped list), `picks_xyz` (their base-frame coordinates, f64 copies of the f32 values, index
order), `picks_cam_xyz` (Open3D's output points: camera frame) and `picks_in_order` (the numpy FPS,
selection order). tests/it/cloud.rs reads the same depth files, runs canopy's deprojection, crop
and fps (both versions) with the same extrinsic and asserts the same count, set, order and
coordinates; tests/it/ingest.rs packs the frames with the same `base_transform` and checks that
ingest (extrinsic from `/tf_static`) stores exactly `picks_xyz`.

--bench times Open3D on the clouds of benches/fps.rs (see its doc: redwood frame 00000 upsampled
2x nearest-neighbour to 1280x960 with scaled intrinsics, deprojected, then every k-th point of the
row-major list, first K, for K = 50k, 150k, 300k).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import open3d as o3d

import rgbd_ref as rr

ROOT = rr.ROOT
DATA = rr.DATA
OUT = os.path.join(ROOT, "tests", "data", "fps_reference")
N_SAMPLES = 256
START = 0
DEPTH_RANGE = (0.0, 10.0)
# camera_to_base "tx ty tz qx qy qz qw" (canopy-synth --base-transform): optical axis 28 degrees
# below the horizontal, turned 12 degrees left, 1.3 m above the base.
BASE_TRANSFORM = (-0.35, 0.12, 1.3, -0.666144106, 0.539432861, -0.324123963, 0.40025976)
# Inclusive crop box in the base frame (metres).
CROP_MIN = (0.4, -0.9, -0.3)
CROP_MAX = (3.0, 1.3, 1.0)
BASE_FRAME = "panda_link0"
OPTICAL_FRAME = "camera_color_optical_frame"
F32 = np.float32


def frames():
    """(name, depth path, intrinsics dict) for every sample frame, sorted by name."""
    out = []
    for folder in sorted(os.listdir(DATA)):
        d = os.path.join(DATA, folder)
        if not os.path.isdir(d):
            continue
        intr, fr = rr.folder_frames(d)
        out.extend((name, depth, intr) for name, depth, _color in fr)
    return out


read_depth = rr.read_depth
read_png16 = rr.read_png16


def deproject(raw, fx, fy, cx, cy, depth_scale):
    return rr.deproject(raw, fx, fy, cx, cy, depth_scale, DEPTH_RANGE)


def tf_static_of_packed_bag(synth):
    """/tf_static of a folder packed by canopy-synth with BASE_TRANSFORM, read with rosbags."""
    with tempfile.TemporaryDirectory() as tmp:
        bag = os.path.join(tmp, "tum_sample")
        subprocess.run(
            [synth, "--rgbd", os.path.join(DATA, "tum_sample"), "--out", bag, "--format", "sqlite3",
             "--quiet", "--base-transform", " ".join(repr(v) for v in BASE_TRANSFORM)],
            check=True)
        return rr.read_tf_static(bag)


def fps_numpy(pts, n, start):
    """Textbook FPS: f64 squared distances ((dx^2 + dy^2) + dz^2), first maximum, selection order."""
    p = pts.astype(np.float64)
    x, y, z = p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy()
    mind = np.full(len(p), np.inf)
    picks = [start]
    for _ in range(n - 1):
        c = picks[-1]
        dx, dy, dz = x - x[c], y - y[c], z - z[c]
        np.minimum(mind, dx * dx + dy * dy + dz * dz, out=mind)
        mind[picks] = -1.0
        picks.append(int(np.argmax(mind)))  # argmax returns the first maximum
    return picks


def open3d_fps(pts, n, start):
    """Open3D's picks as sorted indices into pts (mapped back through the unique coordinates), and
    Open3D's own output coordinates in that order (f64 copies of the f32 values: exact in JSON)."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    down = pcd.farthest_point_down_sample(n, start_index=start)
    lookup = {tuple(q): i for i, q in enumerate(pts.astype(np.float64).tolist())}
    if len(lookup) != len(pts):
        raise ValueError("duplicate coordinates: Open3D's picks cannot be mapped back to indices")
    got = sorted((lookup[tuple(q)], q) for q in np.asarray(down.points).tolist())
    return [i for i, _ in got], [q for _, q in got]


def check_open3d_sum_order():
    """A = (a, b, c) and B = (c, b, a): in f64, (a^2 + b^2) + c^2 is one ulp below (c^2 + b^2) + a^2,
    so Open3D picks B after the origin iff it sums x, y, z in that order (canopy's arithmetic)."""
    a, b, c = (float(F32(v)) for v in ("0.104632996", "1.7225251", "1.5416225"))
    assert (a * a + b * b) + c * c < (c * c + b * b) + a * a
    for pts, far in (([[0, 0, 0], [a, b, c], [c, b, a]], 2), ([[0, 0, 0], [c, b, a], [a, b, c]], 1)):
        pts = np.array(pts, dtype=np.float64)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        got = np.asarray(pcd.farthest_point_down_sample(2, start_index=0).points)
        if not (got == pts[[0, far]]).all():
            raise AssertionError("Open3D's squared distance does not sum x, y, z in that order")


def make_references(synth):
    """Every frame's reference record, by name."""
    check_open3d_sum_order()
    tf = tf_static_of_packed_bag(synth)
    rot, trans = rr.camera_to_base_from_tf(tf, BASE_FRAME, OPTICAL_FRAME)
    # The chain is the transform that was asked for (to rounding).
    q = rr.quat_normalized(BASE_TRANSFORM[3:])
    want = rr.quat_to_matrix(q)
    err = max(abs(rot[i][j] - want[i][j]) for i in range(3) for j in range(3))
    err = max([err] + [abs(trans[i] - BASE_TRANSFORM[i]) for i in range(3)])
    if err > 1e-12:
        raise AssertionError(f"/tf_static chain differs from the base transform by {err}")
    out = {}
    for name, path, intr in frames():
        raw = read_depth(path)
        assert raw.shape == (intr["height"], intr["width"]), path
        pts, _pixels = deproject(raw, intr["fx"], intr["fy"], intr["cx"], intr["cy"], intr["depth_scale"])
        base = rr.to_base(pts, rot, trans)
        keep = rr.in_box(base, CROP_MIN, CROP_MAX)
        cropped, cropped_base = pts[keep], base[keep]
        o3d_sorted, o3d_xyz = open3d_fps(cropped, N_SAMPLES, START)
        order = fps_numpy(cropped, N_SAMPLES, START)
        if sorted(order) != o3d_sorted:
            raise AssertionError(f"{name}: numpy textbook FPS and Open3D disagree")
        out[name] = {
            "frame": name,
            "depth_file": os.path.relpath(path, ROOT),
            "width": intr["width"],
            "height": intr["height"],
            "fx": intr["fx"],
            "fy": intr["fy"],
            "cx": intr["cx"],
            "cy": intr["cy"],
            "depth_scale": intr["depth_scale"],
            "depth_min_m": DEPTH_RANGE[0],
            "depth_max_m": DEPTH_RANGE[1],
            "base_transform": list(BASE_TRANSFORM),
            "tf_static": [{"parent": p, "child": c, "translation": t, "rotation_xyzw": r}
                          for p, c, t, r in tf],
            "camera_to_base": {"rotation": rot, "translation": trans},
            "crop_min": list(CROP_MIN),
            "crop_max": list(CROP_MAX),
            "n_samples": N_SAMPLES,
            "start_index": START,
            "deprojected_count": int(len(pts)),
            "valid_count": int(len(cropped)),
            "open3d_version": o3d.__version__,
            "picks_sorted": o3d_sorted,
            "picks_in_order": order,
            "picks_xyz": cropped_base[o3d_sorted].astype(np.float64).tolist(),
            "picks_cam_xyz": o3d_xyz,
        }
        print(f"{name}: {len(pts)} deprojected, {len(cropped)} cropped, {N_SAMPLES} picks")
    return out


def write_references(refs):
    os.makedirs(OUT, exist_ok=True)
    for name, rec in refs.items():
        with open(os.path.join(OUT, f"{name}.json"), "w") as f:
            json.dump(rec, f, indent=None, separators=(",", ":"))
            f.write("\n")


def check_references(refs):
    """The committed files equal a fresh computation (all but the Open3D version)."""
    committed = sorted(f[:-5] for f in os.listdir(OUT) if f.endswith(".json"))
    failures = []
    if committed != sorted(refs):
        failures.append(f"committed frames {committed} != computed {sorted(refs)}")
    for name in sorted(set(committed) & set(refs)):
        old = json.load(open(os.path.join(OUT, f"{name}.json")))
        new = json.loads(json.dumps(refs[name]))
        for key in sorted(set(old) | set(new)):
            if key != "open3d_version" and old.get(key) != new.get(key):
                failures.append(f"{name}: {key} differs from the committed reference")
    for f in failures:
        print("FAIL", f)
    print(f"{len(refs)} references recomputed with Open3D {o3d.__version__}: "
          f"{'ok' if not failures else f'{len(failures)} differences'}")
    return 1 if failures else 0


def bench_cloud(k):
    """The benches/fps.rs cloud of k points (see the module docstring)."""
    intr = json.load(open(os.path.join(DATA, "redwood_livingroom1", "intrinsics.json")))
    raw = read_png16(os.path.join(DATA, "redwood_livingroom1", "depth", "00000.png"))
    up = np.repeat(np.repeat(raw, 2, axis=0), 2, axis=1)
    pts, _ = deproject(up, 2 * intr["fx"], 2 * intr["fy"], 2 * intr["cx"] + 0.5, 2 * intr["cy"] + 0.5,
                       intr["depth_scale"])
    stride = len(pts) // k
    if stride < 1:
        raise ValueError(f"bench cloud: {len(pts)} points < {k}")
    return pts[::stride][:k]


def bench():
    for k in (50_000, 150_000, 300_000):
        pts = bench_cloud(k)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
        times = []
        for _ in range(3):
            t = time.perf_counter()
            pcd.farthest_point_down_sample(N_SAMPLES, start_index=START)
            times.append(time.perf_counter() - t)
        print(f"open3d {o3d.__version__} fps {N_SAMPLES} of {k}: best of 3 {min(times) * 1e3:.1f} ms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--synth", help="canopy-synth binary (packs the bag whose /tf_static is read)")
    ap.add_argument("--check", action="store_true", help="compare with the committed files")
    ap.add_argument("--bench", action="store_true")
    args = ap.parse_args()
    if args.bench:
        bench()
        sys.exit(0)
    if not args.synth:
        ap.error("--synth PATH is required")
    refs = make_references(args.synth)
    if args.check:
        sys.exit(check_references(refs))
    write_references(refs)
