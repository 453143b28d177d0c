"""Object clouds: cleaning, normal estimation, farthest-point and voxel downsampling.

numpy / scipy on the CPU; randomness only from a generator passed by the caller."""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.checks import (
    MIN_POINTS,
    ArrayLike,
    like,
    random_int,
    to_numpy,
)


# --------------------------------------------------------------------------------------
# cloud cleaning, normals, downsampling (numpy / scipy; CPU)
# --------------------------------------------------------------------------------------
COORDINATE_LIMIT_M = 1e3
"""Largest |coordinate| (metres) of a cloud point. An object cloud is in a frame near the
robot; a coordinate beyond a kilometre is not a measurement but a wrong datatype, byte order
or unit. Checked before any arithmetic, so no square or sum overflows."""

OBJECT_EXTENT_RANGE_M = (0.01, 0.5)
"""Accepted largest bounding-box extent (metres) of an object cloud for the hand. The open
MANO hand is about 0.19 m from wrist to middle fingertip and a fingertip about 0.02 m wide:
below 1 cm no two fingers can hold the object apart; above 0.5 m (2.5 hand lengths, beyond the
0.3 m-diameter BPS ball of the grasp model) the cloud is a scene or a wall, not an object one
hand grasps. Checked by :func:`check_object_extent` (the pipeline and the node)."""


def clean_cloud(points: ArrayLike, normals: Optional[ArrayLike] = None, *, renormalise: bool = True
                ) -> Tuple[ArrayLike, Optional[ArrayLike]]:
    """Drop rows with non-finite coordinates (or non-finite / zero normals), renormalise the
    normals, and refuse clouds no algorithm can use.

    ``points`` is ``(P, 3)`` or organised ``(H, W, 3)`` (a depth camera's cloud, NaN where no
    return; flattened row-major, see :func:`cloud_rows`); ``normals`` has the same shape.
    Refused with ``ValueError``: wrong shape, a finite coordinate beyond
    ``COORDINATE_LIMIT_M`` (1 km: not metres), fewer than ``MIN_POINTS`` (32) valid points, all
    points (nearly) equal, or collinear points (second principal extent < 1e-3 of the first).
    Planar clouds (a plate, a single depth-camera view of a flat face) are accepted. The object
    size is not checked here (see :func:`check_object_extent`).
    Returns ``(P', 3)`` arrays of the same kind (numpy / torch) and dtype as given; normals are
    renormalised in float64 (:func:`unit_normals`), or with ``renormalise=False`` returned as
    given (for a caller that keeps only a few rows and renormalises those). Column-wise
    arithmetic: linear in P with a small constant.
    """
    pts = _native_rows(points, 'points')
    if pts.shape[0] == 0:
        raise ValueError(f'points is empty (0 rows); an object cloud needs at least {MIN_POINTS} points')
    keep = _all3(np.isfinite(pts))                                     # (P,) finite rows
    _check_coordinate_range(pts, keep)
    nrm = None
    if normals is not None:
        nrm = _native_rows(normals, 'normals')
        if nrm.shape != pts.shape:
            raise ValueError(f'normals must have the same shape as points {pts.shape}, got {nrm.shape}')
        keep &= _all3(np.isfinite(nrm))
        big = np.abs(nrm) > np.float64(1e-12)                          # (P, 3); NaN compares False
        keep &= big[:, 0] | big[:, 1] | big[:, 2]                      # not a zero normal
    rows = np.flatnonzero(keep)
    if rows.shape[0] < MIN_POINTS:
        raise ValueError(f'points has {rows.shape[0]} valid (finite) rows after dropping '
                         f'{int(keep.shape[0] - rows.shape[0])} invalid ones; at least {MIN_POINTS} are needed')
    pts = pts.take(rows, axis=0)
    _check_spans_a_plane(pts)
    out_n = None
    if nrm is not None:
        nrm = nrm.take(rows, axis=0)
        out_n = like(unit_normals(nrm) if renormalise else nrm, normals)
    return like(pts, points), out_n


def unit_normals(normals: np.ndarray) -> np.ndarray:
    """``normals (P, 3)`` (finite, none zero) divided by their norms, in float64 (a new
    array); components too large to square are scaled down first."""
    nrm = np.array(normals, dtype=np.float64)                          # (P, 3) own copy
    norm = np.sqrt(_row_sq_norm(nrm))                                  # (P,)
    if not np.isfinite(norm).all():                                    # huge components: scale first
        nrm /= np.abs(nrm).max(axis=1, keepdims=True)
        norm = np.sqrt(_row_sq_norm(nrm))
    nrm /= norm[:, None]
    return nrm


def cloud_rows(x: ArrayLike) -> ArrayLike:
    """``x`` as rows: an organised ``(H, W, 3)`` cloud (a depth image's points, row-major)
    flattened to ``(H * W, 3)`` (a view where possible); anything else unchanged (its shape
    is checked where it is used)."""
    shape = tuple(getattr(x, 'shape', np.shape(x)))
    if len(shape) == 3 and shape[2] == 3:
        return x.reshape(-1, 3) if isinstance(x, (np.ndarray, Tensor)) else np.reshape(x, (-1, 3))
    return x


def _native_rows(x: ArrayLike, name: str) -> np.ndarray:
    """``(P, 3)`` ndarray of ``x`` (organised accepted) in its own float dtype (no copy for
    float32 / float64 arrays); other numbers as float64."""
    x = cloud_rows(x)
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    if isinstance(x, np.ndarray) and x.dtype in (np.float32, np.float64) and x.ndim == 2 \
            and x.shape[1] == 3:
        return x
    return to_numpy(x, name)


def _all3(flags: np.ndarray) -> np.ndarray:
    """(P,) rows of ``flags (P, 3)`` that are all True (column-wise: an axis-1 reduction over
    3 entries is ten times slower in numpy)."""
    return flags[:, 0] & flags[:, 1] & flags[:, 2]


def _row_sq_norm(x: np.ndarray) -> np.ndarray:
    """(P,) squared row norms of ``x (P, 3)``, summed x, y, z in that order (the arithmetic
    of ``np.linalg.norm(x, axis=1) ** 2`` before the root, column-wise)."""
    return _row_dot(x, x)


def _row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) row-wise dot products of ``a, b (P, 3)``, x + y + z in that order (the arithmetic
    of ``(a * b).sum(axis=1)``, column-wise)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _bounds(x: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Per-axis minimum and maximum of ``x (P, 3)`` (finite), column by column."""
    cols = [x[:, i] for i in range(3)]
    return np.array([c.min() for c in cols]), np.array([c.max() for c in cols])


def _check_coordinate_range(pts: np.ndarray, keep: np.ndarray) -> None:
    """Refuse finite rows (``keep``) with a coordinate beyond ``COORDINATE_LIMIT_M``, counting
    the points."""
    flat = pts.reshape(-1)                                             # fmax / fmin skip NaN
    if max(float(np.fmax.reduce(flat)), -float(np.fmin.reduce(flat))) <= COORDINATE_LIMIT_M:
        return                                                         # the usual, fast case
    ok = pts[keep]
    far = (np.abs(ok) > COORDINATE_LIMIT_M).any(axis=1)
    if far.any():
        raise ValueError(
            f'{int(far.sum())} of {ok.shape[0]} finite points have a coordinate beyond '
            f'+-{COORDINATE_LIMIT_M:g} m (largest |coordinate| {float(np.abs(ok).max()):.3g}); '
            f'accepted: |x|, |y|, |z| <= {COORDINATE_LIMIT_M:g} m: coordinates must be metres '
            'near the object (check the datatype, is_bigendian and units of the cloud)')


def _check_spans_a_plane(pts: np.ndarray, chunk: int = 65536) -> None:
    """Refuse clouds whose points are all (nearly) equal or collinear (``pts (P, 3)`` finite,
    coordinates within ``COORDINATE_LIMIT_M``). The principal extents are the singular values
    of the centred cloud, from the eigenvalues of its 3 x 3 scatter matrix (float64, summed
    over chunks of rows: no copy of a big cloud)."""
    n = pts.shape[0]
    mean = np.ones(n) @ pts / n if pts.dtype == np.float64 else \
        np.array([np.add.reduce(pts[:, i], dtype=np.float64) for i in range(3)]) / n   # (3,)
    low, high = _bounds(pts)
    extent = float(np.max(np.maximum(high - mean, mean - low)))        # max |p - mean|
    if extent < 1e-9:
        raise ValueError('points are all equal (degenerate cloud, extent < 1e-9 m); '
                         'an object needs a surface')
    scatter = np.zeros((3, 3))
    for i in range(0, n, chunk):
        c = (np.asarray(pts[i:i + chunk], dtype=np.float64) - mean) / extent   # (<= chunk, 3)
        scatter += c.T @ c
    ev = np.linalg.eigvalsh(scatter)                                   # ascending, (3,)
    sv = np.sqrt(np.maximum(ev[::-1], 0.0))                            # principal extents
    if sv[1] < 1e-3 * sv[0]:
        raise ValueError(f'points are collinear (principal extents {sv.round(6).tolist()}); '
                         f'an object cloud must span at least a plane')


def check_object_extent(points: ArrayLike,
                        extent_range: Tuple[float, float] = OBJECT_EXTENT_RANGE_M) -> float:
    """The largest bounding-box extent (metres) of a cleaned cloud ``points (P, 3)``; refused
    with ``ValueError`` naming the extent and the accepted range when outside
    ``extent_range`` (default ``OBJECT_EXTENT_RANGE_M``: what one hand can grasp)."""
    pts = _native_rows(points, 'points')
    if pts.shape[0] == 0 or not _all3(np.isfinite(pts)).all():
        raise ValueError('points must be a non-empty finite cloud; clean it with '
                         'geometry.clean_cloud first')
    low_c, high_c = _bounds(pts)
    sizes = high_c.astype(np.float64) - low_c.astype(np.float64)       # (3,) m, float64
    largest = float(sizes.max())
    low, high = extent_range
    if not low <= largest <= high:
        raise ValueError(
            f'object size: the cloud is {largest:.4g} m across at its widest (bounding box '
            f'{" x ".join(f"{s:.3g}" for s in sizes)} m); accepted: largest extent in '
            f'[{low:g}, {high:g}] m, the range one hand can grasp (segment the object, or '
            'check the units: metres)')
    return largest


def _pca_planes(pts: np.ndarray, nbr: np.ndarray):
    """The least-squares plane of each neighbourhood ``pts[nbr[i]]`` (``nbr (P, m)`` rows of
    ``pts``): ``(centroids (P, 3), unit unoriented normals (P, 3), eigenvalues (P, 3)
    ascending)``, the normal being the smallest-eigenvalue eigenvector of the scatter."""
    neigh = pts[nbr]                                                   # (P, k, 3)
    centroid = neigh.mean(axis=1)                                      # (P, 3)
    centred = neigh - centroid[:, None]
    cov = np.matmul(centred.transpose(0, 2, 1), centred)               # (P, 3, 3)
    vals, n = smallest_eigenpairs_sym3(cov)
    return centroid, n, vals


def smallest_eigenpairs_sym3(cov: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Eigenvalues ``(P, 3)`` ascending and unit eigenvectors ``(P, 3)`` of the smallest one, of
    the symmetric positive semi-definite ``cov (P, 3, 3)`` (float64), in closed form: 1.7 ms
    against ``np.linalg.eigh``'s 10 ms on a camera frame's 3,980 scatters here (step 1 of a
    frame with a viewpoint solves three such sets: two smoothing passes and the normals).

    The eigenvalues come from the trigonometric solution of the characteristic cubic: with
    ``q = tr / 3``, ``p = sqrt(|A - q I|_F^2 / 6)`` and ``B = (A - q I) / p``, they are
    ``q + 2 p cos(acos(det(B) / 2) / 3 + 2 pi k / 3)``. The smallest is accurate to rounding
    of the largest also where the two larger ones coincide (a flat, round neighbourhood:
    ``det(B) / 2 = -1``, where the cosine of the smallest is stationary). Its eigenvector is the
    longest cross product of two rows of ``A - lambda_min I`` (rank 2 there). Where that product
    is not longer than ``SYM3_NULL_REL`` times the eigenvalue spread squared (a line-like
    or isotropic scatter, the zero matrix: the smallest eigenvalue is nearly double, its
    eigenvector ill-defined) the pair comes from ``np.linalg.eigh`` instead. Against
    ``eigh`` on a camera frame's 3,980 neighbourhoods: eigenvalues within 1e-15 of the
    largest, eigenvectors within 1e-7 rad (sign free: a plane's normal has none)."""
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22
                 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0)   # (P,)
    ps = np.where(p > 0.0, p, 1.0)
    half_det = 0.5 * (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
                      + a02 * (a01 * a12 - b11 * a02)) / (ps * ps * ps)
    phi = np.arccos(np.clip(half_det, -1.0, 1.0)) / 3.0
    high = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    vals = np.stack([low, 3.0 * q - high - low, high], axis=1)         # (P, 3) ascending
    rows = cov - low[:, None, None] * np.eye(3)                        # (P, 3, 3) rank 2
    cand = np.stack([np.cross(rows[:, 0], rows[:, 1]), np.cross(rows[:, 0], rows[:, 2]),
                     np.cross(rows[:, 1], rows[:, 2])], axis=1)        # (P, 3 pairs, 3)
    sq = (cand * cand).sum(axis=2)                                     # (P, 3)
    pick = sq.argmax(axis=1)
    at = np.arange(cov.shape[0])
    vec, length2 = cand[at, pick], sq[at, pick]
    ill = ~(length2 > (SYM3_NULL_REL * (high - low) ** 2) ** 2)
    vec /= np.sqrt(np.where(ill, 1.0, length2))[:, None]
    if ill.any():
        w, v = np.linalg.eigh(cov[ill])
        vals[ill], vec[ill] = w, v[:, :, 0]
    return vals, vec


SYM3_NULL_REL = 1e-8
""":func:`smallest_eigenpairs_sym3` hands a scatter to ``np.linalg.eigh`` when its rows'
longest cross product is shorter than this times the squared eigenvalue spread."""


def _pca_normals(pts: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Unoriented normals (P, 3) of the neighbourhoods ``pts[nbr[i]]`` (:func:`_pca_planes`)."""
    return _pca_planes(pts, nbr)[1]


LINE_LIKE_RATIO = 0.1
""":func:`denoise_along_rays` leaves a point whose neighbourhood is nearly a line (middle
eigenvalue of its scatter below this fraction of the largest: a thin edge or a wire): its
plane is not defined."""


def neighbour_indices(points: np.ndarray, k: int) -> np.ndarray:
    """``(P, min(k, P - 1) + 1)`` indices of each point's nearest points in ``points (P, 3)``,
    itself first (scipy cKDTree): the neighbourhoods :func:`denoise_along_rays` and
    :func:`estimate_normals` can share."""
    from scipy.spatial import cKDTree
    return cKDTree(points).query(points, k=int(min(k, points.shape[0] - 1)) + 1)[1]


def _checked_neighbours(neighbours, pts: np.ndarray, k: int) -> np.ndarray:
    """A neighbour table given for ``pts (P, 3)`` and ``k``, checked to have the shape
    :func:`neighbour_indices` gives, ``(P, min(k, P - 1) + 1)``."""
    nbr, shape = np.asarray(neighbours), (pts.shape[0], int(min(k, pts.shape[0] - 1)) + 1)
    if nbr.shape != shape:
        raise ValueError(f'neighbours must have shape {shape}, got {nbr.shape}')
    return nbr


def denoise_along_rays(points: ArrayLike, viewpoint: ArrayLike, k: int = 16, iterations: int = 2,
                       max_move_m: float = 0.01, min_cos: float = 0.3, *,
                       neighbours: Optional[np.ndarray] = None) -> np.ndarray:
    """A depth view's points with their depth noise smoothed: ``points (P, 3)`` seen from
    ``viewpoint (3,)`` -> ``(P, 3)`` float64 (a new array).

    A depth camera's error lies along the view ray (the pixel fixes the ray, the depth is
    what is noisy), so each point is moved along its own ray onto the least-squares plane of
    its ``k`` nearest neighbours (itself included), ``iterations`` times; the pixel grid of
    the view is kept. A point moves at most ``max_move_m`` in all; one whose ray meets the plane
    at a grazing angle (|cos| below ``min_cos``, where the intersection is ill-conditioned)
    or whose neighbourhood is nearly a line (``LINE_LIKE_RATIO``) stays where it is. The
    neighbourhoods (``neighbours``, :func:`neighbour_indices` of ``points``, else computed)
    serve every pass (a point moves about the noise along its ray, far less than the spacing
    of its neighbours across the surface); each pass fits the planes to the moved points
    (keeping the first pass's noisier normals left the test wall at 1.46 mm RMS, against 1.27
    mm). On the single-view protocol's 24 views (issue 13), two iterations took the points'
    RMS distance to the true surface from 1.03 to 0.41 mm at sigma 1.5 mm and from 1.99 to
    0.84 mm at sigma 3 mm, and there the estimated normals with the wrong sign from 4.4 to
    0.8 % and their mean angle to the true normal from 26 to 11 deg."""
    pts = np.array(to_numpy(points, 'points'), dtype=np.float64)      # (P, 3) copy
    if not np.isfinite(pts).all():
        raise ValueError('points contains non-finite rows; clean it with geometry.clean_cloud first')
    if not isinstance(k, (int, np.integer)) or k < 3:
        raise ValueError(f'k must be an integer >= 3, got {k!r}')
    if pts.shape[0] < MIN_POINTS:
        raise ValueError(f'points has {pts.shape[0]} rows; denoising needs at least {MIN_POINTS}')
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if int(iterations) <= 0:
        return pts
    ray = pts - vp                                                     # (P, 3), fixed per point
    ray /= np.maximum(np.sqrt(_row_sq_norm(ray)), 1e-12)[:, None]
    start, moved = pts.copy(), np.zeros(pts.shape[0])                 # offset along the ray
    nbr = neighbour_indices(pts, k) if neighbours is None else _checked_neighbours(neighbours, pts, k)
    for _ in range(int(iterations)):
        centroid, normal, vals = _pca_planes(pts, nbr)                 # of the moved points
        cos = _row_dot(ray, normal)                                    # (P,)
        ok = (np.abs(cos) > min_cos) & (vals[:, 1] >= LINE_LIKE_RATIO * vals[:, 2])
        t = _row_dot(centroid - pts, normal) / np.where(ok, cos, 1.0)  # along the ray to the plane
        moved = np.clip(moved + np.where(ok, t, 0.0), -max_move_m, max_move_m)
        pts = start + moved[:, None] * ray
    return pts


def estimate_normals(points: ArrayLike, k: int = 16, *, viewpoint: Optional[ArrayLike] = None,
                     support: Optional[ArrayLike] = None,
                     neighbours: Optional[np.ndarray] = None) -> np.ndarray:
    """Outward unit normals for a cloud without normals.

    1. PCA over the ``k`` nearest neighbours (scipy cKDTree) gives unoriented normals. With
       ``support (S, 3)``, a denser cloud of the same surface that contains ``points`` (e.g.
       the presampled cloud that ``points`` were farthest-point sampled from), the PCA
       neighbourhood of a point is its ``k + 1`` nearest support points instead (itself
       included): local normals at the support's density, for the cost of ``P`` points.
    2. Orientation is propagated over a minimum spanning tree of the symmetric kNN graph
       (Hoppe et al. 1992) with edge cost ``1 - |n_i . n_j| + |n_i . e_ij|`` (``e_ij`` the unit
       edge): the second term makes edges that cross a thin wall (displacement along the
       normal) expensive, so orientation does not leak between the two sides of a slab.
    3. Per connected component the global sign is fixed: with ``viewpoint`` (e.g. the camera
       at the origin for a single depth view) normals face the viewpoint; otherwise the sign
       makes ``sum_i <n_i, p_i - c>`` positive (divergence theorem: for a closed outward
       surface the sum is 3 V / A * P > 0, also for non-convex shapes like a torus).

    ``points: (P, 3)`` -> ``(P, 3)`` float array of the input dtype (float32 for non-floats).
    ``neighbours``: the ``(P, k + 1)`` neighbour indices to use instead of a k-d tree query
    (:func:`neighbour_indices`; e.g. those of the same points before a small move).
    """
    from scipy.spatial import cKDTree

    pts = to_numpy(points, 'points')
    if not np.isfinite(pts).all():
        raise ValueError('points contains non-finite rows; clean it with geometry.clean_cloud first')
    p = pts.shape[0]
    if not isinstance(k, (int, np.integer)) or k < 3:
        raise ValueError(f'k must be an integer >= 3, got {k!r}')
    if p < MIN_POINTS:
        raise ValueError(f'points has {p} rows; estimating normals needs at least {MIN_POINTS}')
    nbr = neighbour_indices(pts, int(k)) if neighbours is None else \
        _checked_neighbours(neighbours, pts, k)                        # (P, k+1), self first
    nbr = nbr[:, 1:]
    if support is None:
        normals = _pca_normals(pts, np.concatenate([np.arange(p)[:, None], nbr], axis=1))
    else:
        sup = to_numpy(support, 'support')
        if sup.shape[0] < p or not np.isfinite(sup).all():
            raise ValueError(f'support must be a finite cloud of at least the {p} points it contains, '
                             f'got {sup.shape[0]} rows')
        _, snbr = cKDTree(sup).query(pts, k=int(min(k + 1, sup.shape[0])))   # (P, k+1) in support
        normals = _pca_normals(sup, snbr)
    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    _orient_normals(pts, normals, _orientation_tree(pts, normals, nbr), vp)
    return like(normals, points) if not isinstance(points, Tensor) else normals.astype(np.float32)


def _orientation_tree(pts: np.ndarray, normals: np.ndarray, nbr: np.ndarray):
    """Minimum spanning tree (symmetric, sparse (P, P)) of the kNN graph ``nbr (P, k)`` with
    the orientation cost of :func:`estimate_normals`."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree

    p, k = nbr.shape
    rows = np.repeat(np.arange(p), k)
    cols = nbr.reshape(-1)
    edge = pts[cols] - pts[rows]                                       # (E, 3)
    edge /= np.maximum(np.sqrt(_row_sq_norm(edge)), 1e-12)[:, None]
    n_r, n_c = normals[rows], normals[cols]                            # (E, 3) each
    cost = (1.0 - np.abs(_row_dot(n_r, n_c))
            + 0.5 * (np.abs(_row_dot(n_r, edge)) + np.abs(_row_dot(n_c, edge)))
            + 1e-6)
    graph = coo_matrix((cost, (rows, cols)), shape=(p, p)).tocsr()
    graph = graph.maximum(graph.T)                                     # symmetric kNN graph
    mst = minimum_spanning_tree(graph)
    return mst + mst.T


def _orient_normals(pts: np.ndarray, normals: np.ndarray, mst, viewpoint) -> None:
    """Flip ``normals`` in place: consistent along the tree ``mst`` from a seed per connected
    component, then the component's global sign (towards ``viewpoint``, or outward)."""
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n_comp, labels = connected_components(mst, directed=False)
    centroid = pts.mean(axis=0)
    for c in range(n_comp):
        members = np.nonzero(labels == c)[0]
        # seed: the member farthest from the centroid; its outward normal points away from it
        seed = members[np.argmax(np.linalg.norm(pts[members] - centroid, axis=1))]
        order, pred = breadth_first_order(mst, seed, directed=False, return_predecessors=True)
        normals[order] *= _tree_signs(normals, order, pred)[:, None]
        if viewpoint is not None:
            score = ((viewpoint - pts[members]) * normals[members]).sum()
        else:
            score = ((pts[members] - pts[members].mean(axis=0)) * normals[members]).sum()
        if score < 0.0:
            normals[members] = -normals[members]


def _tree_signs(normals: np.ndarray, order: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Signs (len(order),) that make each normal agree with its (flipped) parent along a tree
    (``order`` from the root, ``pred`` the parents): the flips a walk from the root would make
    (flip a node when its dot product with its flipped parent is negative), computed by
    pointer jumping in log(depth) vectorised steps. A node whose dot product with its parent
    is exactly 0 keeps its sign whatever the parent's, as the walk does."""
    pos = np.full(pred.shape[0], -1, dtype=np.int64)
    pos[order] = np.arange(order.shape[0])
    parent = pos[np.maximum(pred[order], 0)]                           # (M,) position of the parent
    dots = _row_dot(normals[order], normals[np.maximum(pred[order], 0)])   # (M,) unflipped
    sign = np.where(dots < 0.0, -1.0, 1.0)                             # relative to the parent
    anchor = dots == 0.0                                               # absolute: no flip
    anchor[0] = True                                                   # the root
    sign[0] = 1.0
    parent[anchor] = np.nonzero(anchor)[0]
    while True:                                                        # the product of the signs
        up = parent[parent]                                            # on the path to an anchor
        if np.array_equal(up, parent):
            return sign
        sign = sign * sign[parent]
        parent = up


def farthest_point_indices(points: np.ndarray, num: int, generator=None, *,
                           start: int | None = None) -> np.ndarray:
    """Farthest point sampling: ``num`` indices into ``points (P, 3)``. The first index is
    ``start`` when given, else drawn from ``generator`` (index 0 when None); the rest is
    deterministic. The one implementation of FPS in the project. A big enough sampling
    updates the remaining distances over a radius table once they are small
    (:func:`_fps_radius_table`), which gives the same samples."""
    p = points.shape[0]
    if num >= p:
        return np.arange(p)
    x, y, z = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)   # 3 x (P,)
    out = np.empty(num, dtype=np.int64)
    if start is not None and not 0 <= int(start) < p:
        raise ValueError(f'start={start!r} is out of range; accepted: integer in [0, {p - 1}]')
    cur = int(start) if start is not None else random_int(generator, p)
    best = np.full(p, np.inf)
    d = np.empty(p)
    t = np.empty(p)
    switch = p // FPS_TABLE_AFTER        # then the radius table, if it pays (FPS_TABLE_AFTER)
    table, switch = None, switch if p >= FPS_TABLE_MIN_POINTS and num >= 3 * switch else num
    for i in range(num):                 # numpy: no thread start-up per step on busy cores
        out[i] = cur
        if table is not None:            # only the points within the radius can come closer
            lo, hi = table[0][cur], table[0][cur + 1]
            near = table[1][lo:hi]
            best[near] = np.minimum(best[near], table[2][lo:hi])
            cur = int(best.argmax())
            continue
        np.subtract(x, x[cur], out=d)    # squared distance dx^2 + dy^2 + dz^2, in that order,
        np.multiply(d, d, out=d)         # on contiguous columns with scalars (4x faster than
        for col in (y, z):               # rows; a (3, P) broadcast is 1.5x slower)
            np.subtract(col, col[cur], out=t)
            np.multiply(t, t, out=t)
            np.add(d, t, out=d)
        np.minimum(best, d, out=best)
        cur = int(best.argmax())
        if i + 1 == switch and i + 1 < num:
            table = _fps_radius_table(x, y, z, float(best[cur]))
            switch *= 2                  # too many pairs yet: try again later
    return out


FPS_TABLE_AFTER = 16
""":func:`farthest_point_indices` of ``P`` points switches to its radius table after
``P // FPS_TABLE_AFTER`` samples (about 30 pairs per point on a surface), when ``P`` is at
least ``FPS_TABLE_MIN_POINTS`` and at least twice as many samples remain: on a camera frame's
3,980 points to 2,048, 50 -> 25 ms here (building the table costs about 8 of them)."""
FPS_TABLE_MIN_POINTS = 1024
FPS_TABLE_PAIRS = 256
"""... and only when a bound on the table's pairs (:func:`_pairs_bound`, about 3 times the
pairs on a surface) is at most this many per point: a bound on its memory for clustered
clouds; else the full update goes on, and the switch is tried again at twice the samples."""
FPS_TABLE_MAX_ENTRIES = 1 << 24
"""... and that bound at most this many entries in all (24 bytes each: a few hundred MB at
most, about a tenth of it on a surface)."""


def _pairs_bound(pts: np.ndarray, radius: float) -> int:
    """An upper bound on the ordered pairs of ``pts (P, 3)`` (itself included) within
    ``radius``: on a grid of that edge, two such points lie in the same or adjacent cells, so
    the sum over cells of the count times the count of its 27-cell block bounds them."""
    cells = np.floor((pts - pts.min(axis=0)) / radius) + 1             # float: no overflow yet
    dims = cells.max(axis=0) + 2                                       # a free layer around
    if float(np.prod(dims)) > 2.0 ** 62:                               # keys would overflow
        return np.iinfo(np.int64).max
    ijk, dims = cells.astype(np.int64), dims.astype(np.int64)
    keys, counts = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2],
                             return_counts=True)                       # sorted cells
    block = np.zeros(keys.shape[0], dtype=np.int64)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
                other = keys + (di * dims[1] + dj) * dims[2] + dk
                at = np.minimum(np.searchsorted(keys, other), keys.shape[0] - 1)
                block += np.where(keys[at] == other, counts[at], 0)
    return int((counts * block).sum())


def _fps_radius_table(x: np.ndarray, y: np.ndarray, z: np.ndarray, radius2: float):
    """The neighbours within ``sqrt(radius2)`` (a little more) of every point of the cloud
    with columns ``x, y, z (P,)``, with their squared distances in the arithmetic of
    :func:`farthest_point_indices`' full update: ``(indptr (P + 1,), indices (Q,), d2 (Q,))``,
    CSR by point, itself included. None when the table could hold more than
    ``FPS_TABLE_PAIRS`` pairs per point or ``FPS_TABLE_MAX_ENTRIES`` in all, or when the radius
    is 0.

    Farthest point sampling only ever lowers the largest remaining distance, so once it is
    ``radius2``, a later sample can only bring points within that radius of it closer: the
    update over the table gives the same distances, and so the same samples, bit for bit, as
    the update over the whole cloud (``tests/test_geometry.py`` compares both)."""
    from scipy.spatial import cKDTree
    if not radius2 > 0.0:                # every point sampled or a copy of one: no radius
        return None
    p = x.shape[0]
    pts = np.stack([x, y, z], axis=1)
    radius = np.sqrt(radius2) * (1.0 + 1e-9)                           # rounding margin
    if _pairs_bound(pts, radius) > min(FPS_TABLE_PAIRS * p, FPS_TABLE_MAX_ENTRIES):
        return None
    pairs = cKDTree(pts).query_pairs(radius, output_type='ndarray')  # (Q, 2), i < j
    a, b = pairs[:, 0], pairs[:, 1]
    half = x[b] - x[a]                                                 # (Q,) as the full update,
    half *= half                                                       # whose (x_j - x_i)^2 is
    for col in (y, z):                                                 # (x_i - x_j)^2 exactly
        e = col[b] - col[a]
        half += e * e
    self_ = np.arange(p)
    rows = np.concatenate([a, b, self_])
    order = np.argsort(rows.astype(np.uint16) if p <= 65536 else rows, kind='stable')  # radix
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=p))])
    near = np.concatenate([b, a, self_])[order]
    return indptr, near, np.concatenate([half, half, np.zeros(p)])[order]


def _voxel_keys(pts: np.ndarray, origin: np.ndarray, pitch: float) -> np.ndarray:
    ijk = np.floor((pts - origin) / pitch).astype(np.int64)            # (P, 3)
    dims = _bounds(ijk)[1] + 1
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def voxel_indices(points: np.ndarray, pitch: float) -> np.ndarray:
    """One representative per occupied voxel of edge ``pitch``: the point nearest to the
    mean of its voxel (a real point, so its normal stays a real normal). Sorted indices."""
    keys = _voxel_keys(points, _bounds(points)[0], pitch)              # (P,)
    order = np.argsort(keys, kind='stable')
    ks = keys[order]
    start = np.ones(ks.shape[0], dtype=bool)
    start[1:] = ks[1:] != ks[:-1]
    starts = np.nonzero(start)[0]                                      # (V,)
    group = np.cumsum(start) - 1                                       # voxel id per sorted row
    counts = np.diff(np.append(starts, ks.shape[0]))
    ps = points[order]                                                 # (P, 3) sorted by voxel
    means = np.add.reduceat(ps, starts, axis=0) / counts[:, None]      # (V, 3)
    dist = _row_sq_norm(ps - means[group])                             # (P,)
    best = np.minimum.reduceat(dist, starts)                           # (V,)
    hit = dist <= best[group]
    cum = np.cumsum(hit)
    before = np.concatenate([[0], cum[:-1]])[starts]                   # hits before each voxel
    first_hit = hit & ((cum - before[group]) == 1)                     # first hit per voxel
    return np.sort(order[first_hit])


def _voxel_count(points: np.ndarray, pitch: float) -> int:
    keys = np.sort(_voxel_keys(points, _bounds(points)[0], pitch))    # sort: 30x np.unique's hash
    return 1 + int(np.count_nonzero(keys[1:] != keys[:-1]))


def _pitch_for(points: np.ndarray, target: int, *, rel_tol: float = 0.01, accept: float = 1.0
               ) -> float:
    """A voxel pitch with at most ``target`` occupied voxels of ``points``, searched from
    above: a bracket [too fine, fits] on a log scale, narrowed by secant steps on
    log(count) vs log(pitch) through the last two counts (a surface's slope, 2, for the first
    step), kept inside the bracket's middle 80 %. Stops when the bracket is within
    ``1 + rel_tol`` or the fitting count reaches ``accept * target``; returns the fitting end
    (for ``target >= 8`` its count is at most ``target``)."""
    low, high = _bounds(points)
    extent = float(np.max(high - low))
    lo, hi = extent * 1e-5, extent * 1.01                              # hi: one voxel per axis
    n_hi = _voxel_count(points, hi)
    pitch, last, slope = float(np.clip(extent / np.sqrt(target), lo, hi)), None, 2.0
    for _ in range(40):
        if hi / lo < 1.0 + rel_tol or n_hi >= accept * target:
            break
        n = max(_voxel_count(points, pitch), 1)
        if n > target:
            lo = pitch
        else:
            hi, n_hi = pitch, n
        if last is not None and last[0] != pitch and last[1] != n:
            slope = float(np.clip(np.log(last[1] / n) / np.log(pitch / last[0]), 0.5, 4.0))
        last = (pitch, n)
        aim = np.log(pitch) + np.log(n / (0.97 * target)) / slope     # count ~ pitch^-slope
        frac = np.clip((aim - np.log(lo)) / np.log(hi / lo), 0.1, 0.9)   # position in the bracket
        pitch = float(lo * (hi / lo) ** frac)
    return hi


def presample_indices(points: np.ndarray, target: int, *, oversample: int = 8) -> np.ndarray:
    """At most ``target`` sorted indices of real points that cover ``points (P, 3)`` (finite)
    evenly: one per occupied voxel (:func:`voxel_indices`) at a pitch with at most ``target``
    voxels and at least about 0.9 ``target`` (:func:`_pitch_for`). Clouds over
    ``oversample * target`` points are first thinned by a stride (every k-th row: for a depth
    image a regular pixel lattice), which bounds the time (about 20 ms for 1 M points to
    4,096). Deterministic (no randomness). Clouds of at most ``target`` points: all indices."""
    if not isinstance(target, (int, np.integer)) or target < 32:
        raise ValueError(f'target must be an integer >= 32, got {target!r}')
    p = points.shape[0]
    if p <= target:
        return np.arange(p)
    base = np.arange(0, p, -(-p // (oversample * target)))             # (B,) strided rows
    sub = np.asarray(points[base], dtype=np.float64)                   # (B, 3)
    return base[voxel_indices(sub, _pitch_for(sub, target, rel_tol=0.02, accept=0.9))]


def downsample(points: ArrayLike, normals: Optional[ArrayLike], max_points: int, *,
               method: str = 'fps', generator=None) -> Tuple[ArrayLike, Optional[ArrayLike]]:
    """Reduce a cloud to at most ``max_points`` points (clouds already small enough are
    returned unchanged, as copies).

    ``method="fps"``: farthest point sampling (start index from ``generator``). Clouds larger
    than ``16 * max_points`` are first reduced on a voxel grid to at most ``8 * max_points``
    points (:func:`presample_indices`), which bounds time and memory.
    ``method="voxel"``: one real point per occupied voxel, at the smallest pitch that gives at
    most ``max_points`` voxels (bisection).
    Points are kept (not averaged), and so are their normals. Returns the input kinds.
    """
    pts = to_numpy(points, 'points')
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
            base = presample_indices(pts, 8 * max_points)
        idx = base[farthest_point_indices(pts[base], max_points, generator)]
    out_p = like(pts[idx], points)
    out_n = None
    if normals is not None:
        nrm = normals[torch.as_tensor(idx)] if isinstance(normals, Tensor) else np.asarray(normals)[idx]
        out_n = nrm.clone() if isinstance(nrm, Tensor) else np.array(nrm, copy=True)
    return out_p, out_n
