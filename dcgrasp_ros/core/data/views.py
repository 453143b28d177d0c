"""Single-view renders of corpus objects for partial-view training (issue 13's hidden side).

Every corpus object (v2) gets ``num_views`` virtual depth-camera views
(:mod:`dcgrasp_ros.core.geometry.camera`, 320 x 240 over 60 deg), each encoded the way the
pipeline encodes a request cloud (:func:`pipeline.preprocess.prepare_cloud`): the observed
points, farthest-point downsampled to ``max_points``, centred at their bounding-box centre,
BPS-encoded. The corpus stores per object and view the code ``(4096,)`` and that centre
``(3,)`` in the object frame. A grasp's translation label is relative to the full cloud's
centre (the object frame's origin); with a view the model must predict it relative to the
view's centre, which is ``translation - centre`` (the hand's vertices are linear in the
translation; direction, root distance, rotations and the Distance Profile, measured against
the true surface, are unchanged).

Scene of a view (the object's frame kept: the grasps are expressed in it):

* elevated views (``num_views - face_on_views``): the object's +z is up (upright-sampled
  objects stand as generated), the object rests on the table z = 0 at its lowest point; the
  camera looks at its bounding-box centre from ``distance_range_m``, at an elevation drawn
  from ``elevation_range_deg`` and a uniform azimuth;
* face-on views: up is the object's middle principal axis and the camera looks along its
  smallest one (the large face of a slab seen face-on, as the benchmark stands a slab on its
  long edge), elevation 0 at the centre's height, from either side;
* depth noise sigma drawn from ``noise_range_m`` along the ray, and a share of table
  leftovers drawn from ``table_fraction_range`` (points around the footprint, kept as a
  segmentation would keep them).

The randomness of an object's views comes from the generator passed in (the corpus seeds it
from the object's seed), so a view is reproducible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.geometry.camera import Intrinsics, orbit_pose, render_view
from dcgrasp_ros.core.geometry.plane import plane_axes

__all__ = ['ViewConfig', 'render_object_views', 'render_scene_views', 'encode_views',
           'object_view_codes']

TABLE_WORLD = (0.0, 0.0, 1.0, 0.0)
MIN_VIEW_POINTS = 32
"""A view with fewer points (e.g. the object hidden by the table) is stored as invalid."""


@dataclass(frozen=True)
class ViewConfig:
    num_views: int = 6
    face_on_views: int = 1
    elevation_range_deg: tuple = (25.0, 55.0)
    distance_range_m: tuple = (0.4, 0.6)
    noise_range_m: tuple = (0.0015, 0.003)
    table_fraction_range: tuple = (0.0, 0.05)
    max_points: int = 2048                       # the pipeline's default max_points
    intrinsics: Intrinsics = Intrinsics()

    def __post_init__(self):
        if not 1 <= int(self.num_views) <= 64:
            raise ValueError(f'num_views: {self.num_views} outside [1, 64]')
        if not 0 <= int(self.face_on_views) <= int(self.num_views):
            raise ValueError(f'face_on_views: {self.face_on_views} outside [0, num_views]')
        lo, hi = self.elevation_range_deg
        if not -89.0 <= lo <= hi <= 89.0:
            raise ValueError(f'elevation_range_deg: {self.elevation_range_deg} must be increasing in [-89, 89]')
        lo, hi = self.noise_range_m
        if not 0.0 <= lo <= hi <= 0.05:
            raise ValueError(f'noise_range_m: {self.noise_range_m} must be increasing in [0, 0.05] m')
        lo, hi = self.table_fraction_range
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f'table_fraction_range: {self.table_fraction_range} must be increasing in [0, 1]')
        if not 32 <= int(self.max_points) <= 100000:
            raise ValueError(f'max_points: {self.max_points} outside [32, 100000]')


def _face_on_rotation(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Object -> world rotation whose rows are (face normal, up x normal, up): the smallest
    principal axis (random sign) along +x, the middle one up."""
    x = vertices - vertices.mean(0)
    _, vecs = np.linalg.eigh(x.T @ x)                    # ascending eigenvalues
    n = vecs[:, 0] * (1.0 if rng.random() < 0.5 else -1.0)
    up = vecs[:, 1] * (1.0 if rng.random() < 0.5 else -1.0)
    return np.stack([n, np.cross(up, n), up])


def render_object_views(mesh, rng: np.random.Generator, config: ViewConfig = ViewConfig()) -> list:
    """Observed points of each view of ``mesh`` (a closed trimesh in the object frame), each
    ``(M_i, 3)`` in the object frame, table leftovers included (see the module docstring)."""
    return [points for points, _ in render_scene_views(mesh, None, rng, config)]


def _plane_frame(plane: np.ndarray) -> np.ndarray:
    """Object -> world rotation whose last row is the plane's unit normal (world +z up)."""
    n = np.asarray(plane[:3], dtype=np.float64)
    n = n / np.linalg.norm(n)
    return np.stack([*plane_axes(n), n])


def _face_on_azimuth(world: np.ndarray, rng: np.random.Generator) -> float:
    """Azimuth (deg) of a camera looking along the smallest horizontal principal axis of
    ``world (V, 3)`` vertices, from either side."""
    xy = world[:, :2] - world[:, :2].mean(0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    a = vecs[:, 0] * (1.0 if rng.random() < 0.5 else -1.0)
    return float(np.degrees(np.arctan2(a[1], a[0])))


def render_scene_views(mesh, plane, rng: np.random.Generator,
                       config: ViewConfig = ViewConfig()) -> list:
    """``[(points (M_i, 3), eye (3,))]`` per view of ``mesh`` (object frame), ``eye`` the
    camera's position in the object frame. ``plane`` None: the scenes of the module docstring
    (the object upright on the table z = 0, face-on views turned to their face). With a support
    plane ``[n, d]`` (corpus v3, the object's lowest point on it) the object stands on that
    plane as the corpus placed it: the table is the plane, elevated views look down on it, and
    a face-on view looks horizontally along the object's smallest horizontal principal axis
    from the height of its centre."""
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    out = []
    for v in range(int(config.num_views)):
        face_on = v >= int(config.num_views) - int(config.face_on_views)
        if plane is not None:
            R = _plane_frame(plane)
            shift = np.array([0.0, 0.0, float(plane[3])])
        else:
            R = _face_on_rotation(verts, rng) if face_on else np.eye(3)
            shift = np.array([0.0, 0.0, -(verts @ R.T)[:, 2].min()])
        world_mesh = mesh.copy()
        world_mesh.vertices = verts @ R.T + shift
        target = world_mesh.bounds.mean(0)
        elevation = 0.0 if face_on else float(rng.uniform(*config.elevation_range_deg))
        if not face_on:
            azimuth = float(rng.uniform(0.0, 360.0))
        else:
            azimuth = _face_on_azimuth(np.asarray(world_mesh.vertices), rng) if plane is not None else 0.0
        pose = orbit_pose(target, float(rng.uniform(*config.distance_range_m)), elevation, azimuth)
        dv = render_view(world_mesh, pose, rng, intrinsics=config.intrinsics,
                         noise_m=float(rng.uniform(*config.noise_range_m)),
                         table_plane_world=TABLE_WORLD,
                         table_fraction=float(rng.uniform(*config.table_fraction_range)))
        out.append(((dv.to_world(dv.points) - shift) @ R,                 # world -> object frame
                    (pose[:3, 3] - shift) @ R))
    return out


def encode_views(views: list, bps, max_points: int, rng: np.random.Generator):
    """Each view cloud as the pipeline encodes a request: farthest-point downsampled to
    ``max_points`` (start from ``rng``), centred at its bounding-box centre, BPS-encoded.
    Returns codes ``(V, B)`` float32, centres ``(V, 3)`` float32 (object frame) and
    ``valid (V,)`` bool (views with fewer than ``MIN_VIEW_POINTS`` points: zeros, invalid)."""
    V, B = len(views), int(bps.num_points)
    codes = np.zeros((V, B), np.float32)
    centres = np.zeros((V, 3), np.float32)
    valid = np.zeros(V, bool)
    for i, pts in enumerate(views):
        pts = np.asarray(pts, dtype=np.float64)
        pts = pts[np.isfinite(pts).all(1)]
        if pts.shape[0] < MIN_VIEW_POINTS:
            continue
        pts, _ = geometry.downsample(pts, None, int(max_points), method='fps', generator=rng)
        pts = np.asarray(pts, dtype=np.float64)
        c = 0.5 * (pts.min(0) + pts.max(0))
        codes[i] = bps.encode((pts - c).astype(np.float32))[0].numpy()
        centres[i] = c
        valid[i] = True
    return codes, centres, valid


def object_view_codes(mesh, bps, rng: np.random.Generator, config: ViewConfig = ViewConfig()):
    """:func:`render_object_views` then :func:`encode_views`: ``(codes, centres, valid)``."""
    return encode_views(render_object_views(mesh, rng, config), bps, config.max_points, rng)
