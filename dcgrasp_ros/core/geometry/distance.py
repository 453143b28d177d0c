"""Normal-signed distances (paper Sec. 3.1), the Distance Profile and the root distance.

The signed distance of a query ``q`` to an object cloud ``(O, N_obj)``: with ``p`` the nearest
object point and ``n`` its outward unit normal, ``d = <n, q - p>``; positive outside, negative
inside (penetration). The nearest neighbour is found without gradient; ``d`` is then recomputed
from the gathered point and normal, so it is differentiable w.r.t. the query (gradient ``n``)."""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.checks import (
    batched_cloud,
    check_finite,
    check_tensor,
)

_NN_CHUNK_ELEMENTS = 1 << 23
"""Pairwise distance elements (B * chunk * P) computed at once: 8 M floats = 32 MiB."""
_KDTREE_MIN_PAIRS = 1 << 20
"""On the CPU, from this many query-point pairs per cloud (Q * P) a k-d tree answers instead
of the pairwise distances (the BPS encoding, 4,096 x 2,048: 13 ms -> 4 ms here)."""


# --------------------------------------------------------------------------------------
# nearest neighbours and signed distances
# --------------------------------------------------------------------------------------
@torch.no_grad()
def nearest_neighbor(query: Tensor, points: Tensor) -> Tuple[Tensor, Tensor]:
    """Index and squared distance of the nearest ``points`` entry for every query.

    ``query: (B, Q, 3)``, ``points: (B, P, 3)`` -> ``(idx (B, Q) long, sqdist (B, Q))``.
    Chunked over Q so that at most ``_NN_CHUNK_ELEMENTS`` pairwise distances exist at once.
    """
    b, q, _ = query.shape
    p = points.shape[1]
    if query.device.type == 'cpu' and q * p >= _KDTREE_MIN_PAIRS and p > 0:
        return _kdtree_nearest(query, points)
    chunk = max(1, _NN_CHUNK_ELEMENTS // max(1, b * p))
    p_sq = (points * points).sum(-1)                                    # (B, P)
    pts_t = points.transpose(1, 2)                                      # (B, 3, P)
    idx_out = torch.empty(b, q, dtype=torch.long, device=query.device)
    d_out = torch.empty(b, q, dtype=query.dtype, device=query.device)
    for s in range(0, q, chunk):
        qc = query[:, s:s + chunk]                                      # (B, c, 3)
        # |q|^2 - 2 q.p + |p|^2; |q|^2 is constant per row, so it is added after the argmin
        d2 = torch.baddbmm(p_sq.unsqueeze(1), qc, pts_t, alpha=-2.0)    # (B, c, P)
        val, idx = d2.min(dim=-1)                                       # (B, c)
        idx_out[:, s:s + chunk] = idx
        d_out[:, s:s + chunk] = (val + (qc * qc).sum(-1)).clamp_min(0.0)
    return idx_out, d_out


def _kdtree_nearest(query: Tensor, points: Tensor) -> Tuple[Tensor, Tensor]:
    """:func:`nearest_neighbor` with a scipy k-d tree per batch (float64, exact)."""
    from scipy.spatial import cKDTree
    q64 = query.detach().double().numpy()
    p64 = points.detach().double().numpy()
    idx = torch.empty(query.shape[:2], dtype=torch.long)
    for i in range(query.shape[0]):
        idx[i] = torch.from_numpy(np.asarray(cKDTree(p64[i]).query(q64[i], k=1)[1], np.int64))
    nearest = _gather(points, idx)
    return idx, ((query - nearest) ** 2).sum(-1)


def _gather(x: Tensor, idx: Tensor) -> Tensor:
    """x: (B, P, C), idx: (B, Q) -> (B, Q, C)."""
    return torch.gather(x, 1, idx.unsqueeze(-1).expand(-1, -1, x.shape[-1]))


def plane_distance(query, points, normals):
    """The signed distance of the paper (Sec. 3.1), ``d = <n, q - p>``: of each query to the
    tangent plane of its object point ``p`` with outward unit normal ``n`` (positive outside).

    ``query``, ``points``, ``normals``: ``(..., 3)`` metres, broadcast against each other
    (numpy or torch) -> ``(...)``. Every signed distance of the project is this formula.
    """
    return ((query - points) * normals).sum(-1)


def neighbour_plane_distance(query: Tensor, points: Tensor, normals: Tensor,
                             idx: Tensor) -> Tensor:
    """:func:`plane_distance` of each query to its given neighbours.

    ``query (B, Q, 3)``; ``points / normals (P, 3)`` (shared) or ``(B, P, 3)`` (per batch);
    ``idx (B, Q, K)`` long -> ``(B, Q, K)`` metres, differentiable w.r.t. all three clouds.
    """
    B, Q, K = idx.shape
    if points.dim() == 2:
        flat = idx.reshape(B, Q * K)
        p = points[flat].view(B, Q, K, 3)
        n = normals[flat].view(B, Q, K, 3)
    else:
        flat = idx.reshape(B, Q * K, 1).expand(B, Q * K, 3)
        p = points.gather(1, flat).view(B, Q, K, 3)
        n = normals.gather(1, flat).view(B, Q, K, 3)
    return plane_distance(query.unsqueeze(2), p, n)                    # (B, Q, K)


def signed_distance(query: Tensor, points: Tensor, normals: Tensor) -> Tuple[Tensor, Tensor]:
    """Normal-signed distance from query points to their nearest object point (Sec. 3.1).

    Args:
        query: ``(B, Q, 3)`` metres (or ``(Q, 3)``, then the outputs are ``(Q,)``).
        points: object points ``(B, P, 3)`` or ``(P, 3)`` shared by the batch, metres.
        normals: outward unit normals, same shape as ``points``.

    Returns:
        ``dist: (B, Q)`` with ``dist = <n_nn, q - p_nn>`` (positive outside, negative inside),
        differentiable w.r.t. ``query``, ``points`` and ``normals``; ``nn_idx: (B, Q)`` long.
    """
    query = check_tensor(query, 'query')
    squeeze = query.ndim == 2
    if squeeze:
        query = query.unsqueeze(0)
    b = query.shape[0]
    if query.shape[1] == 0:
        raise ValueError('query is empty (0 points)')
    check_finite(query, 'query')
    pts = batched_cloud(points, 'points', b, query.dtype, query.device)    # (B, P, 3)
    nrm = batched_cloud(normals, 'normals', b, query.dtype, query.device)  # (B, P, 3)
    if nrm.shape != pts.shape:
        raise ValueError(f'normals must match points in shape, got {tuple(nrm.shape)} vs {tuple(pts.shape)}')
    check_finite(pts, 'points')
    check_finite(nrm, 'normals')
    idx, _ = nearest_neighbor(query.detach(), pts.detach())            # (B, Q)
    dist = plane_distance(query, _gather(pts, idx), _gather(nrm, idx))  # (B, Q) metres
    if squeeze:
        return dist[0], idx[0]
    return dist, idx


def distance_profile(hand_vertices: Tensor, profile_ids: Tensor, points: Tensor,
                     normals: Tensor) -> Tensor:
    """Distance Profile ``D in R^k`` (Sec. 3.1): signed distance of the k pre-sampled hand
    vertices to their nearest object point.

    ``hand_vertices: (B, S, 3)``, ``profile_ids: (k,)`` long in ``[0, S)``,
    ``points/normals: (P, 3)`` or ``(B, P, 3)`` -> ``(B, k)`` metres.
    """
    hand_vertices = check_tensor(hand_vertices, 'hand_vertices', ndims=(3,))
    ids = torch.as_tensor(profile_ids, device=hand_vertices.device)
    if ids.ndim != 1 or ids.numel() == 0 or ids.is_floating_point():
        raise ValueError(f'profile_ids must be a non-empty 1-D integer tensor, got shape '
                         f'{tuple(ids.shape)} dtype {ids.dtype}')
    s = hand_vertices.shape[1]
    if int(ids.min()) < 0 or int(ids.max()) >= s:
        raise ValueError(f'profile_ids must lie in [0, {s}), got range '
                         f'[{int(ids.min())}, {int(ids.max())}]')
    verts = hand_vertices[:, ids.long()]                               # (B, k, 3)
    dist, _ = signed_distance(verts, points, normals)
    return dist                                                        # (B, k)


def root_distance(root: Tensor, points: Tensor) -> Tensor:
    """Root distance ``r`` (Sec. 3.1): Euclidean distance from the root joint (wrist) to the
    nearest object point. ``root: (B, 3)``, ``points: (P, 3)`` or ``(B, P, 3)`` -> ``(B,)``
    metres, differentiable w.r.t. ``root`` and ``points``.
    """
    root = check_tensor(root, 'root', ndims=(2,))
    check_finite(root, 'root')
    b = root.shape[0]
    pts = batched_cloud(points, 'points', b, root.dtype, root.device)  # (B, P, 3)
    check_finite(pts, 'points')
    q = root.unsqueeze(1)                                              # (B, 1, 3)
    idx, _ = nearest_neighbor(q.detach(), pts.detach())                # (B, 1)
    diff = q - _gather(pts, idx)                                       # (B, 1, 3)
    return torch.linalg.vector_norm(diff, dim=-1)[:, 0]                # (B,)
