"""Independent reference for canopy's deprojection + farthest point sampling, on real RGB-D frames.

Made the committed files with (from the repository root):

    apt-get install libusb-1.0-0            # needed before `import open3d`
    python3 -m venv /tmp/o3d && /tmp/o3d/bin/pip install numpy open3d pillow
    /tmp/o3d/bin/python tests/python/fps_reference.py             # writes tests/data/fps_reference/*.json
    /tmp/o3d/bin/python tests/python/fps_reference.py --bench     # times Open3D on the bench clouds

For every frame under data_samples/real/rgbd/ it deprojects the depth image in numpy with the
fixed f32 arithmetic of DESIGN.md ("Geometry conventions"):
    xs[u] = (f32(u) - f32(cx)) / f32(fx),  ys[v] likewise,  z = f32(raw) / f32(depth_scale),
    x = xs[u] * z,  y = ys[v] * z,
keeps raw != 0 with 0 <= f64(z) <= 10 m in row-major pixel order, applies the identity extrinsic
and a crop box that keeps the scene (inclusive, base frame = camera frame), and runs Open3D's
`PointCloud.farthest_point_down_sample(256, start_index=0)` on the cropped list (as f64 copies of
the f32 values). Open3D returns the picked points in index order, not selection order, so they are
mapped back to indices of the cropped list (coordinates are unique in a depth frame: checked).
Open3D's loop (cpp/open3d/geometry/PointCloud.cpp, FarthestPointDownSample) starts at
`start_index` (default 0), keeps f64 min squared distances and takes the first (lowest-index)
maximum: canopy's definition; its squared norm sums x, y, z in canopy's order (checked on a
one-ulp case first). A second, numpy, textbook FPS gives the selection order and must
give the same set.

Each tests/data/fps_reference/<frame>.json holds the frame's settings, `valid_count` (points after
the depth test and the crop), `picks_sorted` (Open3D's picks as sorted indices into the cropped
list), `picks_xyz` (Open3D's output points, index order) and `picks_in_order` (the numpy FPS,
selection order). tests/it/cloud.rs reads the same depth
files, runs canopy's fps (both versions) and asserts the same count and the same set (and order).

--bench times Open3D on the clouds of benches/fps.rs (see its doc: redwood frame 00000 upsampled
2x nearest-neighbour to 1280x960 with scaled intrinsics, deprojected, then every k-th point of the
row-major list, first K, for K = 50k, 150k, 300k).
"""

import json
import os
import sys
import time

import numpy as np
import open3d as o3d
from PIL import Image

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
DATA = os.path.join(ROOT, "data_samples", "real", "rgbd")
OUT = os.path.join(ROOT, "tests", "data", "fps_reference")
N_SAMPLES = 256
START = 0
DEPTH_RANGE = (0.0, 10.0)
# Inclusive crop box in the base frame (= camera frame here) that keeps the whole scene.
CROP_MIN = (-20.0, -20.0, 0.0)
CROP_MAX = (20.0, 20.0, 10.0)
F32 = np.float32


def read_png16(path):
    img = Image.open(path)
    if img.mode not in ("I;16", "I;16B", "I"):
        raise ValueError(f"{path}: not a 16-bit PNG (mode {img.mode})")
    return np.asarray(img).astype(np.uint16)


def read_pgm16_be(path):
    """Binary P5 PGM, maxval > 255 => 16-bit big-endian samples."""
    with open(path, "rb") as f:
        data = f.read()
    tokens, pos = [], 0
    while len(tokens) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            while data[pos:pos + 1] not in (b"\n", b""):
                pos += 1
            continue
        start = pos
        while not data[pos:pos + 1].isspace():
            pos += 1
        tokens.append(data[start:pos])
    pos += 1  # the single whitespace byte after maxval
    if tokens[0] != b"P5":
        raise ValueError(f"{path}: not a binary PGM")
    w, h, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    if maxval <= 255:
        raise ValueError(f"{path}: 8-bit PGM, expected 16-bit")
    raw = np.frombuffer(data, dtype=">u2", count=w * h, offset=pos)
    return raw.reshape(h, w).astype(np.uint16)


def frames():
    """(name, depth path, intrinsics dict) for every sample frame, sorted by name."""
    out = []
    for folder in sorted(os.listdir(DATA)):
        d = os.path.join(DATA, folder)
        if not os.path.isdir(d):
            continue
        intr = json.load(open(os.path.join(d, "intrinsics.json")))
        if os.path.isfile(os.path.join(d, "depth.png")):
            out.append((folder, os.path.join(d, "depth.png"), intr))
            continue
        for fname in sorted(os.listdir(os.path.join(d, "depth"))):
            stem = os.path.splitext(fname)[0]
            out.append((f"{folder}_{stem}", os.path.join(d, "depth", fname), intr))
    return out


def read_depth(path):
    return read_pgm16_be(path) if path.endswith(".pgm") else read_png16(path)


def deproject(raw, fx, fy, cx, cy, depth_scale):
    """Row-major camera points (f32) and pixel indices of valid pixels, DESIGN.md arithmetic."""
    h, w = raw.shape
    xs = (np.arange(w, dtype=F32) - F32(cx)) / F32(fx)
    ys = (np.arange(h, dtype=F32) - F32(cy)) / F32(fy)
    z = raw.astype(F32) / F32(depth_scale)
    assert z.dtype == F32 and xs.dtype == F32
    x = xs[None, :] * z
    y = ys[:, None] * z
    z64 = z.astype(np.float64)
    valid = (raw != 0) & np.isfinite(z) & (z64 >= DEPTH_RANGE[0]) & (z64 <= DEPTH_RANGE[1])
    pts = np.stack([x[valid], y[valid], z[valid]], axis=1)
    assert pts.dtype == F32
    return pts, np.flatnonzero(valid.ravel())


def crop(pts):
    """Identity extrinsic (p_base = f32(f64 p)), inclusive box test on the f64 values."""
    p = pts.astype(np.float64)
    keep = np.all((p >= np.array(CROP_MIN)) & (p <= np.array(CROP_MAX)), axis=1)
    return pts[keep]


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


def make_references():
    check_open3d_sum_order()
    os.makedirs(OUT, exist_ok=True)
    for name, path, intr in frames():
        raw = read_depth(path)
        assert raw.shape == (intr["height"], intr["width"]), path
        pts, _pixels = deproject(raw, intr["fx"], intr["fy"], intr["cx"], intr["cy"], intr["depth_scale"])
        cropped = crop(pts)
        o3d_sorted, o3d_xyz = open3d_fps(cropped, N_SAMPLES, START)
        order = fps_numpy(cropped, N_SAMPLES, START)
        if sorted(order) != o3d_sorted:
            raise AssertionError(f"{name}: numpy textbook FPS and Open3D disagree")
        rec = {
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
            "crop_min": list(CROP_MIN),
            "crop_max": list(CROP_MAX),
            "n_samples": N_SAMPLES,
            "start_index": START,
            "deprojected_count": int(len(pts)),
            "valid_count": int(len(cropped)),
            "open3d_version": o3d.__version__,
            "picks_sorted": o3d_sorted,
            "picks_in_order": order,
            "picks_xyz": o3d_xyz,
        }
        with open(os.path.join(OUT, f"{name}.json"), "w") as f:
            json.dump(rec, f, indent=None, separators=(",", ":"))
            f.write("\n")
        print(f"{name}: {len(pts)} deprojected, {len(cropped)} cropped, {N_SAMPLES} picks")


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
    if "--bench" in sys.argv[1:]:
        bench()
    else:
        make_references()
