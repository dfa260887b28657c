#!/usr/bin/env python3
"""Issue 13 item 1: ingest speed as a user measures it, written to BENCHMARKS.md.

Run through benches/ingest_e2e.sh (it makes the venv and builds the release binaries):

    benches/ingest_e2e.sh            # quiet machine: 160-frame bags, 5 repetitions
    benches/ingest_e2e.sh --quick    # smoke run: small bags, 1 repetition

Steps:
1. Bags. Real frames (data_samples/real/rgbd/redwood_livingroom1, its 5 frames cycled) written by
   rosbags (an independent writer, as a user's recorder would be): raw `rgb8` colour + `16UC1`
   depth at 640x480, CameraInfo, /tf_static, EE pose (50 Hz), gripper (20 Hz); at 10 Hz (every
   frame is a tick) and at 30 Hz (ingest samples 10 Hz), each as uncompressed MCAP, zstd-chunk
   MCAP and sqlite3. Plus a synthetic 1280x720 scene bag from `canopy-synth` (uncompressed MCAP).
2. Equality: one run of each tool per bag; canopy's stored clouds (observation.points) must equal
   the peer's Open3D picks frame by frame (same depth stamps, the same N points), and the peer's
   cropped counts are recorded.
3. Timing: whole processes (`canopy-ingest`, `python tests/python/ingest_peer.py`), wall time and
   peak RSS (wait4), interleaved (the order alternates each repetition), one core
   (`taskset -c 0`) then all cores, warm page cache (one unmeasured run first) then cold (bag files
   dropped with posix_fadvise DONTNEED before each run).
4. The FPS-alone table: `cargo bench --bench fps` (canopy) and tests/python/fps_reference.py
   --bench (Open3D) on the same clouds, when --fps-bench is given.
"""
import argparse
import datetime
import json
import os
import pathlib
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib

import numpy as np
import pyarrow.parquet as pq
from PIL import Image as PilImage
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = pathlib.Path(__file__).resolve().parent.parent
FRAMES_DIR = ROOT / "data_samples/real/rgbd/redwood_livingroom1"
REAL_PIPELINE = ROOT / "benches/ingest_e2e.toml"
SYNTH_PIPELINE = ROOT / "pipelines/sample.toml"
PEER = ROOT / "tests/python/ingest_peer.py"
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
START_NS = 1_765_000_000_000_000_000


def header(ns, frame):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def pose(ns, t):
    """The scripted TCP: a slow 5 cm circle (pointing down), so state and action change."""
    a = 0.6 * t
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    return T["geometry_msgs/msg/PoseStamped"](
        header=header(ns, "panda_link0"),
        pose=T["geometry_msgs/msg/Pose"](
            position=P(x=0.5 + 0.05 * np.cos(a), y=0.05 * np.sin(a), z=0.3),
            orientation=Q(x=1.0, y=0.0, z=0.0, w=0.0)))


def gripper(ns, t):
    half = (0.04 + 0.035 * np.cos(0.8 * t)) / 2
    return T["sensor_msgs/msg/JointState"](
        header=header(ns, ""), name=["panda_finger_joint1", "panda_finger_joint2"],
        position=np.array([half, half]), velocity=np.array([], dtype=np.float64),
        effort=np.array([], dtype=np.float64))


def load_frames():
    intr = json.loads((FRAMES_DIR / "intrinsics.json").read_text())
    frames = []
    for name in intr["frames"]:
        depth = np.array(PilImage.open(FRAMES_DIR / "depth" / f"{name}.png"))
        color = np.array(PilImage.open(FRAMES_DIR / "color" / f"{name}.jpg").convert("RGB"))
        assert depth.dtype == np.uint16 and depth.shape == (intr["height"], intr["width"])
        frames.append((depth.astype("<u2").tobytes(), color.tobytes()))
    return intr, frames


def write_real_bag(path, intr, frames, n_frames, camera_hz, container):
    """One rosbags-written bag of `n_frames` real frames (cycled) at `camera_hz`."""
    plugin = StoragePlugin.SQLITE3 if container == "sqlite3" else StoragePlugin.MCAP
    writer = Writer(path, version=9, storage_plugin=plugin)
    if container == "mcap-zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w, h = intr["width"], intr["height"]
    optical = "camera_color_optical_frame"
    with writer:
        conn = {topic: writer.add_connection(topic, kind, typestore=TS) for topic, kind in [
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
            ("/camera/aligned_depth_to_color/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
            ("/camera/color/image_raw", "sensor_msgs/msg/Image"),
            ("/franka/ee_pose", "geometry_msgs/msg/PoseStamped"),
            ("/franka/gripper/joint_states", "sensor_msgs/msg/JointState")]}

        def put(topic, log_ns, msg):
            writer.write(conn[topic], log_ns, TS.serialize_cdr(msg, conn[topic].msgtype))

        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        identity = T["geometry_msgs/msg/Transform"](translation=V3(x=0.0, y=0.0, z=0.0),
                                                      rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))
        put("/tf_static", START_NS, T["tf2_msgs/msg/TFMessage"](transforms=[
            T["geometry_msgs/msg/TransformStamped"](header=header(START_NS, "panda_link0"),
                                                    child_frame_id=optical, transform=identity)]))
        fx, fy, cx, cy = intr["fx"], intr["fy"], intr["cx"], intr["cy"]
        info = dict(height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
                    k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64),
                    r=np.eye(3).ravel(),
                    p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64),
                    binning_x=0, binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                              width=0, do_rectify=False))
        # Events in stamp order: robot streams on their 20 ms / 50 ms grids, frames at i / hz
        # (+1 ms); every message logged 2 ms after its stamp.
        frame_ns = [START_NS + 1_000_000 + round(i * 1e9 / camera_hz) for i in range(n_frames)]
        end = frame_ns[-1] + 200_000_000
        events = [(START_NS + k * 20_000_000, 1, None) for k in range((end - START_NS) // 20_000_000 + 1)]
        events += [(START_NS + k * 50_000_000, 2, None) for k in range((end - START_NS) // 50_000_000 + 1)]
        events += [(s, 0, i) for i, s in enumerate(frame_ns)]
        events.sort(key=lambda e: (e[0], e[1]))
        for ns, kind, i in events:
            t, log = (ns - START_NS) * 1e-9, ns + 2_000_000
            if kind == 1:
                put("/franka/ee_pose", log, pose(ns, t))
            elif kind == 2:
                put("/franka/gripper/joint_states", log, gripper(ns, t))
            else:
                depth, color = frames[i % len(frames)]
                put("/camera/aligned_depth_to_color/camera_info", log,
                    T["sensor_msgs/msg/CameraInfo"](header=header(ns, optical), **info))
                Img = T["sensor_msgs/msg/Image"]
                put("/camera/aligned_depth_to_color/image_raw", log,
                    Img(header=header(ns, optical), height=h, width=w, encoding="16UC1",
                        is_bigendian=0, step=2 * w, data=np.frombuffer(depth, dtype=np.uint8)))
                put("/camera/color/image_raw", log + 1_000_000,
                    Img(header=header(ns, optical), height=h, width=w, encoding="rgb8",
                        is_bigendian=0, step=3 * w, data=np.frombuffer(color, dtype=np.uint8)))


def bag_files(path):
    path = pathlib.Path(path)
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def bag_bytes(path):
    return sum(p.stat().st_size for p in bag_files(path))


def drop_cache(path):
    for p in bag_files(path):
        fd = os.open(p, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def run_timed(cmd, cpus):
    """Wall seconds and peak RSS (MB) of one whole process; stdout returned."""
    if cpus is not None:
        cmd = ["taskset", "-c", cpus] + cmd
    out = tempfile.TemporaryFile()
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    out.seek(0)
    text = out.read().decode(errors="replace")
    if proc.returncode != 0:
        sys.exit(f"ingest_e2e: {' '.join(map(str, cmd))} failed ({proc.returncode}):\n{text}")
    return wall, usage.ru_maxrss / 1024, text


class Tools:
    def __init__(self, bin_dir, python, work):
        self.ingest = str(pathlib.Path(bin_dir) / "canopy-ingest")
        self.python = python
        self.work = pathlib.Path(work)

    def canopy_cmd(self, bag, pipeline):
        out = self.work / "canopy-out"
        for p in (out, out.with_name(out.name + ".cache")):
            shutil.rmtree(p, ignore_errors=True)  # a fresh output: nothing is skipped as unchanged
        return [self.ingest, "--pipeline", str(pipeline), "-o", str(out), "--quiet", str(bag)]

    def peer_cmd(self, bag, pipeline, picks=None):
        cmd = [self.python, str(PEER), str(bag), str(pipeline)]
        return cmd + (["--picks", str(picks)] if picks else [])


def check_equal(tools, bag, pipeline):
    """One run of each; canopy's clouds must be the peer's picks. Returns (frames, cropped)."""
    picks_path = tools.work / "peer-picks.npz"
    run_timed(tools.peer_cmd(bag, pipeline, picks_path), None)
    run_timed(tools.canopy_cmd(bag, pipeline), None)
    peer = np.load(picks_path)
    n = tomllib.loads(pathlib.Path(pipeline).read_text())["ingest"]["n_points"]
    files = sorted((tools.work / "canopy-out" / "data").rglob("*.parquet"))
    table = pq.read_table(files[0]) if len(files) == 1 else None
    if table is None:
        sys.exit(f"ingest_e2e: {bag}: expected one data file, found {len(files)}")
    stamps = table.column("timestamp_ns").to_numpy()
    pts = table.column("observation.points").combine_chunks().flatten().flatten()
    pts = pts.to_numpy().reshape(-1, n, 3)
    if not np.array_equal(stamps, peer["stamp"]):
        sys.exit(f"ingest_e2e: {bag}: canopy kept {len(stamps)} frames, the peer "
                 f"{len(peer['stamp'])}, or their depth stamps differ")
    # Open3D returns its picks in input (row-major) order, canopy in selection order: compare
    # the sets, each frame's points sorted. The base-frame coordinates may differ by rounding of
    # the transform (the peer's f64 matrix product), far below a millimetre.
    def by_xyz(a):
        return np.stack([f[np.lexsort(f.T[::-1])] for f in a])

    err = np.abs(by_xyz(pts) - by_xyz(peer["picks"])).max(axis=(1, 2))
    bad = np.nonzero(err > 1e-5)[0]
    if len(bad):
        i = bad[0]
        sys.exit(f"ingest_e2e: {bag}: frame {i} (stamp {stamps[i]}): canopy's cloud differs from "
                 f"Open3D's picks by {err[i]:.3g} m ({len(bad)} frames differ)")
    return len(stamps), peer["cropped"], float(err.max())


def lscpu():
    text = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = re.search(r"Model name:\s*(.+)", text)
    flags = re.search(r"Flags:\s*(.+)", text)
    flags = set(flags.group(1).split()) if flags else set()
    simd = ", ".join(f"{name} {'yes' if flag in flags else 'no'}"
                     for name, flag in (("AVX2", "avx2"), ("AVX-512", "avx512f")))
    return f"{model.group(1).strip() if model else platform.processor()}, {os.cpu_count()} cores, {simd}"


def fps_table(tools, target_dir):
    """canopy's exact FPS (cargo bench --bench fps) beside Open3D's (fps_reference.py --bench)."""
    env = dict(os.environ, CARGO_TARGET_DIR=str(target_dir))
    rust = subprocess.run(["cargo", "bench", "--bench", "fps"], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=True).stdout
    ours = {int(m[0]): float(m[1]) for m in re.findall(r"^\s*(\d+)\s+[\d.]+\s+([\d.]+)\s", rust, re.M)}
    py = subprocess.run([tools.python, str(ROOT / "tests/python/fps_reference.py"), "--bench"],
                        capture_output=True, text=True, check=True).stdout
    theirs = {int(m[0]): float(m[1]) for m in re.findall(r"of (\d+): best of 3 ([\d.]+) ms", py)}
    rows = ["| points | canopy exact FPS, ms | Open3D `farthest_point_down_sample`, ms | ratio |",
            "|---|---|---|---|"]
    for k in sorted(ours):
        o3d_ms = theirs.get(k)
        ratio = f"{o3d_ms / ours[k]:.1f}x" if o3d_ms else ""
        rows.append(f"| {k:,} | {ours[k]:.2f} | {o3d_ms if o3d_ms else ''} | {ratio} |")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", required=True, help="folder of the release canopy-ingest / canopy-synth")
    ap.add_argument("--quick", action="store_true", help="small bags, 1 repetition (a smoke run)")
    ap.add_argument("--reps", type=int, help="repetitions per setting (default 5, --quick 1)")
    ap.add_argument("--fps-bench", metavar="TARGET_DIR", help="also the FPS-alone table")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    args = ap.parse_args()
    reps = args.reps or (1 if args.quick else 5)
    frames_10hz = 12 if args.quick else 160
    synth_s = 2.0 if args.quick else 16.0
    work = pathlib.Path(tempfile.mkdtemp(prefix="canopy-ingest-e2e-"))
    tools = Tools(args.bin, sys.executable, work)
    load_start = os.getloadavg()
    began = time.time()
    try:
        intr, frames = load_frames()
        bags = []  # (name, path, pipeline, description)
        for hz, n in ((10, frames_10hz), (30, 3 * frames_10hz)):
            for container in ("mcap", "mcap-zstd", "sqlite3"):
                path = work / f"real{hz}-{container}"
                print(f"writing {path.name} ({n} frames at {hz} Hz)", flush=True)
                write_real_bag(path, intr, frames, n, hz, container)
                kind = {"mcap": "MCAP, uncompressed", "mcap-zstd": "MCAP, zstd chunks",
                        "sqlite3": "sqlite3, uncompressed"}[container]
                use = "every frame a tick" if hz == 10 else "sampled at 10 Hz"
                bags.append((f"real {hz} Hz, {kind}", path, REAL_PIPELINE,
                             f"640x480 rgb8 + 16UC1 (little-endian), {n} frames at {hz} Hz, {use}"))
        synth_dir = work / "synth720"
        print("writing the 1280x720 synthetic bag", flush=True)
        subprocess.run([str(pathlib.Path(args.bin) / "canopy-synth"), "--out", str(synth_dir),
                        "--episodes", "1", "--format", "mcap", "--no-compression", "--width",
                        "1280", "--height", "720", "--camera-hz", "10", "--duration-s",
                        str(synth_s), "--quiet"], check=True)
        synth_bag = next(synth_dir.glob("*.mcap"))
        bags.append(("synthetic 1280x720, MCAP, uncompressed", synth_bag, SYNTH_PIPELINE,
                     f"canopy-synth scene, 1280x720 rgb8 + 16UC1, 10 Hz, {synth_s:g} s"))
        os.sync()  # written pages must be clean for DONTNEED to drop them

        results = []
        for name, bag, pipeline, desc in bags:
            frames_kept, cropped, err = check_equal(tools, bag, pipeline)
            size = bag_bytes(bag)
            print(f"{name}: {frames_kept} frames equal to Open3D's picks (max |d| {err:.2g} m)",
                  flush=True)
            row = dict(name=name, desc=desc, size=size, frames=frames_kept, err=err,
                       cropped=(int(cropped.min()), int(np.median(cropped)), int(cropped.max())),
                       times={})
            for cpus, cores in (("0", "one core"), (None, "all cores")):
                for cache in ("warm", "cold"):
                    times = {"canopy": [], "peer": [], "peer_inner": []}
                    rss = {"canopy": 0.0, "peer": 0.0}
                    order = ["canopy", "peer"]
                    if cache == "warm":  # fill the page cache, untimed
                        run_timed(tools.canopy_cmd(bag, pipeline), cpus)
                    for r in range(reps):
                        for tool in order if r % 2 == 0 else order[::-1]:
                            if cache == "cold":
                                drop_cache(bag)
                            cmd = (tools.canopy_cmd(bag, pipeline) if tool == "canopy"
                                   else tools.peer_cmd(bag, pipeline))
                            wall, peak, text = run_timed(cmd, cpus)
                            times[tool].append(wall)
                            if tool == "peer":  # its own clock: from opening the bag, no imports
                                times["peer_inner"].append(float(text.split()[-1]))
                            rss[tool] = max(rss[tool], peak)
                    row["times"][(cores, cache)] = (times, rss)
                    c, p = statistics.median(times["canopy"]), statistics.median(times["peer"])
                    print(f"  {cores}, {cache}: canopy {c:.2f} s, peer {p:.2f} s ({p / c:.1f}x)",
                          flush=True)
            results.append(row)
        fps_rows = fps_table(tools, args.fps_bench) if args.fps_bench else None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    write_report(args, reps, results, fps_rows, load_start, os.getloadavg(), time.time() - began)


def span(v):
    return f"{statistics.median(v):.2f} ({min(v):.2f}-{max(v):.2f})"


def two_core_rows(results):
    """canopy on one bag, all cores against one core (issue 13 target: >= 1.7x on two cores)."""
    lines = ["## canopy on one bag: all cores against one core", "",
             "The same canopy runs as above (each bag is one process on one bag); ratio = one-core "
             "median / all-core median, and min / min beside it.", "",
             "| bag | cache | one core s | all cores s | ratio of medians | ratio of minima |",
             "|---|---|---|---|---|---|"]
    for r in results:
        for cache in ("warm", "cold"):
            one = r["times"][("one core", cache)][0]["canopy"]
            all_ = r["times"][("all cores", cache)][0]["canopy"]
            lines.append(f"| {r['name']} | {cache} | {span(one)} | {span(all_)} | "
                         f"{statistics.median(one) / statistics.median(all_):.2f}x | "
                         f"{min(one) / min(all_):.2f}x |")
    return lines + [""]


def target_rows(results, fps_rows):
    """Issue 13's targets, each with the figure measured above (warm cache)."""
    by_name = {r["name"]: r for r in results}

    def med(name, cores, tool="canopy"):
        return statistics.median(by_name[name]["times"][(cores, "warm")][0][tool])

    raw, hz30 = "real 10 Hz, MCAP, uncompressed", "real 30 Hz, MCAP, uncompressed"
    lines = ["## Targets (issue 13, warm cache)", "", "| target | measured | met |", "|---|---|---|"]
    if raw in by_name:
        ratio = med(raw, "one core", "peer") / med(raw, "one core")
        ms = 1000 * med(raw, "one core") / by_name[raw]["frames"]
        lines.append(f"| one core, >= 20x the reference's frames/s, {raw} | {ratio:.1f}x "
                     f"({ms:.1f} ms a frame, whole process) | {'yes' if ratio >= 20 else 'no'} |")
        two = med(raw, "one core") / med(raw, "all cores")
        lines.append(f"| two cores on one bag >= 1.7x one core, {raw} | {two:.2f}x | "
                     f"{'yes' if two >= 1.7 else 'no'} |")
    if hz30 in by_name:
        s_gb = med(hz30, "one core") / (by_name[hz30]["size"] / 1e9)
        lines.append(f"| one core, <= 5 s per GB, {hz30} | {s_gb:.1f} s/GB | "
                     f"{'yes' if s_gb <= 5 else 'no'} |")
    if fps_rows:
        row = next((x for x in fps_rows if x.startswith("| 150,000 ")), None)
        if row:
            ms = float(row.split("|")[2])
            lines.append(f"| exact FPS, 256 of 150k points, <= 3 ms | {ms:.2f} ms | "
                         f"{'yes' if ms <= 3 else 'no'} |")
    return lines + [""]


def write_report(args, reps, results, fps_rows, load_start, load_end, elapsed):
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    mode = "--quick" if args.quick else "default"
    lines = [
        "# Benchmarks",
        "",
        "Written by `benches/ingest_e2e.sh` (issue 13 item 1); do not edit by hand: rerun it.",
        "",
    ]
    if args.quick:
        lines += [
            f"> **Quick run** (`--quick`: small bags, {reps} repetition) **on a shared machine**: "
            "other builds ran beside it, so the numbers are noisy; they show that the command "
            "works, not the speed. A quiet-machine run is `benches/ingest_e2e.sh` (5 repetitions).",
            "",
        ]
    lines += [
        f"- Machine: {lscpu()}; {platform.system()} {platform.release()}; load average "
        f"{load_start[0]:.1f} at the start, {load_end[0]:.1f} at the end.",
        f"- Run: {now}, mode {mode}, {reps} repetition(s) per setting, {elapsed / 60:.1f} min.",
        "- canopy: `canopy-ingest` (release) with colour stored; reference: "
        "`tests/python/ingest_peer.py` (rosbags + numpy + Open3D exact FPS; colour not read), "
        "versions pinned in `benches/requirements.txt`. Both read topics, rate, depth range, crop "
        "and N from the same pipeline file (`benches/ingest_e2e.toml`; the synthetic bag: "
        "`pipelines/sample.toml`).",
        "- Whole processes, wall time, interleaved (the order alternates each repetition); "
        "one core = `taskset -c 0` for both; warm = after an untimed run, cold = bag files "
        "dropped from the page cache (`posix_fadvise` DONTNEED) before each run. Peak RSS from "
        "`wait4`. Median (min-max) seconds; ratio = reference median / canopy median. The last "
        "column is the reference's own clock, from opening the bag to its last frame (no "
        "interpreter start, no imports: Open3D's import alone takes seconds).",
        "- Equality: for every bag, canopy's stored clouds equal Open3D's picks frame by frame "
        "(same depth stamps, the same N points; max deviation below), and the reference's cropped "
        "point counts are listed.",
        "",
        "## Bags",
        "",
        "| bag | contents | size | frames kept | cropped points per frame (min / median / max) | max deviation from Open3D, m |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(f"| {r['name']} | {r['desc']} | {r['size'] / 1e6:.1f} MB | {r['frames']} | "
                     f"{r['cropped'][0]:,} / {r['cropped'][1]:,} / {r['cropped'][2]:,} | {r['err']:.1g} |")
    lines += ["", "Real frames: `data_samples/real/rgbd/redwood_livingroom1` (5 frames, cycled; see "
              "its SOURCES.md), written by rosbags.", ""]
    for cores in ("one core", "all cores"):
        for cache in ("warm", "cold"):
            lines += [f"## {cores}, {cache} cache", "",
                      "| bag | canopy s | reference s | ratio | canopy frames/s | reference frames/s "
                      "| canopy s/GB | reference s/GB | peak RSS canopy / reference, MB "
                      "| reference s without start-up |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for r in results:
                times, rss = r["times"][(cores, cache)]
                c, p = statistics.median(times["canopy"]), statistics.median(times["peer"])
                gb = r["size"] / 1e9
                lines.append(
                    f"| {r['name']} | {span(times['canopy'])} | {span(times['peer'])} | "
                    f"{p / c:.1f}x | {r['frames'] / c:.1f} | {r['frames'] / p:.1f} | {c / gb:.1f} "
                    f"| {p / gb:.1f} | {rss['canopy']:.0f} / {rss['peer']:.0f} "
                    f"| {span(times['peer_inner'])} |")
            lines.append("")
    lines += two_core_rows(results)
    lines += target_rows(results, fps_rows)
    if fps_rows:
        lines += ["## FPS alone", "",
                  "256 of K points, best of runs, one process each (`cargo bench --bench fps`, "
                  "`tests/python/fps_reference.py --bench`), on the clouds `benches/fps.rs` "
                  "describes (the Redwood frame 00000 upsampled 2x).", ""] + fps_rows + [""]
    pathlib.Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
