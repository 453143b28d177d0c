"""Preprocessing of one request (step 1 of :mod:`.grasp_pipeline`): the object cloud in the
object-centric frame, and the controls of the N grasps (missing ones drawn from the seed)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.common.constants import NUM_BETAS
from dcgrasp_ros.core.geometry.cloud import presample_indices, unit_normals
from dcgrasp_ros.core.pipeline.config import MAX_ABS_BETA, SAMPLED_ROOT_DISTANCE_RANGE, GraspRequest


PRESAMPLE_FACTOR = 2
"""A cleaned cloud of more than ``PRESAMPLE_FACTOR * max_points`` points is first reduced to
at most that many real points on a voxel grid (:func:`presample`); farthest points are sampled
from that subset, and missing normals estimated at the sampled points with PCA neighbourhoods
in it. This bounds the preprocessing time of camera frames (640 x 480) and larger clouds."""


@dataclass(frozen=True)
class ObjectCloud:
    """The preprocessed object cloud, centred at its bounding-box centre (the frame of the
    model and the BPS), as tensors of the hand's dtype and device."""

    points: Tensor                      # (P, 3) metres, centred
    normals: Tensor                     # (P, 3) unit, outward
    centre: np.ndarray                  # (3,) float64, the centre in the caller's frame
    fps_ordered: bool                   # points are in farthest-point order (downsampled)
    support_plane: np.ndarray | None = None  # (4,) the request's table in this (centred) frame
    single_view: bool = False           # one sensor view (Scene.single_view), completed or not


@dataclass(frozen=True)
class Controls:
    """The controls of N grasps, requested or drawn (see :class:`GraspRequest`)."""

    direction: Tensor                   # (N, 3) unit hand direction
    root_distance: Tensor               # (N,) metres
    shape: Tensor                       # (N, 10) MANO betas
    requested_direction: np.ndarray     # (3,) float64, the one direction of the request
    requested_root_distance: float      # metres
    sampled: dict                       # {'seed': int, <drawn control>: list | float}


def request_seed(request: GraspRequest) -> int:
    """The request's seed, or a fresh one from the OS entropy (reported in the result)."""
    if request.seed is not None:
        return request.seed
    return int(np.random.SeedSequence().entropy % (2 ** 63))


def presample(points, normals, max_points: int):
    """``(points, normals)`` of a cleaned cloud ``(P, 3)`` bounded to
    ``PRESAMPLE_FACTOR * max_points`` rows: above that, the real points (and their normals)
    of ``geometry.cloud.presample_indices`` (one per voxel, even coverage, deterministic);
    otherwise the arrays as given. Used by :func:`prepare_cloud` and the node's cloud cache."""
    cap = PRESAMPLE_FACTOR * int(max_points)
    if points.shape[0] <= cap:
        return points, normals
    idx = presample_indices(points, cap)                               # (<= cap,) sorted
    return points[idx], None if normals is None else normals[idx]


def _float_rows(x, native: bool):
    """``x`` for cleaning: float64 (normals renormalised in float64 as before), or a float
    array as it is when ``native`` (a big cloud: no copy of rows that are dropped anyway).
    Points' values are kept exactly either way."""
    if x is None or (native and isinstance(x, np.ndarray) and x.dtype in (np.float32, np.float64)):
        return x
    return np.asarray(x, dtype=np.float64)


def prepare_cloud(points, normals, max_points: int, seed: int, dtype: torch.dtype,
                  device: torch.device) -> ObjectCloud:
    """``geometry.clean_cloud`` (``(P, 3)`` or organised ``(H, W, 3)`` with NaN holes) and
    ``check_object_extent`` (hand-scale objects only) on the whole cloud, centred at the
    bounding-box centre of what is kept. At most ``max_points`` points: all of them, normals
    estimated on the whole cloud when None. More: presampled (:func:`presample`, a no-op up
    to ``PRESAMPLE_FACTOR * max_points``), farthest-point downsampled to ``max_points``
    (start drawn from ``seed``), and missing normals estimated at those points with PCA
    neighbourhoods in the presampled cloud (``estimate_normals(..., support=)``)."""
    big = int(np.prod(np.shape(points)[:-1])) > PRESAMPLE_FACTOR * max_points   # rows, holes included
    pts, nrm = geometry.clean_cloud(_float_rows(points, big), _float_rows(normals, big),
                                    renormalise=not big)   # big: only the kept rows, below
    geometry.check_object_extent(pts)                  # hand-scale objects only
    fps_ordered = pts.shape[0] > max_points          # downsample keeps the FPS order
    if not fps_ordered:                              # small: the whole cloud, as it comes
        pts = np.asarray(pts, dtype=np.float64)
        if nrm is None:
            nrm = geometry.estimate_normals(pts)
    support, nrm_s = presample(pts, nrm, max_points)   # bounded work below
    support = np.asarray(support, dtype=np.float64)
    pts, nrm = geometry.downsample(support, nrm_s, max_points, method='fps',
                                   generator=np.random.default_rng(seed))
    if nrm is None:
        nrm = geometry.estimate_normals(pts, support=support)
    elif big and normals is not None:
        nrm = unit_normals(nrm)
    pts = np.asarray(pts, dtype=np.float64)
    nrm = np.asarray(nrm, dtype=np.float64)
    centre = 0.5 * (pts.min(0) + pts.max(0))                         # (3,) bbox centre
    return ObjectCloud(points=torch.as_tensor(pts - centre, dtype=dtype, device=device),
                       normals=torch.as_tensor(nrm, dtype=dtype, device=device),
                       centre=centre, fps_ordered=fps_ordered)


def draw_controls(request: GraspRequest, seed: int, dtype: torch.dtype,
                  device: torch.device) -> Controls:
    """The request's controls for its ``num_samples`` grasps; a missing direction is uniform
    on the sphere, a missing root distance uniform in ``SAMPLED_ROOT_DISTANCE_RANGE``, a
    missing shape standard normal clipped to ``MAX_ABS_BETA`` (drawn in that order)."""
    rng = np.random.default_rng(seed)
    sampled = {'seed': seed}
    if request.direction is None:
        d = rng.normal(size=3)
        d /= max(np.linalg.norm(d), 1e-12)
        sampled['direction'] = d.tolist()
    else:
        d = np.asarray(request.direction, dtype=np.float64)
    if request.root_distance is None:
        r = float(rng.uniform(*SAMPLED_ROOT_DISTANCE_RANGE))
        sampled['root_distance'] = r
    else:
        r = float(request.root_distance)
    if request.shape is None:
        beta = np.clip(rng.normal(size=NUM_BETAS), -MAX_ABS_BETA, MAX_ABS_BETA)
        sampled['shape'] = beta.tolist()
    else:
        beta = np.asarray(request.shape, dtype=np.float64)
    n = request.num_samples
    return Controls(
        direction=torch.as_tensor(d, dtype=dtype, device=device).expand(n, 3).contiguous(),
        root_distance=torch.full((n,), r, dtype=dtype, device=device),
        shape=torch.as_tensor(beta, dtype=dtype, device=device).expand(n, NUM_BETAS).contiguous(),
        requested_direction=d, requested_root_distance=r, sampled=sampled)
