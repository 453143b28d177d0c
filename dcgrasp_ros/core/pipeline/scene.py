"""The scene of a request (issue 13): the sensor viewpoint and the support plane (table).

Step 1 of :mod:`.grasp_pipeline` runs :func:`prepare_scene` before ``preprocess.prepare_cloud``
when the request gives a ``viewpoint`` or a ``support_plane`` (otherwise nothing here runs and
the pipeline behaves exactly as without this module):

* **support plane** ``[a, b, c, d]`` (normalised by ``GraspRequest``; unit normal away from
  the table) or ``'auto'`` (``geometry.plane.detect_support_plane`` with
  ``PipelineConfig.support_plane_threshold_m``, facing the viewpoint when known): the points
  at or below ``threshold`` above the plane are the table and are dropped from the object.
  ``'auto'`` that finds no support (e.g. a box face seen face-on: one plane, nothing above
  it) continues without a plane and says so in the result's ``warnings``.
* **viewpoint** ``(3,)``, the sensor position in the cloud frame: every surface a sensor
  observes faces it, so estimated normals are oriented towards it (:func:`view_normals`:
  sign per MST component, then a normal with ``<n, v - p> < 0`` is reflected about the plane
  normal to its view ray). (Without the viewpoint, 98.6 % of the normals of a
  face-on box face pointed into the object: a flat patch has no inside to tell.) Normals the
  caller gives are trusted as they are, never flipped: they come from a fused or complete
  model (outward, also on the side away from the sensor) or from a driver that oriented them
  already, and the node's default viewpoint (the frame origin) would turn the far side of a
  complete cloud inside out.

:func:`complete_view` (``PipelineConfig.view_completion = 'mirror'``, the default) adds the
plausible hidden back to a single view's cloud: the observed points mirrored about the object's
centre plane (``geometry.visibility.ViewRays.back_surface``), so that the model sees an
object like the complete ones it was trained on, and the refinement's collision and root
distance have a back to stop at (without it, fingers wrapping round to the hidden side lay
behind the front shell, looked deep inside, and the collision threw the hand back towards the
camera: single-view Pen 1 cm 8.0 -> 4.5 %, r-Dist 26.4 -> 21.1 mm; BENCHMARKS.md region
single-view).

:func:`scene_view` gives the refinement and the metrics what a single view tells about space
(``geometry.visibility.ViewRays`` of the *observed* points: free space, the observed surface,
unknown space behind it), so that contacts on the completed back still count as unobserved.

:func:`table_clearances` measures every grasp (hand vertices and a forearm capsule of
``RefinementConfig.forearm_length_m`` / ``forearm_radius_m`` behind the wrist, see
``geometry.plane.hand_forearm_clearance``); :func:`direction_warning` says when a requested
direction can only be reached through the table.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.geometry.plane import (
    detect_support_plane,
    forearm_axis,
    hand_forearm_clearance,
    plane_height,
)
from dcgrasp_ros.core.geometry.visibility import ViewRays
from dcgrasp_ros.core.pipeline.preprocess import presample

__all__ = ['Scene', 'prepare_scene', 'complete_view', 'orient_towards', 'view_normals', 'table_clearances', 'direction_warning',
           'shift_plane', 'scene_view', 'NO_SCENE', 'SUPPORT_PLANE_MODES']

SUPPORT_PLANE_MODES = ('none', 'given', 'auto')
"""``Scene.mode``: no plane, the request's plane, a detected one ('auto' that found none is
'none' with a warning)."""


@dataclass(frozen=True)
class Scene:
    """The resolved viewpoint and support plane of a request, in the caller's cloud frame."""

    viewpoint: np.ndarray | None = None          # (3,) float64 metres
    plane: np.ndarray | None = None              # (4,) float64, unit normal away from the table
    mode: str = 'none'                           # one of SUPPORT_PLANE_MODES
    dropped_points: int = 0                      # points removed as the table
    warnings: tuple[str, ...] = ()
    single_view: bool = False                    # a view: normals estimated from the viewpoint
    rays: ViewRays | None = None                 # the observed view (caller's frame), when completed
    completed_points: int = 0                    # plausible back points added (complete_view)


NO_SCENE = Scene()


NORMAL_NEIGHBOURS = 16
"""The neighbourhood (k) of a view's smoothing and of its normal estimate, which share one
neighbour search."""

REVERSED_COS = 0.2
""":func:`orient_towards` negates a normal whose cosine with its view ray is below ``-REVERSED_COS``
(clearly facing away) and reflects the grazing ones."""


def orient_towards(points: np.ndarray, normals: np.ndarray, viewpoint) -> np.ndarray:
    """``normals (P, 3)`` turned to face ``viewpoint (3,)`` (a new array). Every surface point a
    sensor sees has its outward normal towards the sensor, so a normal clearly facing away
    (cosine with its unit view ray ``r`` below ``-REVERSED_COS``) is negated. A grazing one
    facing away (noise, silhouettes) is reflected about the plane normal to ``r`` instead,
    ``n - 2 <n, r> r``: it changes little and stays consistent with its neighbours, where a
    negation would invert its tangential part too (single-view Pen 1 cm 15.4 -> 12.5 %, 12.2 ->
    10.7 % at two seeds, against negating every normal facing away). Reflecting the clearly
    reversed ones too had left them pointing far off: on the single-view protocol's mug seen
    from 55 deg, 47.5 % of the estimated normals had the wrong sign against the true mesh
    (5.9 % now), 19.0 % on the can from 40 deg (1.8 %)."""
    nrm = np.asarray(normals, dtype=np.float64)
    ray = np.asarray(viewpoint, dtype=np.float64).reshape(3) - points            # (P, 3)
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)        # unit
    cos = (ray * nrm).sum(1)                                                    # (P,)
    out = nrm - 2.0 * np.minimum(cos, 0.0)[:, None] * ray                      # (P, 3) unit
    reversed_ = cos < -REVERSED_COS
    out[reversed_] = -nrm[reversed_]
    return out


def view_normals(points: np.ndarray, viewpoint, neighbours: np.ndarray | None = None) -> np.ndarray:
    """Normals ``(P, 3)`` float64 estimated for ``points (P, 3)`` (MST propagation, sign per
    component towards ``viewpoint (3,)``; ``neighbours`` as ``geometry.estimate_normals``),
    then :func:`orient_towards` the sensor."""
    return orient_towards(points, geometry.estimate_normals(points, NORMAL_NEIGHBOURS,
                                                            viewpoint=viewpoint,
                                                            neighbours=neighbours), viewpoint)


def _plane(points: np.ndarray, request, threshold_m: float, seed: int):
    """(plane or None, mode, warnings) of the request on the cleaned ``points``."""
    if request.support_plane is None:
        return None, 'none', ()
    if isinstance(request.support_plane, str):                          # 'auto'
        fit = detect_support_plane(points, threshold_m=threshold_m,
                                   generator=np.random.default_rng(seed),
                                   viewpoint=request.viewpoint)
        if fit is None:
            return None, 'none', ('support_plane_not_found: support_plane auto found no table '
                                  'under the object (no dominant plane with the object above '
                                  'it); the grasps ignore any table',)
        return fit.plane, 'auto', ()
    return np.asarray(request.support_plane, dtype=np.float64), 'given', ()


def prepare_scene(points, normals, request, threshold_m: float, seed: int,
                  max_points: int | None = None, denoise_iterations: int = 0):
    """``(points (P', 3), normals (P', 3) or None, Scene)``: the cleaned cloud without the
    table points; normals estimated and oriented towards the viewpoint when ``normals`` is None
    and a viewpoint is given (given normals are kept; None stays None without a viewpoint).
    With ``max_points``, a cloud whose normals are estimated here is first bounded with
    ``preprocess.presample`` (what ``prepare_cloud`` keeps of it anyway), so a camera frame
    costs the estimate of ``PRESAMPLE_FACTOR * max_points`` points, not of the whole frame.
    Before the estimate the view's points are smoothed along their view rays
    (``geometry.denoise_along_rays``, ``denoise_iterations`` times; 0: off). ValueError when
    fewer than ``MIN_POINTS`` object points remain above the plane."""
    pts, nrm = geometry.clean_cloud(np.asarray(points, dtype=np.float64),
                                    None if normals is None
                                    else np.asarray(normals, dtype=np.float64))
    plane, mode, warnings = _plane(pts, request, threshold_m, seed)
    dropped = 0
    if plane is not None:
        keep = plane_height(pts, plane) > threshold_m                      # (P,) above the table
        dropped = int((~keep).sum())
        if keep.sum() < geometry.MIN_POINTS:
            raise ValueError(f'support_plane {np.round(plane, 4).tolist()}: only {int(keep.sum())} '
                             f'of {pts.shape[0]} points lie more than {threshold_m} m above it; '
                             f'at least {geometry.MIN_POINTS} object points are needed (is the '
                             'normal pointing away from the table?)')
        pts = pts[keep]
        nrm = None if nrm is None else nrm[keep]
    vp = request.viewpoint
    if vp is not None and nrm is None:
        if max_points is not None:
            pts, _ = presample(pts, None, max_points)                     # (<= 2 max_points, 3)
        nbr = None
        if denoise_iterations > 0:                 # one neighbour search serves both steps
            nbr = geometry.neighbour_indices(pts, NORMAL_NEIGHBOURS)
            pts = geometry.denoise_along_rays(pts, vp, NORMAL_NEIGHBOURS, denoise_iterations,
                                              neighbours=nbr)
        nrm = view_normals(pts, vp, nbr)
    scene = Scene(viewpoint=None if vp is None else np.asarray(vp, dtype=np.float64),
                  plane=plane, mode=mode, dropped_points=dropped, warnings=warnings,
                  single_view=vp is not None and normals is None)
    return pts, nrm, scene


def complete_view(points: np.ndarray, normals: np.ndarray, scene: Scene,
                  margin_m: float) -> tuple[np.ndarray, np.ndarray, Scene]:
    """A single view's cloud ``points, normals (P, 3)`` (caller's frame, normals facing the
    sensor) with its plausible hidden back appended (``ViewRays.back_surface`` with
    ``margin_m``) -> ``(points (P + M, 3), normals (P + M, 3), scene)``, the scene keeping the
    observed view (``Scene.rays``, for :func:`scene_view`) and ``M``. A complete cloud (not
    ``scene.single_view``) comes back as it is."""
    if not scene.single_view:                    # (a single view always has its viewpoint)
        return points, normals, scene
    rays = ViewRays(points, scene.viewpoint, support_plane=scene.plane)
    back, back_normals = rays.back_surface(normals, margin_m)
    return (np.concatenate([points, back]), np.concatenate([normals, back_normals]),
            replace(scene, rays=rays, completed_points=int(back.shape[0])))


def scene_view(scene: Scene, points: Tensor, centre: np.ndarray, plane: np.ndarray | None):
    """The ``geometry.visibility.ViewRays`` of a single view in the pipeline's frame (centred
    at ``centre``; ``plane`` the support plane in it or None): the observed view of
    :func:`complete_view` moved there, else that of the cloud ``points (P, 3)``; None for a
    complete cloud: no viewpoint, or normals given by the caller (a fused or complete model:
    its back was observed too)."""
    if scene.viewpoint is None or not scene.single_view:
        return None
    if scene.rays is not None:
        return scene.rays.translated(-np.asarray(centre, dtype=np.float64))
    return ViewRays(points.detach().cpu().double().numpy(), scene.viewpoint - centre,
                    support_plane=plane)


def shift_plane(plane: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The plane (4,) in the frame translated by ``-centre`` (the pipeline's centred frame)."""
    return np.concatenate([plane[:3], [plane[3] + plane[:3] @ centre]])


def table_clearances(vertices: Tensor, joints: Tensor, plane: np.ndarray | None,
                     length_m: float, radius_m: float) -> Tensor:
    """Per grasp, the lowest signed height of the hand ``vertices (N, S, 3)`` and of its
    forearm capsule (from ``joints (N, 16, 3)``) above ``plane`` (in the same frame) -> (N,)
    metres; NaN without a plane."""
    if plane is None:
        return torch.full((vertices.shape[0],), float('nan'), dtype=vertices.dtype,
                          device=vertices.device)
    with torch.no_grad():
        return hand_forearm_clearance(vertices, joints[:, 0], forearm_axis(joints), plane,
                                      length_m, radius_m)


def direction_warning(direction: np.ndarray, root_distance: float, points: np.ndarray,
                      plane: np.ndarray | None, length_m: float, radius_m: float,
                      tolerance_m: float) -> str | None:
    """A warning when the unit hand ``direction (3,)`` can only be reached through the plane:
    the wrist is at most ``root_distance`` above the highest object point, and the forearm
    lies behind it along ``-direction``; if even then its far end stays more than
    ``tolerance_m`` below ``radius_m`` above the plane, no grasp with that direction clears
    the table. None otherwise (or without a plane)."""
    if plane is None:
        return None
    up = float(np.asarray(direction, dtype=np.float64) @ plane[:3])     # > 0: fingers point up
    top = float(plane_height(points, plane).max())                      # metres above the table
    elbow = top + float(root_distance) - length_m * up - radius_m        # best-case height
    if elbow >= -tolerance_m:
        return None
    return (f'direction_through_support_plane: the requested direction points '
            f'{np.degrees(np.arcsin(min(1.0, max(-1.0, up)))):.0f} deg up, away from the '
            f'support plane (the hand would come from below the table): even with the wrist '
            f'{root_distance:.3f} m above the top of the object the forearm ends '
            f'{-elbow:.3f} m below the table; choose a direction pointing down or sideways')
