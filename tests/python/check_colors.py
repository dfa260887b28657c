#!/usr/bin/env python3
"""Stored colours of real frames equal an independent reading of the frames (PIL + numpy).

    CANOPY_KEEP_COLORS=/tmp/canopy-colors cargo test --release --test it ingest::keep_color_datasets_for_python_checks
    python tests/python/check_colors.py /tmp/canopy-colors

The Rust test packs every folder of data_samples/real/rgbd/ into bags once per colour encoding
(the JPEG/PNG file as CompressedImage; decoded into rgb8, bgr8, rgba8 and bgra8 Images),
ingests each with an identity extrinsic and a box that keeps everything, and lists in
`cases.json` which dataset holds which frame files. Here, per stored frame: the depth file is
read with PIL / numpy and deprojected with canopy's documented f32 arithmetic (rgbd_ref.py), which
gives every valid pixel's point; each stored point must be one of them, bit for bit (the dataset
stores points, not pixel indices: the exact point names its pixel, and depth frames have no
duplicate points); its stored colour must equal PIL's RGB reading of the colour file at that
pixel. PNG colours (and raw encodings of PNG files) must be equal. JPEG files are decoded by two
different decoders (canopy: zune-jpeg; PIL and Open3D: libjpeg-turbo, which agree with each other
exactly on these files); JPEG does not define a bit-exact decoder (IDCT and chroma upsampling
rounding are the decoder's), and on the Redwood frames 40 of 3,840 stored values (1%) differ from
libjpeg-turbo's by 1 or 2: JPEG colours must agree within JPEG_TOLERANCE per channel, with at most
JPEG_MAX_DIFFERING of the values differing at all.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

import rgbd_ref as rr

# Largest per-channel difference accepted between zune-jpeg's and libjpeg-turbo's decoding, and
# the largest fraction of stored values allowed to differ at all (measured: 2, 1.0%).
JPEG_TOLERANCE = 2
JPEG_MAX_DIFFERING = 0.02
IDENTITY = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])


def read_dataset(root: Path):
    """Rows of every data file, ordered by (episode_index, frame_index)."""
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/**/*.parquet")
    rows = []
    for f in files:
        t = pq.read_table(f, columns=["episode_index", "frame_index", "observation.points",
                                      "observation.colors"]).to_pylist()
        rows.extend(t)
    rows.sort(key=lambda r: (r["episode_index"], r["frame_index"]))
    return rows


def pixel_lookup(depth_path, intr):
    raw = rr.read_depth(depth_path)
    if raw.shape != (intr["height"], intr["width"]):
        raise ValueError(f"{depth_path}: {raw.shape} != intrinsics.json")
    pts, pixels = rr.deproject(raw, intr["fx"], intr["fy"], intr["cx"], intr["cy"],
                               intr["depth_scale"])
    base = rr.to_base(pts, *IDENTITY)
    keys = base.view(np.uint32).reshape(-1, 3)
    lookup = dict(zip(map(bytes, keys), pixels.tolist()))
    if len(lookup) != len(pixels):
        raise ValueError(f"{depth_path}: duplicate points, pixels cannot be recovered")
    return lookup


def main() -> int:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/canopy-colors")
    cases = json.loads((root / "cases.json").read_text())["cases"]
    failures, checked, encodings = [], 0, set()
    lookups = {}
    for case in cases:
        folder = case["folder"]
        intr, _ = rr.folder_frames(folder)
        rows = read_dataset(Path(case["dataset"]))
        label = f"{case['case']} {Path(folder).name}"
        if len(rows) != len(case["frames"]):
            failures.append(f"{label}: {len(rows)} rows for {len(case['frames'])} frames")
            continue
        if {r["episode_index"] for r in rows} != {0}:
            failures.append(f"{label}: expected one episode")
            continue
        differing, worst = 0, 0
        for row, files in zip(rows, case["frames"]):
            key = files["depth"]
            if key not in lookups:
                lookups[key] = pixel_lookup(files["depth"], intr)
            lookup = lookups[key]
            rgb = rr.read_rgb(files["color"])
            if rgb.shape[:2] != (intr["height"], intr["width"]):
                failures.append(f"{label}: colour {rgb.shape} is not the depth's size")
                continue
            flat = rgb.reshape(-1, 3)
            pts = np.array(row["observation.points"], dtype=np.float32)
            stored = np.array(row["observation.colors"], dtype=np.int64)
            if pts.shape != (256, 3) or stored.shape != (256, 3):
                failures.append(f"{label} frame {row['frame_index']}: shapes {pts.shape} {stored.shape}")
                continue
            try:
                pix = [lookup[bytes(k)] for k in pts.view(np.uint32).reshape(-1, 3)]
            except KeyError:
                failures.append(f"{label} frame {row['frame_index']}: a stored point is no pixel's point")
                continue
            want = flat[pix].astype(np.int64)
            diff = np.abs(stored - want)
            is_jpeg = files["color"].lower().endswith((".jpg", ".jpeg"))
            tolerance = JPEG_TOLERANCE if is_jpeg else 0
            differing += int((diff > 0).sum())
            worst = max(worst, int(diff.max()))
            checked += 1
            if diff.max() > tolerance:
                bad = int(np.argmax(diff.max(axis=1)))
                failures.append(
                    f"{label} frame {row['frame_index']} point {bad} (pixel {pix[bad]}): stored "
                    f"{stored[bad].tolist()} != PIL {want[bad].tolist()}")
            # Not a constant image: the check compares real colours.
            if len({tuple(c) for c in want.tolist()}) < 32:
                failures.append(f"{label} frame {row['frame_index']}: fewer than 32 distinct colours")
        total = 3 * 256 * len(rows)
        if differing > (JPEG_MAX_DIFFERING * total if is_jpeg else 0):
            failures.append(f"{label}: {differing} of {total} values differ from PIL's")
        encodings.add(case["encoding"])
        print(f"{label}: {len(rows)} frames x 256 colours, {differing} values differ from PIL's, "
              f"worst {worst}")
    for want in ("compressed", "rgb8", "bgr8", "rgba8", "bgra8"):
        if want not in encodings:
            failures.append(f"no case with encoding {want}")
    for f in failures:
        print("FAIL", f)
    print(f"{checked} frames checked, {len(failures)} failures")
    return 1 if failures or checked == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
