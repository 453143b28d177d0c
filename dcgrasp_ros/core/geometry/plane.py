"""Planes of a scene: the support plane (table) an object stands on.

A plane is ``[a, b, c, d]`` (float64, ``(4,)``): the points with ``a x + b y + c z + d = 0``,
normalised so that the normal ``n = (a, b, c)`` is a unit vector pointing away from the table
(the side the object and the hand are on). ``n . p + d`` is then the signed height of ``p``
above the plane, metres.

* :func:`normalise_plane` checks and normalises a given plane;
* :func:`plane_height` the signed height of points (numpy or torch);
* :func:`detect_support_plane`: RANSAC for the dominant plane that is a *support*: its
  inliers lie at the bottom of the cloud along its normal, other points remain above it, and
  the table extends beyond the object's footprint (which a face of the object itself does
  not: the rest of a box lies right behind its faces); facing the viewpoint when known;
* :func:`forearm_axis` / :func:`hand_forearm_clearance`: the lowest signed height of a hand
  and of a forearm capsule behind its wrist (what must stay above the table).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ['PlaneFit', 'normalise_plane', 'plane_height', 'detect_support_plane',
           'forearm_axis', 'hand_forearm_clearance', 'plane_axes', 'MIN_PLANE_NORMAL',
           'FOOTPRINT_CELL_M']

MIN_PLANE_NORMAL = 1e-9
"""A plane whose normal (a, b, c) is shorter than this is refused."""
FOOTPRINT_CELL_M = 0.01
"""Grid cell of the object footprint test of :func:`detect_support_plane`, metres."""
_RANSAC_POINTS = 2048
_HYPOTHESES = 256
_CHECKED = 24
_MIN_ABOVE_FRACTION = 0.05
_MAX_BELOW_FRACTION = 0.05
_MIN_OUTSIDE_FRACTION = 0.1
_MIN_INLIERS = 24


@dataclass(frozen=True)
class PlaneFit:
    """A detected support plane."""

    plane: np.ndarray                   # (4,) float64, unit normal away from the table
    inliers: np.ndarray                 # (P,) bool, the points within the threshold (or below)
    num_above: int                      # points above the plane by more than the threshold


def normalise_plane(plane, name: str = 'support_plane') -> np.ndarray:
    """``[a, b, c, d]`` -> float64 (4,) divided by ``|(a, b, c)|``; ValueError naming
    ``name`` for anything but 4 finite numbers with a non-zero normal."""
    try:
        arr = np.asarray(plane, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'{name}={plane!r} is not numbers; accepted: [a, b, c, d], 4 finite '
                         "numbers with (a, b, c) != 0, or 'auto'") from None
    if arr.size != 4 or not np.isfinite(arr).all():
        raise ValueError(f'{name}={arr.tolist()!r} must be 4 finite numbers [a, b, c, d] '
                         '(a x + b y + c z + d = 0)')
    norm = float(np.linalg.norm(arr[:3]))
    if not np.isfinite(norm) or norm < MIN_PLANE_NORMAL:
        raise ValueError(f'{name}={arr.tolist()!r}: the normal (a, b, c) must be non-zero '
                         f'(norm > {MIN_PLANE_NORMAL}) and finite')
    return arr / norm


def plane_height(points, plane):
    """Signed height ``n . p + d`` of ``points (..., 3)`` above ``plane (4,)`` (numpy or torch,
    the kind of ``points``) -> ``(...)`` metres."""
    if isinstance(points, Tensor):
        pl = torch.as_tensor(plane, dtype=points.dtype, device=points.device)
        return points @ pl[:3] + pl[3]
    pl = np.asarray(plane, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ pl[:3] + pl[3]


def _fit(points: np.ndarray) -> np.ndarray:
    """Least-squares plane (4,) of ``points (M, 3)`` (unit normal, arbitrary sign)."""
    c = points.mean(0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][-1]
    return np.concatenate([n, [-n @ c]])


def _hypotheses(sub: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Planes (H, 4) through random triples of ``sub (M, 3)`` (degenerate triples dropped)."""
    tri = sub[rng.integers(0, sub.shape[0], size=(_HYPOTHESES, 3))]     # (H, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])          # (H, 3)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n[ok] / norm[ok, None]
    return np.concatenate([n, -(n * tri[ok, 0]).sum(1, keepdims=True)], 1)


def _footprint_outside(points: np.ndarray, plane: np.ndarray, inliers: np.ndarray,
                       above: np.ndarray) -> float:
    """Share of the inliers outside the (one-cell dilated) footprint of the points above,
    both projected onto the plane on a ``FOOTPRINT_CELL_M`` grid."""
    n = plane[:3]
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    cells = np.floor(np.stack([points @ u, points @ w], 1) / FOOTPRINT_CELL_M).astype(np.int64)
    cells -= cells.min(0) - 1                                           # >= 1: room to dilate
    width = int(cells[:, 1].max()) + 2

    def keys(c):
        return c[:, 0] * width + c[:, 1]
    shifts = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)])  # (9, 2)
    occupied = np.unique(keys((cells[above][:, None] + shifts).reshape(-1, 2)))
    return float((~np.isin(keys(cells[inliers]), occupied)).mean()) if inliers.any() else 0.0


def _support(points: np.ndarray, plane: np.ndarray, threshold: float,
             viewpoint: np.ndarray | None) -> np.ndarray | None:
    """The plane oriented as a support, or None when it is not one on ``points`` (see
    :func:`detect_support_plane`)."""
    h = points @ plane[:3] + plane[3]                                    # (P,) metres
    if viewpoint is not None:
        sign = 1.0 if viewpoint @ plane[:3] + plane[3] > 0 else -1.0
    else:
        sign = 1.0 if (h > threshold).sum() >= (h < -threshold).sum() else -1.0
    plane, h = sign * plane, sign * h
    inl = np.abs(h) <= threshold
    above = h > threshold
    below = h < -2.0 * threshold
    P = points.shape[0]
    if (inl.sum() < max(_MIN_INLIERS, 0.01 * P) or above.sum() < max(32, _MIN_ABOVE_FRACTION * P)
            or below.sum() > _MAX_BELOW_FRACTION * above.sum()):
        return None
    if viewpoint is not None and viewpoint @ plane[:3] + plane[3] <= threshold:
        return None
    if _footprint_outside(points, plane, inl, above) < _MIN_OUTSIDE_FRACTION:
        return None
    return plane


def detect_support_plane(points, *, threshold_m: float, generator: np.random.Generator,
                         viewpoint=None) -> PlaneFit | None:
    """The support plane (table) of a cloud, or None when the cloud shows none.

    RANSAC (256 planes through random point triples of a subset of at most 2048 points, drawn
    from ``generator``); the planes with the most inliers (``|height| <= threshold_m``) are
    refitted to their inliers (least squares) and, most inliers first, the first one that is a
    support on the subset is returned:

    * oriented towards ``viewpoint (3,)`` when given (the camera sees the table from above;
      it must be above the plane), else towards the majority of the other points;
    * at least ``max(24, 1 %)`` inliers, and at least ``max(32, 5 %)`` of the points above it
      (an object stands on it: a box face seen face-on, all one plane, is no table);
    * at most 5 % as many points below it (by more than 2 threshold) as above (the inliers are
      the bottom of the cloud);
    * at least 10 % of its inliers outside the footprint of the points above (projected onto
      the plane, 1 cm cells dilated by one): a table extends beyond the object, while the
      rest of a box lies right behind each of its faces.

    ``PlaneFit.inliers`` marks the points at or below ``threshold_m`` (the table to drop).
    """
    if not threshold_m > 0:
        raise ValueError(f'threshold_m={threshold_m} must be > 0 m')
    pts = np.asarray(points, dtype=np.float64)
    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    pick = generator.choice(pts.shape[0], size=min(_RANSAC_POINTS, pts.shape[0]), replace=False)
    sub = pts[pick]                                                     # (M, 3)
    hyp = _hypotheses(sub, generator)                                   # (H, 4)
    counts = (np.abs(sub @ hyp[:, :3].T + hyp[:, 3]) <= threshold_m).sum(0)   # (H,)
    tried: list[np.ndarray] = []
    for i in np.argsort(-counts, kind='stable')[:4 * _CHECKED]:
        if len(tried) >= _CHECKED:
            break
        if any(abs(hyp[i, :3] @ t[:3]) > 0.99 and abs(hyp[i, 3] - t[3] * np.sign(hyp[i, :3] @ t[:3]))
               < threshold_m for t in tried):
            continue                                                    # the same plane again
        tried.append(hyp[i])
        inl = np.abs(sub @ hyp[i, :3] + hyp[i, 3]) <= threshold_m
        if inl.sum() < 3:
            continue
        refit = _fit(sub[inl])                                          # kept when it fits more
        better = (np.abs(sub @ refit[:3] + refit[3]) <= threshold_m).sum() > inl.sum()
        plane = _support(sub, refit if better else hyp[i], threshold_m, vp)
        if plane is not None:
            h = pts @ plane[:3] + plane[3]                              # (P,) metres
            return PlaneFit(plane=plane, inliers=h <= threshold_m,
                            num_above=int((h > threshold_m).sum()))
    return None


TABLE_PATCH_SPACING_M = 0.005
"""Grid pitch of :func:`table_patch`, metres."""
TABLE_PATCH_RADIUS_M = 0.15
"""Radius of :func:`table_patch`: the BPS basis radius (``geometry.bps.DEFAULT_RADIUS``)."""


def table_patch_params() -> dict:
    """The default patch as a checkpoint and the scene views record it (``bps_params
    ['table_patch']``): ``{'radius_m', 'spacing_m'}``, the :func:`table_patch` keywords."""
    return {'radius_m': TABLE_PATCH_RADIUS_M, 'spacing_m': TABLE_PATCH_SPACING_M}


def plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes ``(u, v)`` spanning the plane of unit normal ``n (3,)``, a fixed function
    of ``n``: ``u = n x e_k`` for the axis ``e_k`` least aligned with ``n``, ``v = n x u``
    (so ``(u, v, n)`` is right-handed). The table patch's grid and the scene views' table frame
    (``data.views``) both use them."""
    u = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def table_patch(plane, radius_m: float = TABLE_PATCH_RADIUS_M,
                spacing_m: float = TABLE_PATCH_SPACING_M) -> np.ndarray:
    """Points ``(P, 3)`` float32 on the plane ``[n, d]`` (unit ``n``): a square grid of pitch
    ``spacing_m`` within ``radius_m`` of the foot of the origin. The grid's axes are a fixed
    function of ``n`` (``u = n x e_k`` for the axis ``e_k`` least aligned with ``n``, ``v = n x
    u``), so that the corpus (training) and the pipeline (inference) encode the same table.

    A model trained on table scenes (corpus v3, ``TrainConfig.table_codes``) encodes the object
    cloud together with this patch in its BPS (radius ``radius_m`` = the basis radius: the
    nearest plane point of a basis point is its foot, within that radius of the origin's), so
    the candidates know where the table is; the patch never enters the refinement. The
    checkpoint records both numbers (``bps_params['table_patch']``)."""
    p = np.asarray(plane, dtype=np.float64).reshape(4)
    n = p[:3] / max(float(np.linalg.norm(p[:3])), MIN_PLANE_NORMAL)
    u, v = plane_axes(n)
    k = int(np.floor(float(radius_m) / float(spacing_m)))
    i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing='ij')
    keep = (i * i + j * j) * float(spacing_m) ** 2 <= float(radius_m) ** 2
    foot = -p[3] * n                                                   # the origin's foot
    grid = foot + float(spacing_m) * (i[keep, None] * u + j[keep, None] * v)
    return grid.astype(np.float32)


def forearm_axis(joints: Tensor) -> Tensor:
    """Unit forearm axis of posed hands ``joints (B, 16, 3)`` (MANO order): wrist -> middle
    knuckle (joint 4), the forearm lying behind the wrist along minus it. -> (B, 3).
    (Joint 4 hangs directly off the wrist, so the axis is the global rotation of the rest
    axis.)"""
    a = joints[:, 4] - joints[:, 0]
    return a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def hand_forearm_clearance(vertices: Tensor, root: Tensor, axis: Tensor, plane,
                           length_m: float, radius_m: float) -> Tensor:
    """Lowest signed height above ``plane (4,)`` of the hand ``vertices (B, S, 3)`` and of a
    forearm capsule (radius ``radius_m``) along the segment from the wrist ``root (B, 3)`` to
    ``root - length_m * axis`` (``axis (B, 3)`` unit) -> (B,) metres (< 0: below the plane)."""
    hand = plane_height(vertices, plane).amin(1)                        # (B,)
    wrist = plane_height(root, plane)
    elbow = plane_height(root - float(length_m) * axis, plane)
    return torch.minimum(hand, torch.minimum(wrist, elbow) - float(radius_m))
