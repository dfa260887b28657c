#!/usr/bin/env python3
"""Decode canopy-synth's sample bags with independent readers and compare with manifest.json.

rosbag2 sqlite3 directories are read with `rosbags` (its own Humble type store, not our schema
text); bare .mcap files with `mcap` + `mcap-ros2-support`, which decodes with the `ros2msg`
schemas we embed. For every episode: the same topics and types, the same message counts, the
same serialized bytes (SHA-256 over each topic's messages in order) and, for image topics, the
same pixel bytes after decoding (SHA-256 over the `data` fields).

    python tests/python/check_samples.py data_samples/bags
"""
import hashlib
import json
import sys
from pathlib import Path


def read_rosbag2(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    out = {}
    with AnyReader([path], default_typestore=store) as reader:
        for conn, _t, raw in reader.messages(connections=reader.connections):
            topic = out.setdefault(
                conn.topic,
                {"type": conn.msgtype, "count": 0, "cdr": hashlib.sha256(), "data": None},
            )
            topic["count"] += 1
            topic["cdr"].update(raw)
            if conn.msgtype in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
                msg = reader.deserialize(raw, conn.msgtype)
                topic["data"] = topic["data"] or hashlib.sha256()
                topic["data"].update(bytes(msg.data))
    return out


def read_mcap(path: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            topic = out.setdefault(
                channel.topic,
                {"type": schema.name, "count": 0, "cdr": hashlib.sha256(), "data": None},
            )
            topic["count"] += 1
            topic["cdr"].update(message.data)
            if schema.name in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
                topic["data"] = topic["data"] or hashlib.sha256()
                topic["data"].update(bytes(decoded.data))
    return out


def main() -> int:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "data_samples/bags")
    manifest = json.loads((root / "manifest.json").read_text())
    failures = []
    checked = 0
    for name, expected in sorted(manifest["episodes"].items()):
        path = root / name
        got = read_mcap(path) if name.endswith(".mcap") else read_rosbag2(path)
        want = expected["topics"]
        if sorted(got) != sorted(want):
            failures.append(f"{name}: topics {sorted(got)} != {sorted(want)}")
            continue
        for topic, w in sorted(want.items()):
            g = got[topic]
            checks = [
                ("type", g["type"], w["type"]),
                ("count", g["count"], w["count"]),
                ("cdr_sha256", g["cdr"].hexdigest(), w["cdr_sha256"]),
            ]
            if "data_sha256" in w:
                checks.append(("data_sha256", g["data"] and g["data"].hexdigest(), w["data_sha256"]))
            for what, a, b in checks:
                checked += 1
                if a != b:
                    failures.append(f"{name} {topic} {what}: reader {a} != manifest {b}")
        print(f"{name}: {len(want)} topics, {sum(t['count'] for t in want.values())} messages ok"
              if not any(f.startswith(name) for f in failures) else f"{name}: MISMATCH")
    for f in failures:
        print("FAIL", f)
    print(f"{checked - len(failures)} passed, {len(failures)} failed")
    return 1 if failures or checked == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
