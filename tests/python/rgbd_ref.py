"""numpy readings of the real RGB-D frames and canopy's documented arithmetic, shared by the
independent checks (fps_reference.py, check_colors.py, check_samples.py).

Deprojection (ARCHITECTURE.md, "Geometry conventions"), all f32:
    xs[u] = (f32(u) - f32(cx)) / f32(fx),  ys[v] likewise,  z = f32(raw) / f32(depth_scale),
    x = xs[u] * z,  y = ys[v] * z;  valid: raw != 0 and lo <= f64(z) <= hi.
Camera -> base (src/cloud/crop.rs): p_base = f32(R_i0 x + R_i1 y + R_i2 z + t_i), summed left to
right in f64 from the f32 camera point; the crop box is inclusive and compared in f64 on the
stored f32 value (numpy would compare an f32 array with a Python float in f32, so every
comparison here widens to f64 first).
The extrinsic from /tf_static (src/tf.rs): each transform's quaternion divided by its norm
hypot(hypot(x, y), hypot(z, w)), turned into a matrix by the s = 2 / |q|^2 formula, and the
chain base -> camera_link -> optical frame multiplied as R = R_bl R_lo, t = R_bl t_lo + t_bl
(the identity factors canopy's TF walk multiplies by are exact).
"""

import json
import math
import os
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
DATA = os.path.join(ROOT, "data_samples", "real", "rgbd")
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


def read_depth(path):
    return read_pgm16_be(path) if str(path).endswith(".pgm") else read_png16(path)


def read_rgb(path):
    """A colour file as an (h, w, 3) uint8 array, PIL's decoder (libjpeg / zlib)."""
    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


def folder_frames(folder):
    """(name, depth path, colour path) of a folder's frames, in intrinsics.json order."""
    intr = json.load(open(os.path.join(folder, "intrinsics.json")))
    base = os.path.basename(os.path.normpath(folder))

    def find(d, stem):
        hits = sorted(f for f in os.listdir(d) if os.path.splitext(f)[0] == stem)
        if not hits:
            raise FileNotFoundError(f"{d}: no file {stem}.*")
        return os.path.join(d, hits[0])

    if not os.path.isdir(os.path.join(folder, "depth")):
        return intr, [(base, find(folder, "depth"), find(folder, "color"))]
    return intr, [
        (f"{base}_{s}", find(os.path.join(folder, "depth"), s), find(os.path.join(folder, "color"), s))
        for s in intr["frames"]
    ]


def deproject(raw, fx, fy, cx, cy, depth_scale, depth_range=(0.0, 10.0)):
    """Row-major camera points (f32) and pixel indices v * w + u of the valid pixels."""
    h, w = raw.shape
    xs = (np.arange(w, dtype=F32) - F32(cx)) / F32(fx)
    ys = (np.arange(h, dtype=F32) - F32(cy)) / F32(fy)
    z = raw.astype(F32) / F32(depth_scale)
    assert z.dtype == F32 and xs.dtype == F32
    x = xs[None, :] * z
    y = ys[:, None] * z
    z64 = z.astype(np.float64)
    valid = (raw != 0) & np.isfinite(z) & (z64 >= depth_range[0]) & (z64 <= depth_range[1])
    pts = np.stack([x[valid], y[valid], z[valid]], axis=1)
    assert pts.dtype == F32
    return pts, np.flatnonzero(valid.ravel())


def quat_normalized(q):
    x, y, z, w = (float(v) for v in q)
    n = float(np.hypot(np.hypot(x, y), np.hypot(z, w)))
    return (x / n, y / n, z / n, w / n)


def quat_to_matrix(q):
    x, y, z, w = q
    s = 2.0 / (x * x + y * y + z * z + w * w)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    return [
        [1.0 - yy - zz, xy - wz, xz + wy],
        [xy + wz, 1.0 - xx - zz, yz - wx],
        [xz - wy, yz + wx, 1.0 - xx - yy],
    ]


def mat3_mul(a, b):
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
            for i in range(3)]


def mat3_mul_vec(m, v):
    return [m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)]


def camera_to_base_from_tf(transforms, base_frame, optical_frame):
    """R, t of base <- optical from a /tf_static chain base -> link -> optical.

    transforms: list of (parent, child, translation [3], rotation_xyzw [4])."""
    by_child = {c: (p, t, q) for p, c, t, q in transforms}
    link, t_lo, q_lo = by_child[optical_frame]
    parent, t_bl, q_bl = by_child[link]
    if parent != base_frame:
        raise ValueError(f"/tf_static: {link}'s parent is {parent}, not {base_frame}")
    r_bl = quat_to_matrix(quat_normalized(q_bl))
    r_lo = quat_to_matrix(quat_normalized(q_lo))
    rot = mat3_mul(r_bl, r_lo)
    rt = mat3_mul_vec(r_bl, [float(v) for v in t_lo])
    trans = [rt[i] + float(t_bl[i]) for i in range(3)]
    return rot, trans


def read_tf_static(bag):
    """Every transform of /tf_static in a rosbag2 folder, read with rosbags' own types."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf_static"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for ts in msg.transforms:
                tr, q = ts.transform.translation, ts.transform.rotation
                out.append((ts.header.frame_id, ts.child_frame_id, [tr.x, tr.y, tr.z],
                            [q.x, q.y, q.z, q.w]))
    return out


def to_base(pts, rot, trans):
    """canopy's Extrinsic::apply: f64 sums left to right from the f32 point, rounded to f32."""
    p = pts.astype(np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    cols = [rot[i][0] * x + rot[i][1] * y + rot[i][2] * z + trans[i] for i in range(3)]
    out = np.stack(cols, axis=1).astype(F32)
    assert out.dtype == F32
    return out


def in_box(base, lo, hi):
    """Inclusive box test of f32 base points, in f64."""
    b = base.astype(np.float64)
    return np.all((b >= np.array(lo, dtype=np.float64)) & (b <= np.array(hi, dtype=np.float64)),
                  axis=1)


def rust_round(x):
    """f64::round: half away from zero."""
    return math.copysign(math.floor(abs(x) + 0.5), x)
