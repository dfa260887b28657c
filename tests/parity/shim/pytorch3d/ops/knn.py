"""`knn_points` as documented by pytorch3d (pytorch3d/ops/knn.py), brute force.

For each point p1[b, i] (i < lengths1[b]) the K nearest points of p2[b] (among the first
lengths2[b]) by squared Euclidean distance. Returns KNN(dists, idx, knn): dists [B, P1, K] squared
distances, idx [B, P1, K] int64 indices into p2, knn [B, P1, K, D] the gathered points (only when
return_nn). With return_sorted (the default) neighbours come nearest first. When p1 is p2 a
point's own index is among its neighbours (distance 0). Ties are broken by the lower index here
(torch.sort is stable); pytorch3d's CUDA/CPU kernels make no promise about ties.
"""

from collections import namedtuple

import torch

KNN = namedtuple("KNN", ["dists", "idx", "knn"])


def knn_points(p1, p2, lengths1=None, lengths2=None, norm=2, K=1, version=-1,
               return_nn=False, return_sorted=True):
    if norm != 2:
        raise NotImplementedError("shim: only norm = 2 (squared L2) is implemented")
    if p1.shape[0] != p2.shape[0] or p1.shape[2] != p2.shape[2]:
        raise ValueError("pts1 and pts2 must have the same batch size and dimension")
    B, P1, _ = p1.shape
    P2 = p2.shape[1]
    # Exact squared distances (difference first, no expansion), [B, P1, P2].
    d = ((p1[:, :, None, :] - p2[:, None, :, :]) ** 2).sum(-1)
    if lengths2 is not None:
        mask = torch.arange(P2, device=p2.device)[None, None, :] >= lengths2[:, None, None]
        d = d.masked_fill(mask, float("inf"))
    dists, idx = torch.sort(d, dim=-1, stable=True)
    dists, idx = dists[..., :K], idx[..., :K]
    if lengths1 is not None:
        rows = torch.arange(P1, device=p1.device)[None, :, None] >= lengths1[:, None, None]
        dists = dists.masked_fill(rows, 0.0)
        idx = idx.masked_fill(rows, -1)
    nn = None
    if return_nn:
        safe = idx.clamp_min(0)
        nn = torch.gather(p2[:, None, :, :].expand(B, P1, P2, p2.shape[2]), 2,
                          safe[..., None].expand(B, P1, K, p2.shape[2]))
    return KNN(dists=dists, idx=idx, knn=nn)
