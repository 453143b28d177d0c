"""A virtual depth camera for the single-view protocol (numpy only: no GL, no embree).

The camera is a pinhole with square pixels: ``width x height`` pixels over a horizontal field
of view ``hfov_deg``; pixel (row v, column u) looks through its centre
``((u + 0.5 - width / 2) / f, (v + 0.5 - height / 2) / f, 1)`` in the optical frame (z forward,
x right, y down; the camera at the origin), ``f = (width / 2) / tan(hfov / 2)`` pixels.

Rendering is exact ray casting: each triangle is projected to find the pixels whose centres
it may cover (its pixel bounding box), and the pixel's ray is intersected with the triangle
(Moller-Trumbore); the nearest hit per pixel wins. An optional infinite plane (the table) is
intersected analytically and occludes what lies behind it. Depth noise is Gaussian along the
ray: ``p + eps * ray``, ``eps ~ N(0, sigma)``, ``ray`` the unit ray of the pixel.

Frames: "world" is the scene frame the mesh is given in (for the protocol: the table is z = 0,
+z up, the object resting on it). ``camera_pose`` is the 4x4 pose of the camera in the world,
``x_world = R x_cam + t``. The plane ``n . x + d = 0`` of a view is given in the camera frame
with the unit normal pointing away from the table (up, towards the free half-space).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

UP = np.array([0.0, 0.0, 1.0])
NEAR_M = 0.01
"""Triangles with a vertex closer than this along the optical axis are not rendered."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with square pixels (see the module docstring)."""

    width: int = 320
    height: int = 240
    hfov_deg: float = 60.0

    def __post_init__(self):
        for name in ('width', 'height'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 4096:
                raise ValueError(f'Intrinsics.{name}={v!r}: expected an int in 1..4096')
        if not 1.0 <= float(self.hfov_deg) <= 170.0:
            raise ValueError(f'Intrinsics.hfov_deg={self.hfov_deg}: expected in [1, 170] degrees')

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width / np.tan(np.radians(self.hfov_deg) / 2.0)

    def rays(self) -> np.ndarray:
        """Unit ray of every pixel centre, ``(H, W, 3)`` in the optical frame."""
        f = self.focal_px
        u = (np.arange(self.width) + 0.5 - 0.5 * self.width) / f            # (W,)
        v = (np.arange(self.height) + 0.5 - 0.5 * self.height) / f          # (H,)
        uu, vv = np.meshgrid(u, v)                                          # (H, W)
        d = np.stack([uu, vv, np.ones_like(uu)], axis=-1)                   # (H, W, 3)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass
class DepthView:
    """One rendered view. Points are in the camera's optical frame, metres."""

    organised: np.ndarray          # (H, W, 3), NaN where no return
    points: np.ndarray             # (M, 3) the finite points of ``organised``, row-major order
    is_table: np.ndarray           # (M,) bool: a table leftover (not the object)
    pixels: np.ndarray             # (M, 2) int (row, column) of each point
    camera_pose: np.ndarray        # (4, 4) camera in the world: x_world = R x_cam + t
    table_plane: Optional[np.ndarray]   # (4,) [a, b, c, d] in the camera frame, or None
    intrinsics: Intrinsics

    @property
    def viewpoint(self) -> np.ndarray:
        """The sensor position in the cloud's frame: the origin of the optical frame."""
        return np.zeros(3)

    def to_world(self, x: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(..., 3)`` in the world frame."""
        R, t = self.camera_pose[:3, :3], self.camera_pose[:3, 3]
        return np.asarray(x, dtype=np.float64) @ R.T + t


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = UP) -> np.ndarray:
    """The 4x4 pose of an optical-frame camera at ``eye`` looking at ``target`` (image "up"
    towards ``up``): z = unit(target - eye), x = unit(z x up), y = z x x (down in the image)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    if not np.linalg.norm(z) > 1e-9:
        raise ValueError(f'look_at: eye {eye.tolist()} and target coincide')
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:                 # looking along `up`: any right vector will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)                              # columns: camera axes
    pose[:3, 3] = eye
    return pose


def orbit_pose(target: Sequence[float], distance_m: float, elevation_deg: float,
               azimuth_deg: float) -> np.ndarray:
    """A camera ``distance_m`` from ``target``, ``elevation_deg`` above the horizontal plane
    through it, at ``azimuth_deg`` about +z (0: on the +x side), looking at the target."""
    if not 0.05 <= float(distance_m) <= 10.0:
        raise ValueError(f'distance_m={distance_m}: expected in [0.05, 10] m')
    if not -89.0 <= float(elevation_deg) <= 89.0:
        raise ValueError(f'elevation_deg={elevation_deg}: expected in [-89, 89] degrees')
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    offset = distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(np.asarray(target, dtype=np.float64) + offset, target)


def plane_in_camera(plane_world: Sequence[float], camera_pose: np.ndarray) -> np.ndarray:
    """A world plane ``n . x + d = 0`` (unit n) in the camera frame: ``(R^T n, n . t + d)``."""
    p = np.asarray(plane_world, dtype=np.float64)
    R, t = camera_pose[:3, :3], camera_pose[:3, 3]
    return np.concatenate([R.T @ p[:3], [p[:3] @ t + p[3]]])


def _candidate_pairs(tri_cam: np.ndarray, intr: Intrinsics):
    """(triangle index, pixel row, pixel column) of every pixel in each triangle's projected
    bounding box; triangles reaching behind ``NEAR_M`` are dropped."""
    f = intr.focal_px
    z = tri_cam[..., 2]                                                     # (F, 3)
    front = (z > NEAR_M).all(axis=1)
    tri = tri_cam[front]
    idx = np.nonzero(front)[0]
    u = tri[..., 0] / tri[..., 2] * f + 0.5 * intr.width - 0.5              # (F', 3) column coords
    v = tri[..., 1] / tri[..., 2] * f + 0.5 * intr.height - 0.5
    u0 = np.clip(np.ceil(u.min(1)), 0, intr.width).astype(np.int64)
    u1 = np.clip(np.floor(u.max(1)), -1, intr.width - 1).astype(np.int64)
    v0 = np.clip(np.ceil(v.min(1)), 0, intr.height).astype(np.int64)
    v1 = np.clip(np.floor(v.max(1)), -1, intr.height - 1).astype(np.int64)
    nu = np.maximum(u1 - u0 + 1, 0)
    nv = np.maximum(v1 - v0 + 1, 0)
    count = nu * nv                                                         # (F',) pixels per box
    keep = count > 0
    idx, u0, v0, nu, count = idx[keep], u0[keep], v0[keep], nu[keep], count[keep]
    owner = np.repeat(np.arange(idx.size), count)                           # (K,)
    local = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    rows = v0[owner] + local // nu[owner]
    cols = u0[owner] + local % nu[owner]
    return idx[owner], rows, cols


def ray_cast_mesh(vertices_cam: np.ndarray, faces: np.ndarray, intr: Intrinsics,
                  chunk: int = 2_000_000) -> np.ndarray:
    """Distance along each pixel's unit ray to the nearest triangle, ``(H, W)``, inf where
    the ray misses (both faces of a triangle are hit: meshes are closed)."""
    tri_cam = np.asarray(vertices_cam, dtype=np.float64)[np.asarray(faces)]  # (F, 3, 3)
    rays = intr.rays()                                                      # (H, W, 3)
    depth = np.full(intr.height * intr.width, np.inf)
    tri_idx, rows, cols = _candidate_pairs(tri_cam, intr)
    for s in range(0, tri_idx.size, chunk):
        t_i, r_i, c_i = tri_idx[s:s + chunk], rows[s:s + chunk], cols[s:s + chunk]
        a, b, c = (tri_cam[t_i, k] for k in range(3))                       # (K, 3) each
        d = rays[r_i, c_i]                                                  # (K, 3)
        e1, e2 = b - a, c - a
        p = np.cross(d, e2)
        det = (e1 * p).sum(1)
        ok = np.abs(det) > 1e-18
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s_vec = -a                                                          # ray origin is 0
        bu = (s_vec * p).sum(1) * inv
        q = np.cross(s_vec, e1)
        bv = (d * q).sum(1) * inv
        t = (e2 * q).sum(1) * inv                                           # (K,) distance along ray
        hit = ok & (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (t > NEAR_M)
        np.minimum.at(depth, r_i[hit] * intr.width + c_i[hit], t[hit])
    return depth.reshape(intr.height, intr.width)


def ray_cast_plane(plane_cam: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Distance along each pixel's ray to the plane ``n . x + d = 0`` (camera frame), ``(H, W)``;
    inf where the ray is parallel to it or meets it behind the camera."""
    n, d = np.asarray(plane_cam[:3], dtype=np.float64), float(plane_cam[3])
    denom = intr.rays() @ n                                                 # (H, W)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -d / denom
    return np.where(np.isfinite(t) & (t > NEAR_M), t, np.inf)


def _table_leftovers(table_hit: np.ndarray, world: np.ndarray, mesh_bounds: np.ndarray,
                     count: int, margin_m: float, rng: np.random.Generator) -> np.ndarray:
    """``count`` table pixels (flat indices) whose hits lie within ``margin_m`` of the object's
    footprint (its x-y bounding box), drawn without replacement; fewer when fewer are seen."""
    lo, hi = mesh_bounds[0, :2] - margin_m, mesh_bounds[1, :2] + margin_m
    near = table_hit & np.all((world[..., :2] >= lo) & (world[..., :2] <= hi), axis=-1)
    cand = np.flatnonzero(near)
    if count <= 0 or cand.size == 0:
        return np.zeros(0, dtype=np.int64)
    return np.sort(rng.choice(cand, size=min(count, cand.size), replace=False))


def render_view(mesh, camera_pose: np.ndarray, rng: np.random.Generator, *,
                intrinsics: Intrinsics = Intrinsics(), noise_m: float = 0.0,
                table_plane_world: Optional[Sequence[float]] = (0.0, 0.0, 1.0, 0.0),
                table_fraction: float = 0.0, table_margin_m: float = 0.03) -> DepthView:
    """Render ``mesh`` (a trimesh in the world frame) from ``camera_pose``.

    The table plane (world frame, None: no table) occludes what lies below it; a share
    ``table_fraction`` of the object's point count is added as table leftovers, drawn from
    the visible table within ``table_margin_m`` of the object's footprint. Every return gets
    Gaussian noise of ``noise_m`` along its ray (``rng``: the only source of randomness)."""
    if not 0.0 <= float(noise_m) <= 0.05:
        raise ValueError(f'noise_m={noise_m}: expected in [0, 0.05] m')
    if not 0.0 <= float(table_fraction) <= 1.0:
        raise ValueError(f'table_fraction={table_fraction}: expected in [0, 1]')
    if table_fraction > 0 and table_plane_world is None:
        raise ValueError('table_fraction > 0 needs a table_plane_world')
    pose = np.asarray(camera_pose, dtype=np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    verts_cam = (np.asarray(mesh.vertices, dtype=np.float64) - t) @ R        # R^T (x - t): (V, 3)
    intr = intrinsics
    obj_t = ray_cast_mesh(verts_cam, np.asarray(mesh.faces), intr)          # (H, W)
    plane_cam = None if table_plane_world is None else plane_in_camera(table_plane_world, pose)
    table_t = np.full_like(obj_t, np.inf) if plane_cam is None else ray_cast_plane(plane_cam, intr)
    rays = intr.rays()                                                      # (H, W, 3)
    obj_hit = np.isfinite(obj_t) & (obj_t <= table_t)                       # the table occludes
    keep = obj_hit.ravel().copy()
    is_table_px = np.zeros(keep.size, dtype=bool)
    if table_fraction > 0:
        table_hit = np.isfinite(table_t) & ~obj_hit
        world = (rays * np.where(np.isfinite(table_t), table_t, 0.0)[..., None]) @ R.T + t
        n_table = int(round(table_fraction * int(obj_hit.sum())))
        chosen = _table_leftovers(table_hit, world, np.asarray(mesh.bounds), n_table, table_margin_m, rng)
        keep[chosen] = True
        is_table_px[chosen] = True
    depth = np.where(obj_hit, obj_t, table_t).ravel()                       # (H*W,)
    flat = np.flatnonzero(keep)
    noisy = depth[flat] + (rng.normal(0.0, noise_m, flat.size) if noise_m > 0 else 0.0)
    pts = rays.reshape(-1, 3)[flat] * noisy[:, None]                        # (M, 3) camera frame
    organised = np.full((intr.height * intr.width, 3), np.nan)
    organised[flat] = pts
    return DepthView(organised=organised.reshape(intr.height, intr.width, 3), points=pts,
                     is_table=is_table_px[flat],
                     pixels=np.stack([flat // intr.width, flat % intr.width], axis=1),
                     camera_pose=pose, table_plane=plane_cam, intrinsics=intr)
