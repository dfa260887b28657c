#!/usr/bin/env python3
"""Open a canopy dataset with pyarrow, polars and duckdb and check it against its contract.

    python tests/python/check_dataset.py DATASET_DIR [DATASET_DIR ...] [--schema schemas/ingest.json]

Checks, for every dataset directory:
  * meta/info.json has every LeRobot v3.0 key, and its totals agree with the data files,
    meta/tasks.parquet and the episodes table;
  * the data files' column names, order, types and nullability are exactly those of the schema
    file (N and A read from info.json's feature shapes; observation.colors optional), with
    pyarrow, polars and duckdb each;
  * row counts and episode/frame numbering, zstd compression, canopy's key-value metadata,
    and stats.json means/min/max against values recomputed with polars;
  * the episodes table is every meta/episodes/chunk-*/file-*.parquet (in order), each row naming
    the file it is in;
  * every episode's quantiles (stats/<column>/q01..q99 of the episodes table) equal numpy's
    np.quantile (default `linear`) of that episode's values in data/, and stats.json's quantiles
    are LeRobot's aggregate of them (minimum over episodes for q01 q10 q50, maximum for q90 q99);
  * no Parquet file under the dataset directory is outside data/ and meta/ (the parts live in
    the cache beside it), so duckdb's count over DATASET/data/**/*.parquet is the frame count.
Exits 1 (printing every mismatch) if anything disagrees.

CI (the Rust test writes two datasets, with and without colour, then this checks them):
    CANOPY_KEEP_DATASET=/tmp/canopy-ds cargo test --release --test it dataset::keep_datasets_for_python_checks
    python tests/python/check_dataset.py /tmp/canopy-ds/colors /tmp/canopy-ds/plain
 Needs numpy, pyarrow, polars, duckdb
(pandas optional: checks that pandas indexes tasks.parquet by `task`, as LeRobot reads it).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

V3_KEYS = {
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
    "data_path", "video_path", "features",
}
KV_KEYS = [b"canopy.version", b"canopy.stage", b"canopy.config", b"canopy.config_hash", b"canopy.inputs"]
QUANTILES = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)]
STATS_KEYS = {"min", "max", "mean", "std", "count"} | {k for k, _ in QUANTILES}
EPISODE_COLUMNS = [
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
    "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
    "meta/episodes/file_index", "canopy/source_path", "canopy/source_sha256",
    "canopy/source_size_bytes",
]

LEAVES_PA = {
    "bool": pa.bool_(), "int8": pa.int8(), "int16": pa.int16(), "int32": pa.int32(),
    "int64": pa.int64(), "uint8": pa.uint8(), "uint16": pa.uint16(), "uint32": pa.uint32(),
    "uint64": pa.uint64(), "float16": pa.float16(), "float32": pa.float32(),
    "float64": pa.float64(), "string": pa.string(),
}
LEAVES_PL = {
    "bool": pl.Boolean, "int8": pl.Int8, "int16": pl.Int16, "int32": pl.Int32, "int64": pl.Int64,
    "uint8": pl.UInt8, "uint16": pl.UInt16, "uint32": pl.UInt32, "uint64": pl.UInt64,
    "float32": pl.Float32, "float64": pl.Float64, "string": pl.String,
}
LEAVES_DUCK = {
    "bool": "BOOLEAN", "int8": "TINYINT", "int16": "SMALLINT", "int32": "INTEGER",
    "int64": "BIGINT", "uint8": "UTINYINT", "uint16": "USMALLINT", "uint32": "UINTEGER",
    "uint64": "UBIGINT", "float32": "FLOAT", "float64": "DOUBLE", "string": "VARCHAR",
}


def parse_type(s: str, params: dict[str, int]):
    """The schema file's grammar -> (leaf name, [sizes outermost first])."""
    s = s.strip()
    m = re.fullmatch(r"fixed_size_list<(.*),\s*(\w+)>", s)
    if m:
        leaf, sizes = parse_type(m.group(1), params)
        size = m.group(2)
        n = int(size) if size.isdigit() else params[size]
        return leaf, [n] + sizes
    if s not in LEAVES_PA:
        raise ValueError(f"unknown type {s!r}")
    return s, []


def pa_type(leaf: str, sizes: list[int]) -> pa.DataType:
    t = LEAVES_PA[leaf]
    for n in reversed(sizes):
        t = pa.list_(pa.field("item", t, nullable=False), n)
    return t


def pl_type(leaf: str, sizes: list[int]):
    t = LEAVES_PL[leaf]
    for n in reversed(sizes):
        t = pl.Array(t, n)
    return t


class Checker:
    def __init__(self, root: Path):
        self.root = root
        self.errors: list[str] = []

    def expect(self, ok: bool, what: str) -> bool:
        if not ok:
            self.errors.append(f"{self.root}: {what}")
        return ok

    def eq(self, got, want, what: str) -> bool:
        return self.expect(got == want, f"{what}: got {got!r}, want {want!r}")


def expected_columns(doc: dict, info: dict, c: Checker):
    feats = info["features"]
    params = {}
    if "observation.points" in feats:
        params["N"] = feats["observation.points"]["shape"][0]
    if "action" in feats:
        params["A"] = feats["action"]["shape"][0]
    if "neighbors" in feats:
        params["Q"] = feats["neighbors"]["shape"][1]
    cols = []
    for col in doc["columns"]:
        if col.get("optional") and col["name"] not in feats:
            continue
        leaf, sizes = parse_type(col["type"], params)
        cols.append((col["name"], leaf, sizes, col["nullable"], col["shape"]))
    # info.json features: same columns, dtype, shape.
    c.eq(list(feats), [n for n, *_ in cols], "info.json features (names, order)")
    for name, leaf, sizes, _, shape in cols:
        f = feats.get(name, {})
        c.eq(f.get("dtype"), leaf, f"info.json features[{name}].dtype")
        want_shape = [params[s] if isinstance(s, str) else s for s in shape]
        c.eq(f.get("shape"), want_shape, f"info.json features[{name}].shape")
        c.eq(f.get("shape"), sizes or [1], f"info.json features[{name}].shape vs type")
    return cols


def episodes_files(root: Path) -> list[tuple[int, int, Path]]:
    """(chunk, file, path) of every meta/episodes/chunk-N/file-M.parquet, in numeric order."""
    out = []
    for p in (root / "meta/episodes").glob("chunk-*/file-*.parquet"):
        c = re.fullmatch(r"chunk-(\d+)", p.parent.name)
        f = re.fullmatch(r"file-(\d+)\.parquet", p.name)
        if c and f:
            out.append((int(c.group(1)), int(f.group(1)), p))
    return sorted(out)


def values_by_dim(column: pa.ChunkedArray, sizes: list[int], rows: int) -> np.ndarray:
    """A column as [rows, values per row per dimension, dimensions] (integers stay integers)."""
    a = column.combine_chunks()
    for _ in sizes:
        a = a.flatten()
    v = a.to_numpy(zero_copy_only=False)
    last = sizes[-1] if sizes else 1
    return v.reshape(rows, -1, last)


def check_quantiles(c: "Checker", ep_table: pa.Table, ep: list[dict], table: pa.Table,
                    cols, stats: dict) -> None:
    """Per-episode quantiles against numpy, and stats.json's aggregate of them."""
    table = table.sort_by("index")
    F = table.num_rows
    checked = 0
    for n, leaf, sizes, _, _ in cols:
        st = stats.get(n)
        if st is None:
            continue
        c.eq(set(st), STATS_KEYS, f"stats.json {n} keys")
        v = values_by_dim(table.column(n), sizes, F)
        if v.dtype.kind == "f":
            v = v.astype(np.float64)  # canopy interpolates in f64 (numpy would in float32)
        per_episode = []
        for row, e in enumerate(ep):
            x = v[e["dataset_from_index"]:e["dataset_to_index"]].reshape(-1, v.shape[-1])
            want = np.quantile(x, [q for _, q in QUANTILES], axis=0)  # [quantile, dim]
            per_episode.append(want)
            for k, (key, _) in enumerate(QUANTILES):
                col = f"stats/{n}/{key}"
                if not c.expect(col in ep_table.column_names, f"episodes table lacks {col}"):
                    continue
                got = np.asarray(ep_table.column(col)[row].as_py(), dtype=np.float64)
                ok = got.shape == want[k].shape and np.allclose(got, want[k], rtol=1e-12, atol=1e-12)
                c.expect(ok, f"episode {e['episode_index']} {col} = {got.tolist()}, "
                             f"numpy says {want[k].tolist()}")
                checked += 1
        if not per_episode:
            continue
        stacked = np.stack(per_episode)  # [episode, quantile, dim]
        for k, (key, q) in enumerate(QUANTILES):
            want = stacked[:, k].min(axis=0) if q <= 0.5 else stacked[:, k].max(axis=0)
            got = np.asarray(st.get(key, []), dtype=np.float64)
            c.expect(got.shape == want.shape and np.allclose(got, want, rtol=1e-12, atol=1e-12),
                     f"stats.json {n}.{key} = {got.tolist()}, aggregate of episodes {want.tolist()}")
    c.expect(checked > 0, "no quantiles checked")


def check(root: Path, doc: dict) -> list[str]:
    c = Checker(root)
    info = json.loads((root / "meta/info.json").read_text())
    c.eq(set(info), V3_KEYS, "info.json keys")
    c.eq(info.get("codebase_version"), "v3.0", "codebase_version")
    c.eq(info.get("video_path"), None, "video_path")
    E, F, T = info["total_episodes"], info["total_frames"], info["total_tasks"]
    c.eq(info.get("splits"), {"train": f"0:{E}"}, "splits")
    cols = expected_columns(doc, info, c)
    names = [n for n, *_ in cols]

    # ---- the dataset directory holds the dataset only --------------------------------------
    stray = [str(p.relative_to(root)) for p in root.rglob("*.parquet")
             if p.relative_to(root).parts[0] not in ("data", "meta")]
    c.eq(stray, [], "parquet files outside data/ and meta/")

    # ---- pyarrow -------------------------------------------------------------------------
    ep_files = episodes_files(root)
    c.expect(bool(ep_files), "no meta/episodes/chunk-*/file-*.parquet")
    parts = []
    for ch, fi, p in ep_files:
        t = pq.read_table(p)
        here = list(zip(t.column("meta/episodes/chunk_index").to_pylist(),
                        t.column("meta/episodes/file_index").to_pylist()))
        c.eq(here, [(ch, fi)] * t.num_rows, f"{p}: meta/episodes/chunk_index, file_index")
        parts.append(t)
    episodes = pa.concat_tables(parts) if parts else pa.table({})
    for col in EPISODE_COLUMNS:
        c.expect(col in episodes.column_names, f"episodes table lacks {col}")
    ep = episodes.to_pylist()
    c.eq(len(ep), E, "episodes table rows")
    c.eq([e["episode_index"] for e in ep], list(range(E)), "episodes table episode_index")
    c.eq(sum(e["length"] for e in ep), F, "episodes table total length")
    tasks = pq.read_table(root / "meta/tasks.parquet")
    c.eq(tasks.num_rows, T, "tasks.parquet rows")
    c.eq(tasks.column("task_index").to_pylist(), list(range(T)), "tasks.parquet task_index")
    task_of = dict(zip(tasks.column("task").to_pylist(), tasks.column("task_index").to_pylist()))

    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in ep})
    paths = [root / info["data_path"].format(chunk_index=ch, file_index=fi) for ch, fi in files]
    want_pa = pa.schema([pa.field(n, pa_type(l, s), nullable=nl) for n, l, s, nl, _ in cols])
    rows = 0
    for p in paths:
        md = pq.read_metadata(p)
        rows += md.num_rows
        schema = pq.read_schema(p).remove_metadata()
        c.expect(schema.equals(want_pa), f"pyarrow schema of {p.name}:\n{schema}\nwant:\n{want_pa}")
        c.eq([str(f.type) for f in schema], [str(f.type) for f in want_pa], f"pyarrow types of {p}")
        kv = md.metadata or {}
        for k in KV_KEYS:
            c.expect(k in kv, f"{p}: key-value metadata lacks {k.decode()}")
        if b"canopy.inputs" in kv:
            inputs = json.loads(kv[b"canopy.inputs"])
            here = [e for e in ep if root / info["data_path"].format(
                chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]) == p]
            c.eq([i["sha256"] for i in inputs], [e["canopy/source_sha256"] for e in here],
                 f"{p}: canopy.inputs")
            c.expect(all(set(i) == {"path", "sha256", "size_bytes"} for i in inputs),
                     f"{p}: canopy.inputs entries")
        for rg in range(md.num_row_groups):
            for ci in range(md.num_columns):
                comp = md.row_group(rg).column(ci).compression
                c.eq(comp, "ZSTD", f"{p}: row group {rg} column {ci} compression")
    c.eq(rows, F, "rows in data files (footers)")
    dataset = pads.dataset(root / "data", format="parquet")
    c.eq(dataset.count_rows(), F, "pyarrow.dataset rows over data/")
    table = dataset.to_table()
    c.eq(table.column_names, names, "pyarrow column names")
    for n in names:
        c.eq(table.column(n).null_count, 0, f"pyarrow nulls in {n}")
    idx = table.column("index").to_pylist()
    c.eq(sorted(idx), list(range(F)), "index values")
    by_index = sorted(zip(idx, table.column("episode_index").to_pylist(),
                          table.column("frame_index").to_pylist(),
                          table.column("task_index").to_pylist()))
    for e in ep:
        sl = by_index[e["dataset_from_index"]:e["dataset_to_index"]]
        c.expect(all(r[1] == e["episode_index"] for r in sl), f"episode {e['episode_index']}: episode_index")
        c.eq([r[2] for r in sl], list(range(e["length"])), f"episode {e['episode_index']}: frame_index")
        want_t = task_of.get(e["tasks"][0]) if e["tasks"] else None
        c.expect(all(r[3] == want_t for r in sl), f"episode {e['episode_index']}: task_index")
    stats = json.loads((root / "meta/stats.json").read_text())
    check_quantiles(c, episodes, ep, table, cols, stats)

    # ---- polars --------------------------------------------------------------------------
    df = pl.read_parquet(str(root / "data" / "**" / "*.parquet"))
    c.eq(df.height, F, "polars rows")
    c.eq(df.columns, names, "polars column names")
    for n, l, s, _, _ in cols:
        want = pl_type(l, s)
        c.expect(df.schema[n] == want, f"polars dtype of {n}: got {df.schema[n]}, want {want}")
    c.eq(df.null_count().sum_horizontal().item(), 0, "polars nulls")
    c.eq(sorted(stats), sorted(names), "stats.json features")
    for n, l, s, _, _ in cols:
        st = stats.get(n)
        if st is None:
            continue
        col = pl.col(n)
        # Reduce to the last axis: (rows * prod(other axes), last) values.
        for _ in s[:-1]:
            col = col.arr.explode()
        if s:
            dims = s[-1]
            exprs = [col.arr.get(d).cast(pl.Float64) for d in range(dims)]
        else:
            dims, exprs = 1, [col.cast(pl.Float64)]
        c.eq(st["count"], [F], f"stats.json {n}.count")
        for d, e in enumerate(exprs):
            r = df.select(e.alias("v")).select(
                pl.col("v").min().alias("min"), pl.col("v").max().alias("max"),
                pl.col("v").mean().alias("mean"), pl.col("v").std(ddof=0).alias("std")).row(0)
            for k, got in zip(["min", "max", "mean", "std"], r):
                want = st[k][d]
                tol = 1e-6 * max(1.0, abs(want)) if k in ("mean", "std") else 0.0
                if n == "timestamp_ns" and k in ("mean", "std"):
                    tol = 1e-6 * max(1.0, abs(want)) + 1e3
                c.expect(math.isclose(got, want, rel_tol=0, abs_tol=tol) or got == want,
                         f"stats.json {n}.{k}[{d}] = {want}, polars says {got}")

    # ---- duckdb --------------------------------------------------------------------------
    con = duckdb.connect()
    glob = str(root / "data" / "*" / "*.parquet")
    c.eq(con.execute(f"SELECT count(*) FROM read_parquet('{glob}')").fetchone()[0], F, "duckdb rows")
    # The query the README gives users.
    every = str(root / "data" / "**" / "*.parquet")
    c.eq(con.execute(f"SELECT count(*) FROM '{every}'").fetchone()[0], F, "duckdb rows of data/**/*.parquet")
    desc = con.execute(f"DESCRIBE SELECT * FROM read_parquet('{glob}')").fetchall()
    c.eq([d[0] for d in desc], names, "duckdb column names")
    for (name, leaf, sizes, _, _), d in zip(cols, desc):
        dtype = d[1]
        base = LEAVES_DUCK[leaf]
        # duckdb reads Parquet lists as LIST (T[]) or, from the Arrow schema, ARRAY (T[n]).
        lists = re.findall(r"\[(\d*)\]", dtype)
        c.expect(dtype.startswith(base) and len(lists) == len(sizes),
                 f"duckdb type of {name}: {dtype}, want {base} with {len(sizes)} list levels")
        if sizes:
            lens = con.execute(f'SELECT min(len("{name}")), max(len("{name}")) FROM read_parquet(\'{glob}\')').fetchone()
            c.eq(lens, (sizes[0], sizes[0]), f"duckdb lengths of {name}")
        if len(sizes) == 2:
            lens = con.execute(f'SELECT min(len("{name}"[1])), max(len("{name}"[1])) FROM read_parquet(\'{glob}\')').fetchone()
            c.eq(lens, (sizes[1], sizes[1]), f"duckdb inner lengths of {name}")
    c.eq(con.execute(f"SELECT count(DISTINCT episode_index) FROM read_parquet('{glob}')").fetchone()[0], E,
         "duckdb episodes")
    ep_glob = str(root / "meta/episodes" / "*" / "*.parquet")
    c.eq(con.execute(f"SELECT sum(length) FROM read_parquet('{ep_glob}')").fetchone()[0], F,
         "duckdb episodes table length")
    c.eq(con.execute(f"SELECT count(*) FROM read_parquet('{root / 'meta/tasks.parquet'}')").fetchone()[0], T,
         "duckdb tasks")

    # ---- pandas (LeRobot reads tasks.parquet with it) -------------------------------------
    try:
        import pandas as pd
    except ImportError:
        pd = None
    if pd is not None:
        t = pd.read_parquet(root / "meta/tasks.parquet")
        c.eq(t.index.name, "task", "pandas index of tasks.parquet")
        c.eq(list(t.columns), ["task_index"], "pandas columns of tasks.parquet")
    return c.errors


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("datasets", nargs="+", type=Path)
    ap.add_argument("--schema", type=Path,
                    default=Path(__file__).resolve().parents[2] / "schemas" / "ingest.json")
    args = ap.parse_args()
    doc = json.loads(args.schema.read_text())
    errors: list[str] = []
    for root in args.datasets:
        try:
            errs = check(root, doc)
        except Exception as e:  # a missing file or an unreadable table is a mismatch too
            errs = [f"{root}: {type(e).__name__}: {e}"]
        errors += errs
        print(f"{'FAIL' if errs else 'ok  '} {root}")
    for e in errors:
        print(e, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
