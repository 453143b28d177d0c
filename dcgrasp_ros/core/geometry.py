"""Point-cloud geometry: normal-signed distances (paper Sec. 3.1), Distance Profile, root
distance, normal estimation, downsampling, cloud cleaning, and a grid signed-distance field.

Conventions
-----------
* Metres throughout. Batched torch tensors are batch-first: ``query: (B, Q, 3)``.
* The signed distance of a query point ``q`` to an object cloud ``(O, N_obj)`` is the one of
  the paper (Sec. 3.1 and 3.3): with ``p`` the nearest object point and ``n`` its outward unit
  normal, ``d = <n, q - p>``; positive outside, negative inside (penetration).
* The nearest neighbour is found without gradient (it is piecewise constant); the distance is
  then recomputed from the gathered point and normal, so ``d`` is differentiable w.r.t. the
  query (gradient ``n``), the object points and the normals.
* Randomness only from a generator passed by the caller (``torch.Generator`` or
  ``numpy.random.Generator``); no global seeding.

Only numpy, scipy, torch and (for meshes) trimesh are used; no ``rtree``/``embree``.
"""
from __future__ import annotations

import functools
from typing import Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor

ArrayLike = Union[np.ndarray, Tensor]

MIN_POINTS = 32
"""Fewest points an object cloud may have after cleaning."""

_NN_CHUNK_ELEMENTS = 1 << 23
"""Pairwise distance elements (B * chunk * P) computed at once: 8 M floats = 32 MiB."""


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _check_tensor(x, name: str, last: int = 3, ndims=(2, 3)) -> Tensor:
    if not isinstance(x, Tensor):
        raise ValueError(f'{name} must be a torch.Tensor, got {type(x).__name__}; '
                         f'convert with torch.as_tensor(...)')
    if x.ndim not in ndims or x.shape[-1] != last:
        shapes = ' or '.join(('(B, N, %d)' if d == 3 else '(N, %d)') % last for d in sorted(ndims, reverse=True))
        raise ValueError(f'{name} must have shape {shapes}, got {tuple(x.shape)}')
    if not x.is_floating_point():
        raise ValueError(f'{name} must be a floating-point tensor, got dtype {x.dtype}')
    return x


def _check_finite(x: Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).any(dim=-1).sum())
        raise ValueError(f'{name} contains {bad} non-finite (NaN/inf) rows; '
                         f'clean the input with geometry.clean_cloud first')


def _batched_cloud(points: Tensor, name: str, batch: int, dtype, device) -> Tensor:
    """(P,3) or (B,P,3) -> (B,P,3) (a broadcast view for (P,3))."""
    points = _check_tensor(points, name).to(dtype=dtype, device=device)
    if points.ndim == 2:
        points = points.unsqueeze(0).expand(batch, -1, -1)
    elif points.shape[0] != batch:
        raise ValueError(f'{name} has batch size {points.shape[0]} but the query has {batch}; '
                         f'pass (P, 3) to share one cloud or (B, P, 3) with the same B')
    if points.shape[1] == 0:
        raise ValueError(f'{name} is empty (0 points); an object needs at least {MIN_POINTS}')
    return points


def _to_numpy(x: ArrayLike, name: str, dtype=np.float64) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric (P, 3) array: {exc}') from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f'{name} must have shape (P, 3), got {arr.shape}')
    return arr


def _like(arr: np.ndarray, ref: ArrayLike):
    """Return ``arr`` as the same kind (ndarray/tensor), dtype and device as ``ref``."""
    if isinstance(ref, Tensor):
        return torch.as_tensor(arr, dtype=ref.dtype, device=ref.device)
    ref_dtype = ref.dtype if isinstance(ref, np.ndarray) and np.issubdtype(ref.dtype, np.floating) \
        else np.float32
    return np.ascontiguousarray(arr, dtype=ref_dtype)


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


def _gather(x: Tensor, idx: Tensor) -> Tensor:
    """x: (B, P, C), idx: (B, Q) -> (B, Q, C)."""
    return torch.gather(x, 1, idx.unsqueeze(-1).expand(-1, -1, x.shape[-1]))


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
    query = _check_tensor(query, 'query')
    squeeze = query.ndim == 2
    if squeeze:
        query = query.unsqueeze(0)
    b = query.shape[0]
    if query.shape[1] == 0:
        raise ValueError('query is empty (0 points)')
    _check_finite(query, 'query')
    pts = _batched_cloud(points, 'points', b, query.dtype, query.device)    # (B, P, 3)
    nrm = _batched_cloud(normals, 'normals', b, query.dtype, query.device)  # (B, P, 3)
    if nrm.shape != pts.shape:
        raise ValueError(f'normals must match points in shape, got {tuple(nrm.shape)} vs {tuple(pts.shape)}')
    _check_finite(pts, 'points')
    _check_finite(nrm, 'normals')
    idx, _ = nearest_neighbor(query.detach(), pts.detach())            # (B, Q)
    p_nn = _gather(pts, idx)                                           # (B, Q, 3)
    n_nn = _gather(nrm, idx)                                           # (B, Q, 3)
    dist = ((query - p_nn) * n_nn).sum(-1)                             # (B, Q) metres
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
    hand_vertices = _check_tensor(hand_vertices, 'hand_vertices', ndims=(3,))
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
    root = _check_tensor(root, 'root', ndims=(2,))
    _check_finite(root, 'root')
    b = root.shape[0]
    pts = _batched_cloud(points, 'points', b, root.dtype, root.device)  # (B, P, 3)
    _check_finite(pts, 'points')
    q = root.unsqueeze(1)                                              # (B, 1, 3)
    idx, _ = nearest_neighbor(q.detach(), pts.detach())                # (B, 1)
    diff = q - _gather(pts, idx)                                       # (B, 1, 3)
    return torch.linalg.vector_norm(diff, dim=-1)[:, 0]                # (B,)


# --------------------------------------------------------------------------------------
# cloud cleaning, normals, downsampling (numpy / scipy; CPU)
# --------------------------------------------------------------------------------------
def clean_cloud(points: ArrayLike, normals: Optional[ArrayLike] = None
                ) -> Tuple[ArrayLike, Optional[ArrayLike]]:
    """Drop rows with non-finite coordinates (or non-finite / zero normals), renormalise the
    normals, and refuse clouds no algorithm can use.

    Refused with ``ValueError``: wrong shape, fewer than ``MIN_POINTS`` (32) valid points,
    all points (nearly) equal, or collinear points (second principal extent < 1e-3 of the
    first). Planar clouds (a plate, a single depth-camera view of a flat face) are accepted.
    Returns the same array kind (numpy / torch) and dtype as given.
    """
    pts = _to_numpy(points, 'points')
    if pts.shape[0] == 0:
        raise ValueError(f'points is empty (0 rows); an object cloud needs at least {MIN_POINTS} points')
    keep = np.isfinite(pts).all(axis=1)
    nrm = None
    if normals is not None:
        nrm = _to_numpy(normals, 'normals')
        if nrm.shape != pts.shape:
            raise ValueError(f'normals must have the same shape as points {pts.shape}, got {nrm.shape}')
        keep &= np.isfinite(nrm).all(axis=1)
        norm = np.linalg.norm(np.where(np.isfinite(nrm), nrm, 0.0), axis=1)
        keep &= norm > 1e-12
    pts = pts[keep]
    if pts.shape[0] < MIN_POINTS:
        raise ValueError(f'points has {pts.shape[0]} valid (finite) rows after dropping '
                         f'{int((~keep).sum())} invalid ones; at least {MIN_POINTS} are needed')
    centred = pts - pts.mean(axis=0)
    extent = float(np.abs(centred).max())
    if extent < 1e-9:
        raise ValueError('points are all equal (degenerate cloud, extent < 1e-9 m); '
                         'an object needs a surface')
    sv = np.linalg.svd(centred / extent, compute_uv=False)            # principal extents
    if sv[1] < 1e-3 * sv[0]:
        raise ValueError(f'points are collinear (principal extents {sv.round(6).tolist()}); '
                         f'an object cloud must span at least a plane')
    out_n = None
    if nrm is not None:
        nrm = nrm[keep]
        out_n = _like(nrm / np.linalg.norm(nrm, axis=1, keepdims=True), normals)
    return _like(pts, points), out_n


def _pca_normals(pts: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Unoriented normals: the smallest-eigenvalue eigenvector of each neighbourhood."""
    neigh = pts[nbr]                                                   # (P, k, 3)
    centred = neigh - neigh.mean(axis=1, keepdims=True)
    cov = np.einsum('pki,pkj->pij', centred, centred)                  # (P, 3, 3)
    _, vecs = np.linalg.eigh(cov)                                      # ascending eigenvalues
    n = vecs[:, :, 0]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def estimate_normals(points: ArrayLike, k: int = 16, *, viewpoint: Optional[ArrayLike] = None
                     ) -> np.ndarray:
    """Outward unit normals for a cloud without normals.

    1. PCA over the ``k`` nearest neighbours (scipy cKDTree) gives unoriented normals.
    2. Orientation is propagated over a minimum spanning tree of the symmetric kNN graph
       (Hoppe et al. 1992) with edge cost ``1 - |n_i . n_j| + |n_i . e_ij|`` (``e_ij`` the unit
       edge): the second term makes edges that cross a thin wall (displacement along the
       normal) expensive, so orientation does not leak between the two sides of a slab.
    3. Per connected component the global sign is fixed: with ``viewpoint`` (e.g. the camera
       at the origin for a single depth view) normals face the viewpoint; otherwise the sign
       makes ``sum_i <n_i, p_i - c>`` positive (divergence theorem: for a closed outward
       surface the sum is 3 V / A * P > 0, also for non-convex shapes like a torus).

    ``points: (P, 3)`` -> ``(P, 3)`` float array of the input dtype (float32 for non-floats).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
    from scipy.spatial import cKDTree

    pts = _to_numpy(points, 'points')
    if not np.isfinite(pts).all():
        raise ValueError('points contains non-finite rows; clean it with geometry.clean_cloud first')
    p = pts.shape[0]
    if not isinstance(k, (int, np.integer)) or k < 3:
        raise ValueError(f'k must be an integer >= 3, got {k!r}')
    if p < MIN_POINTS:
        raise ValueError(f'points has {p} rows; estimating normals needs at least {MIN_POINTS}')
    k_eff = int(min(k, p - 1))
    tree = cKDTree(pts)
    _, nbr = tree.query(pts, k=k_eff + 1)                              # (P, k+1), self first
    nbr = nbr[:, 1:]
    normals = _pca_normals(pts, np.concatenate([np.arange(p)[:, None], nbr], axis=1))

    rows = np.repeat(np.arange(p), k_eff)
    cols = nbr.reshape(-1)
    edge = pts[cols] - pts[rows]
    edge /= np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-12)
    cost = (1.0 - np.abs((normals[rows] * normals[cols]).sum(1))
            + 0.5 * (np.abs((normals[rows] * edge).sum(1)) + np.abs((normals[cols] * edge).sum(1)))
            + 1e-6)
    graph = coo_matrix((cost, (rows, cols)), shape=(p, p)).tocsr()
    graph = graph.maximum(graph.T)                                     # symmetric kNN graph
    mst = minimum_spanning_tree(graph)
    mst = mst + mst.T
    n_comp, labels = connected_components(mst, directed=False)
    centroid = pts.mean(axis=0)
    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    for c in range(n_comp):
        members = np.nonzero(labels == c)[0]
        # seed: the member farthest from the centroid; its outward normal points away from it
        seed = members[np.argmax(np.linalg.norm(pts[members] - centroid, axis=1))]
        order, pred = breadth_first_order(mst, seed, directed=False, return_predecessors=True)
        for node in order[1:]:                                         # parents come first
            if normals[node] @ normals[pred[node]] < 0.0:
                normals[node] = -normals[node]
        if vp is not None:
            score = ((vp - pts[members]) * normals[members]).sum()
        else:
            score = ((pts[members] - pts[members].mean(axis=0)) * normals[members]).sum()
        if score < 0.0:
            normals[members] = -normals[members]
    return _like(normals, points) if not isinstance(points, Tensor) else normals.astype(np.float32)


def _generator_int(generator, high: int) -> int:
    if generator is None:
        return 0
    if isinstance(generator, torch.Generator):
        return int(torch.randint(high, (1,), generator=generator))
    if isinstance(generator, np.random.Generator):
        return int(generator.integers(high))
    raise ValueError(f'generator must be a torch.Generator, numpy.random.Generator or None, '
                     f'got {type(generator).__name__}')


def farthest_point_indices(points: np.ndarray, num: int, generator=None) -> np.ndarray:
    """Farthest point sampling: ``num`` indices into ``points (P, 3)``; the first index is
    drawn from ``generator`` (index 0 when None), the rest is deterministic."""
    p = points.shape[0]
    if num >= p:
        return np.arange(p)
    pts = np.ascontiguousarray(points, dtype=np.float64)               # (P, 3)
    out = np.empty(num, dtype=np.int64)
    cur = _generator_int(generator, p)
    best = np.full(p, np.inf)
    diff = np.empty_like(pts)
    d = np.empty(p)
    for i in range(num):                 # numpy: no thread start-up per step on busy cores
        out[i] = cur
        np.subtract(pts, pts[cur], out=diff)
        np.einsum('ij,ij->i', diff, diff, out=d)
        np.minimum(best, d, out=best)
        cur = int(best.argmax())
    return out


def _voxel_keys(pts: np.ndarray, origin: np.ndarray, pitch: float) -> np.ndarray:
    ijk = np.floor((pts - origin) / pitch).astype(np.int64)            # (P, 3)
    dims = ijk.max(axis=0) + 1
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def voxel_indices(points: np.ndarray, pitch: float) -> np.ndarray:
    """One representative per occupied voxel of edge ``pitch``: the point nearest to the
    mean of its voxel (a real point, so its normal stays a real normal). Sorted indices."""
    keys = _voxel_keys(points, points.min(axis=0), pitch)              # (P,)
    order = np.argsort(keys, kind='stable')
    ks = keys[order]
    start = np.ones(ks.shape[0], dtype=bool)
    start[1:] = ks[1:] != ks[:-1]
    starts = np.nonzero(start)[0]                                      # (V,)
    group = np.cumsum(start) - 1                                       # voxel id per sorted row
    counts = np.diff(np.append(starts, ks.shape[0]))
    ps = points[order]                                                 # (P, 3) sorted by voxel
    means = np.add.reduceat(ps, starts, axis=0) / counts[:, None]      # (V, 3)
    dist = ((ps - means[group]) ** 2).sum(1)                           # (P,)
    best = np.minimum.reduceat(dist, starts)                           # (V,)
    hit = dist <= best[group]
    first_hit = np.ones(hit.shape[0], dtype=bool)                      # first hit per voxel
    cum = np.cumsum(hit)
    before = np.concatenate([[0], cum[:-1]])[starts]                   # hits before each voxel
    first_hit = hit & ((cum - before[group]) == 1)
    return np.sort(order[first_hit])


def _voxel_count(points: np.ndarray, pitch: float) -> int:
    return int(np.unique(_voxel_keys(points, points.min(axis=0), pitch)).shape[0])


def _pitch_for(points: np.ndarray, target: int) -> float:
    """Smallest voxel pitch (bisection on a log scale) with at most ``target`` occupied
    voxels. The search runs on a strided subset of at most 100 k points (occupancy at the
    target pitch is then already saturated), and the pitch is grown on the full cloud until
    the bound holds."""
    extent = float(np.ptp(points, axis=0).max())
    sub = points[::max(1, points.shape[0] // 100_000)]
    lo, hi = extent * 1e-5, extent * 1.01                              # hi: one voxel per axis
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        if _voxel_count(sub, mid) > target:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.01:
            break
    if sub.shape[0] < points.shape[0]:
        while _voxel_count(points, hi) > target:
            hi *= 1.05
    return hi


def downsample(points: ArrayLike, normals: Optional[ArrayLike], max_points: int, *,
               method: str = 'fps', generator=None) -> Tuple[ArrayLike, Optional[ArrayLike]]:
    """Reduce a cloud to at most ``max_points`` points (clouds already small enough are
    returned unchanged, as copies).

    ``method="fps"``: farthest point sampling (start index from ``generator``). Clouds larger
    than ``16 * max_points`` are first reduced on a voxel grid to about ``8 * max_points``
    points, which bounds time and memory (1 M points: about a second).
    ``method="voxel"``: one real point per occupied voxel, at the smallest pitch that gives at
    most ``max_points`` voxels (bisection).
    Points are kept (not averaged), and so are their normals. Returns the input kinds.
    """
    pts = _to_numpy(points, 'points')
    if not isinstance(max_points, (int, np.integer)) or max_points < 1:
        raise ValueError(f'max_points must be a positive integer, got {max_points!r}')
    if method not in ('fps', 'voxel'):
        raise ValueError(f'method must be "fps" or "voxel", got {method!r}')
    if normals is not None:
        nrm_shape = np.shape(normals)
        if tuple(nrm_shape) != pts.shape:
            raise ValueError(f'normals must have the same shape as points {pts.shape}, got {tuple(nrm_shape)}')
    if not np.isfinite(pts).all():
        raise ValueError('points contains non-finite rows; clean it with geometry.clean_cloud first')
    p = pts.shape[0]
    if p <= max_points:
        idx = np.arange(p)
    elif method == 'voxel':
        idx = voxel_indices(pts, _pitch_for(pts, max_points))
        if idx.shape[0] > max_points:                                  # guard: grid alignment
            idx = idx[farthest_point_indices(pts[idx], max_points, generator)]
    else:
        base = np.arange(p)
        if p > 16 * max_points:
            base = voxel_indices(pts, _pitch_for(pts, 8 * max_points))
        idx = base[farthest_point_indices(pts[base], max_points, generator)]
    out_p = _like(pts[idx], points)
    out_n = None
    if normals is not None:
        nrm = normals[torch.as_tensor(idx)] if isinstance(normals, Tensor) else np.asarray(normals)[idx]
        out_n = nrm.clone() if isinstance(nrm, Tensor) else np.array(nrm, copy=True)
    return out_p, out_n


# --------------------------------------------------------------------------------------
# triangle meshes: closest points, winding numbers, mesh signed distance (numpy; no rtree)
# --------------------------------------------------------------------------------------
def closest_point_on_triangles(query: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest point on each triangle to each query (Ericson, Real-Time Collision Detection
    5.1.5), vectorised: ``query (N, 3)``, ``tri (N, 3, 3)`` -> ``(N, 3)``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, query - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = query - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = query - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide='ignore', invalid='ignore'):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v[:, None] + ac * w[:, None]                    # face interior
        # edge regions (checked in reverse priority so that vertices win last)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out = np.where(m[:, None], b + (c - b) * np.nan_to_num(t_bc)[:, None], out)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(m[:, None], a + ac * np.nan_to_num(t_ac)[:, None], out)
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(m[:, None], a + ab * np.nan_to_num(t_ab)[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out


def winding_number(vertices: np.ndarray, faces: np.ndarray, query: np.ndarray,
                   chunk_elements: int = 1 << 18) -> np.ndarray:
    """Generalised winding number (Jacobson et al. 2013) of a triangle mesh at each query:
    ``sum_f Omega_f(q) / 4 pi`` with the solid angle of Van Oosterom and Strackee. 1 inside a
    closed outward-oriented mesh, 0 outside (robust to small holes). ``(Q,)``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
    tri = v[f]                                                         # (F, 3, 3)
    ta, tb, tc = tri[:, 0], tri[:, 1], tri[:, 2]
    out = np.zeros(q.shape[0])
    chunk = max(1, chunk_elements // max(1, f.shape[0]))
    dot = functools.partial(np.einsum, 'ijk,ijk->ij')
    for s in range(0, q.shape[0], chunk):
        qc = q[s:s + chunk, None]                                      # (c, 1, 3)
        a, b, c = ta - qc, tb - qc, tc - qc                            # (c, F, 3)
        la, lb, lc = np.sqrt(dot(a, a)), np.sqrt(dot(b, b)), np.sqrt(dot(c, c))
        det = dot(a, np.cross(b, c))
        den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
        out[s:s + chunk] = np.arctan2(det, den).sum(-1) / (2.0 * np.pi)
    return out


def points_inside_mesh(vertices: np.ndarray, faces: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Boolean ``(Q,)``: winding number > 0.5. Queries outside the mesh's bounding box are
    answered without computing it."""
    v = np.asarray(vertices, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(q.shape[0], dtype=bool)
    in_box = ((q >= v.min(0)) & (q <= v.max(0))).all(1)
    if in_box.any():
        inside[in_box] = winding_number(v, faces, q[in_box]) > 0.5
    return inside


class MeshDistance:
    """Signed distance to a closed triangle mesh, positive outside, without rtree.

    Candidate faces for a query are the faces of its ``k`` nearest surface samples (area
    samples plus every face centroid) in a cKDTree; the exact closest point over those faces
    gives the distance. The sign is that of ``<n_f, q - c>`` for the closest face; on ties
    (the closest point is an edge or vertex shared by several faces) the face with the largest
    ``|<n_f, q - c>|`` decides, which is exact at convex and concave edges.
    """

    def __init__(self, mesh, num_samples: int = 20000, k: int = 16, seed: int = 0):
        import trimesh
        from scipy.spatial import cKDTree
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f'mesh must be a non-empty trimesh.Trimesh, got {type(mesh).__name__}')
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.faces = np.asarray(mesh.faces, dtype=np.int64)
        self.tri = self.vertices[self.faces]                           # (F, 3, 3)
        self.face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        rng = np.random.default_rng(seed)
        area = np.asarray(mesh.area_faces, dtype=np.float64)
        fid = rng.choice(len(area), size=num_samples, p=area / area.sum()) if area.sum() > 0 \
            else rng.integers(len(area), size=num_samples)
        uv = rng.uniform(size=(num_samples, 2))
        flip = uv.sum(1) > 1
        uv[flip] = 1 - uv[flip]
        t = self.tri[fid]
        samples = t[:, 0] + (t[:, 1] - t[:, 0]) * uv[:, :1] + (t[:, 2] - t[:, 0]) * uv[:, 1:]
        self.sample_face = np.concatenate([fid, np.arange(len(self.faces))])
        self.tree = cKDTree(np.concatenate([samples, self.tri.mean(1)]))
        self.k = int(min(k, self.sample_face.shape[0]))

    def __call__(self, query: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``query (Q, 3)`` -> ``(signed distance (Q,), closest point (Q, 3), face (Q,))``."""
        q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        _, sid = self.tree.query(q, k=self.k)                          # (Q, k)
        sid = sid.reshape(q.shape[0], -1)
        cand = self.sample_face[sid]                                   # (Q, k) face ids
        qq = np.repeat(q, cand.shape[1], axis=0)
        cp = closest_point_on_triangles(qq, self.tri[cand.reshape(-1)]).reshape(q.shape[0], -1, 3)
        diff = q[:, None] - cp                                         # (Q, k, 3)
        dist = np.linalg.norm(diff, axis=-1)                           # (Q, k)
        dot = (diff * self.face_normals[cand]).sum(-1)                 # (Q, k)
        dmin = dist.min(1, keepdims=True)
        tie = dist <= dmin * (1 + 1e-6) + 1e-12
        pick = np.where(tie, np.abs(dot), -1.0).argmax(1)              # (Q,)
        rows = np.arange(q.shape[0])
        sign = np.where(dot[rows, pick] < 0, -1.0, 1.0)
        return sign * dist[rows, pick], cp[rows, pick], cand[rows, pick]


def mesh_signed_distance(mesh, query: np.ndarray) -> np.ndarray:
    """Signed distance (m, positive outside) of ``query (Q, 3)`` to a closed trimesh."""
    return MeshDistance(mesh)(query)[0]


# --------------------------------------------------------------------------------------
# grid signed-distance field with differentiable trilinear lookup
# --------------------------------------------------------------------------------------
class ObjectSDF:
    """Signed distance sampled on a regular grid over the padded bounding box; trilinear
    lookup through ``torch.nn.functional.grid_sample`` (differentiable w.r.t. the query).

    Outside the grid the value is the one at the clamped point plus the distance to it (an
    upper bound of the true distance that keeps the gradient pointing back to the object).
    ``values: (nx, ny, nz)`` metres at nodes ``origin + (i, j, k) * spacing``.
    """

    def __init__(self, values: Tensor, origin, spacing: float):
        values = torch.as_tensor(values)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f'values must be a (nx, ny, nz) grid with every size >= 2, got {tuple(values.shape)}')
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f'spacing must be a positive number of metres, got {spacing!r}')
        self.values = values.to(torch.float32)                         # (nx, ny, nz) m
        self.origin = torch.as_tensor(origin, dtype=torch.float64).reshape(3)
        self.spacing = float(spacing)
        self.shape = tuple(self.values.shape)
        self.upper = self.origin + self.spacing * (torch.tensor(self.shape, dtype=torch.float64) - 1)

    @staticmethod
    def _grid(lo: np.ndarray, hi: np.ndarray, resolution: int, padding: float):
        if not isinstance(resolution, (int, np.integer)) or resolution < 4:
            raise ValueError(f'resolution must be an integer >= 4, got {resolution!r}')
        lo = lo - padding
        hi = hi + padding
        spacing = float((hi - lo).max()) / (resolution - 1)
        dims = np.maximum(np.ceil((hi - lo) / spacing).astype(int) + 1, 2)
        axes = [lo[i] + spacing * np.arange(dims[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
        return lo, spacing, tuple(int(d) for d in dims), nodes

    @classmethod
    def from_mesh(cls, mesh, resolution: int = 64, padding: float = 0.02) -> 'ObjectSDF':
        """Grid from a closed trimesh (exact point-to-triangle distances, face-normal sign).
        ``resolution`` nodes along the longest padded axis; ``padding`` metres."""
        md = MeshDistance(mesh)
        lo, spacing, dims, nodes = cls._grid(md.vertices.min(0), md.vertices.max(0), resolution, padding)
        values = np.concatenate([md(nodes[s:s + 65536])[0] for s in range(0, nodes.shape[0], 65536)])
        return cls(torch.as_tensor(values.reshape(dims)), lo, spacing)

    @classmethod
    def from_points(cls, points: ArrayLike, normals: ArrayLike, resolution: int = 64,
                    padding: float = 0.02) -> 'ObjectSDF':
        """Grid from an oriented cloud: the normal-signed nearest-point distance of
        ``signed_distance`` (exact for dense samples of smooth surfaces)."""
        pts = _to_numpy(points, 'points')
        nrm = _to_numpy(normals, 'normals')
        if nrm.shape != pts.shape or pts.shape[0] == 0:
            raise ValueError(f'points and normals must be non-empty and of one shape, got {pts.shape} and {nrm.shape}')
        lo, spacing, dims, nodes = cls._grid(pts.min(0), pts.max(0), resolution, padding)
        from scipy.spatial import cKDTree
        _, nn = cKDTree(pts).query(nodes)                              # (N,) nearest point
        d = ((nodes - pts[nn]) * nrm[nn]).sum(1)                       # <n, q - p>
        return cls(torch.as_tensor(d.reshape(dims)), lo, spacing)

    def distance(self, query: Tensor) -> Tensor:
        """``query (..., 3)`` metres -> signed distance ``(...)``, in the query's dtype."""
        query = torch.as_tensor(query)
        if query.shape[-1] != 3:
            raise ValueError(f'query must have shape (..., 3), got {tuple(query.shape)}')
        if not query.is_floating_point():
            query = query.to(torch.float32)
        lo = self.origin.to(query)
        hi = self.upper.to(query)
        q = query.reshape(-1, 3)                                       # (Q, 3)
        qc = torch.maximum(torch.minimum(q, hi), lo)                   # clamped into the grid
        norm = 2.0 * (qc - lo) / (hi - lo) - 1.0                       # (Q, 3) in [-1, 1], (x, y, z)
        vol = self.values.to(query).permute(2, 1, 0)[None, None]       # (1, 1, nz, ny, nx)
        val = torch.nn.functional.grid_sample(vol, norm.view(1, 1, 1, -1, 3), mode='bilinear',
                                              padding_mode='border', align_corners=True)
        val = val.view(-1)                                             # (Q,)
        outside = torch.linalg.vector_norm(q - qc, dim=-1)             # (Q,) 0 inside the grid
        return (val + outside).reshape(query.shape[:-1])

    __call__ = distance

    def normal(self, query: Tensor) -> Tensor:
        """Unit gradient of the field (central differences, half a cell): ``(..., 3)``."""
        query = torch.as_tensor(query)
        if not query.is_floating_point():
            query = query.to(torch.float32)
        h = 0.5 * self.spacing
        eye = torch.eye(3, dtype=query.dtype, device=query.device) * h   # (3, 3)
        q = query.unsqueeze(-2)                                        # (..., 1, 3)
        grad = (self.distance(q + eye) - self.distance(q - eye)) / (2 * h)   # (..., 3)
        return torch.nn.functional.normalize(grad, dim=-1)

    def closest_point(self, query: Tensor) -> Tensor:
        """Projection onto the zero level set, ``q - d(q) n(q)``: ``(..., 3)``."""
        query = torch.as_tensor(query)
        if not query.is_floating_point():
            query = query.to(torch.float32)
        return query - self.distance(query).unsqueeze(-1) * self.normal(query)
