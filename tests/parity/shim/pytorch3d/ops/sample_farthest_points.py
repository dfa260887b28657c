"""`sample_farthest_points` as documented by pytorch3d: iterative farthest point sampling.

points [B, N, D] -> (selected points [B, K, D], indices [B, K]). Starts at index 0 unless
random_start_point; each next point is the one whose squared distance to the selected set is
largest (first such index on ties). Not exercised by the parity fixture.
"""

import torch


def sample_farthest_points(points, lengths=None, K=50, random_start_point=False):
    B, N, D = points.shape
    if lengths is None:
        lengths = torch.full((B,), N, dtype=torch.int64, device=points.device)
    if isinstance(K, int):
        K = torch.full((B,), K, dtype=torch.int64, device=points.device)
    max_k = int(K.max())
    all_idx = torch.full((B, max_k), -1, dtype=torch.int64, device=points.device)
    for b in range(B):
        n, k = int(lengths[b]), min(int(K[b]), int(lengths[b]))
        pts = points[b, :n]
        start = int(torch.randint(n, (1,))) if random_start_point else 0
        dist = torch.full((n,), float("inf"), dtype=points.dtype, device=points.device)
        sel = start
        for i in range(k):
            all_idx[b, i] = sel
            dist = torch.minimum(dist, ((pts - pts[sel]) ** 2).sum(-1))
            sel = int(torch.argmax(dist))
    gathered = torch.zeros((B, max_k, D), dtype=points.dtype, device=points.device)
    valid = all_idx >= 0
    for b in range(B):
        gathered[b, valid[b]] = points[b, all_idx[b, valid[b]]]
    return gathered, all_idx
