"""Independent reference for canopy's `pca` canonical frame + kNN (benches/canon.rs runs it).

    python3 -m venv /tmp/canon-venv && /tmp/canon-venv/bin/pip install numpy scipy
    cargo bench --bench canon          # writes the clouds, runs this script, compares, prints both rates

or by hand:

    /tmp/canon-venv/bin/python tests/python/canon_reference.py CLOUDS.f32 FRAMES POINTS Q OUT_PREFIX

CLOUDS.f32 holds FRAMES x POINTS x 3 little-endian float32 (metres). For every cloud, the same
definition as canopy (src/canon/pca.rs, ARCHITECTURE.md "Canonicalization"):
    mean = the f64 mean of the f32 points; x_de = x - mean (f64);
    C = x_de^T x_de; numpy.linalg.eigh(C) -> eigenvalues ascending: v1 = the last column, v2 the one
    before; each signed so that sum((x_de . v)^3) > 0; R = [u1, u2, u1 x u2] with u1 = v1 / |v1|,
    u2 = the unit part of v2 orthogonal to u1 (Gram-Schmidt, as columns);
    canonical points = (R^T x_de) rounded to float32;
    kNN: scipy.spatial.cKDTree on the canonical points (f64 of the f32 values), query k = Q
    (the point itself included).
It writes OUT_PREFIX.rot.f64 (FRAMES x 9, row-major R), OUT_PREFIX.knn.u16 (FRAMES x POINTS x Q)
and prints one JSON line: frames, seconds and cpu_seconds of the loop above (file reading
excluded), frames_per_s and frames_per_cpu_s. Run it with OMP_NUM_THREADS=1 (one core; the bench
sets it).
cKDTree orders tied distances its own way; the bench compares neighbour lists up to swaps of
neighbours at equal distance (1e-9 relative).
"""

import json
import sys
import time

import numpy as np
from scipy.spatial import cKDTree


def frame(x):
    """R (3x3) and mean of one cloud (N x 3 float32)."""
    xd = x.astype(np.float64)
    mean = xd.mean(axis=0)
    de = xd - mean
    _, vecs = np.linalg.eigh(de.T @ de)
    v1 = vecs[:, 2]
    v2 = vecs[:, 1]
    if np.sum((de @ v1) ** 3) < 0:
        v1 = -v1
    if np.sum((de @ v2) ** 3) < 0:
        v2 = -v2
    u1 = v1 / np.linalg.norm(v1)
    r2 = v2 - (u1 @ v2) * u1
    u2 = r2 / np.linalg.norm(r2)
    u3 = np.cross(u1, u2)
    return np.stack([u1, u2, u3], axis=1), mean, de


def main():
    if len(sys.argv) != 6:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    path, frames, points, q, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    clouds = np.fromfile(path, dtype="<f4")
    if clouds.size != frames * points * 3:
        sys.exit(f"{path}: {clouds.size} floats, expected {frames} x {points} x 3")
    clouds = clouds.reshape(frames, points, 3)
    rots = np.empty((frames, 3, 3), dtype=np.float64)
    knn = np.empty((frames, points, q), dtype=np.uint16)

    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(frames):
        r, _, de = frame(clouds[i])
        canonical = (de @ r).astype(np.float32)
        _, idx = cKDTree(canonical.astype(np.float64)).query(canonical.astype(np.float64), k=q)
        rots[i] = r
        knn[i] = idx
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0

    rots.tofile(out + ".rot.f64")
    knn.tofile(out + ".knn.u16")
    print(json.dumps({
        "frames": frames,
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "frames_per_s": frames / seconds,
        "frames_per_cpu_s": frames / cpu_seconds,
    }))


if __name__ == "__main__":
    main()
