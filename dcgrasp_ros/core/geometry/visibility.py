"""What a single view tells about space (issue 13): free space, the observed surface and
unknown space, and a plausible thickness of the object behind what was seen.

A depth camera at ``viewpoint`` sees, along each of its rays, the first surface the ray hits.
Along a ray that hits the object, the space between the sensor and the observed point is known
to be empty (**free space**), the observed point is on the surface, and what lies behind it is
**unknown**: inside the object up to its unseen thickness, outside beyond. A ray that passes
beside the silhouette is free all the way.

* :class:`ViewRays` looks rays up: for query points, whether their ray hits the observed
  surface (an observed point within ``radius`` of the ray in the pinhole image about the mean
  view axis), the depth of that surface along the ray, and how far behind it the point lies
  (:meth:`ViewRays.depth_behind`: < 0 in front, in free space; > 0 behind, in unknown space).
* The plausible thickness along a ray (:meth:`ViewRays.thickness`): the object is taken to be
  mirror-symmetric about a plane through its centre, normal ``m`` (the view axis; with a support
  plane its horizontal part: objects stand upright on a table). The centre's depth along ``m``
  comes from :func:`centre_depth` (circles fitted to horizontal slices of the observed cloud:
  exact for solids of revolution about the vertical, spheres and boxes seen across an edge; a
  flat face seen face-on becomes a thin slab). Along a ray hitting the front at ``f`` the back
  then lies ``2 (c - <f, m>) / <u, m>`` behind it (at least ``min_thickness_m``, at most
  ``max_thickness_m``), and a ray ends at the table. On the evaluation objects seen at 0-55 deg, mirrored observed points
  were more than 5 mm inside the true mesh for at most 4 % of them (up to 90 % were more than
  5 mm outside on a face-on slab or a sphere seen from above: the estimate errs on the thick,
  penetration-safe side). The mirrored observed points that stay hidden and above the table
  are kept as ``back_points``, the plausible back surface (the wrist's distance to it).
* :meth:`ViewRays.back_surface` gives that back as an oriented cloud (normals reflected too),
  optionally moved further from the sensor: the single-view completion of
  ``pipeline.scene.complete_view``. :meth:`ViewRays.translated` moves a view into another frame
  (the pipeline's centred one) without looking anything up again.

numpy, float64; the look-ups use a scipy k-d tree.
"""
from __future__ import annotations

import copy

import numpy as np

__all__ = ['ViewRays', 'centre_depth', 'FREE_MARGIN_M', 'MIN_THICKNESS_M', 'MAX_THICKNESS_M']

FREE_MARGIN_M = 0.004
"""Depth noise allowance: a point counts as in front of (behind) the observed surface when it is
more than this in front of (behind) it along its ray."""
MIN_THICKNESS_M = 0.01
"""Least plausible thickness behind the observed surface (a thin slab seen face-on)."""
MAX_THICKNESS_M = 0.15
"""Largest plausible thickness (hand-scale objects)."""


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


class ViewRays:
    """The observed surface of one view, looked up by view ray (see the module docstring).

    points (P, 3) metres: the observed cloud; viewpoint (3,): the sensor, same frame;
    support_plane (4,) or None: the table (unit normal up; the mirror plane is then vertical,
    and no ray goes on through the table). ``radius_factor`` times the
    median angular spacing of the observed points is the largest angular distance at which a
    ray still counts as hitting one of them."""

    def __init__(self, points, viewpoint, support_plane=None, radius_factor: float = 2.5,
                 min_thickness_m: float = MIN_THICKNESS_M,
                 max_thickness_m: float = MAX_THICKNESS_M):
        from scipy.spatial import cKDTree
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if pts.shape[0] < 8 or not np.isfinite(pts).all():
            raise ValueError(f'ViewRays needs at least 8 finite points, got {pts.shape[0]}')
        if vp.shape != (3,) or not np.isfinite(vp).all():
            raise ValueError(f'viewpoint must be 3 finite numbers [x, y, z], got {vp.tolist()}')
        if not 0.0 < min_thickness_m <= max_thickness_m:
            raise ValueError(f'thickness range [{min_thickness_m}, {max_thickness_m}] m: expected '
                             '0 < min <= max')
        self.viewpoint = vp
        self.points = pts
        self.plane = None if support_plane is None else \
            np.asarray(support_plane, dtype=np.float64).reshape(4)
        up = None if self.plane is None else self.plane[:3]
        rays = pts - vp
        self.depth = np.linalg.norm(rays, axis=1)                       # (P,) metres
        if float(self.depth.min()) < 1e-6:
            raise ValueError('viewpoint coincides with an observed point: expected the sensor '
                             'position in front of the surface')
        self.axis = _unit(_unit(rays).mean(0))                          # (3,) mean view axis
        self.e2 = self._vertical(pts, up)
        self.e1 = np.cross(self.e2, self.axis)
        uv = self.image(pts)
        self.tree = cKDTree(uv)
        d, _ = self.tree.query(uv, k=2)
        self.spacing = float(np.median(d[:, 1]))                        # angular spacing (tan)
        self.radius = radius_factor * max(self.spacing, 1e-6)
        m = self.axis
        if up is not None:
            upv = _unit(np.asarray(up, dtype=np.float64).reshape(3))
            horizontal = m - (m @ upv) * upv
            if np.linalg.norm(horizontal) > 0.3:
                m = _unit(horizontal)
        self.mirror_normal = m                                          # (3,) unit
        self.mirror_offset = centre_depth(self, pts, m)                 # plane <p, m> = offset
        self.min_thickness_m, self.max_thickness_m = float(min_thickness_m), float(max_thickness_m)
        mirrored, keep = self._mirror(0.0)
        self.back_points = mirrored[keep]                               # (M, 3) plausible back
        self._back_tree = cKDTree(self.back_points) if len(self.back_points) else None

    def _mirror(self, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The observed points mirrored about the centre plane moved ``margin_m`` away from the
        sensor, ``(P, 3)``, and which of them form the plausible back ``(P,)`` bool: points in
        front of that plane whose image stays hidden (not in free space) and above the
        table."""
        m, off = self.mirror_normal, self.mirror_offset + float(margin_m)
        depth_m = self.points @ m
        mirrored = self.points + 2.0 * (off - depth_m)[:, None] * m
        keep = (depth_m < off) & ~self.free(mirrored)
        if self.plane is not None:
            keep &= mirrored @ self.plane[:3] + self.plane[3] > FREE_MARGIN_M
        return mirrored, keep

    def back_surface(self, normals, margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The plausible hidden back of the object as an oriented cloud (the single-view
        completion): the observed points with their outward ``normals (P, 3)`` mirrored about
        the centre plane moved ``margin_m`` further from the sensor (a thicker, penetration-safe
        estimate), those that stay hidden and above the table. -> ``(M, 3)`` points and ``(M,
        3)`` normals (reflected too: a normal facing the sensor faces away from it)."""
        nrm = np.asarray(normals, dtype=np.float64).reshape(self.points.shape)
        if not 0.0 <= float(margin_m) <= self.max_thickness_m:
            raise ValueError(f'margin_m={margin_m}: expected 0 <= margin <= {self.max_thickness_m} m')
        mirrored, keep = self._mirror(margin_m)
        m = self.mirror_normal
        reflected = nrm - 2.0 * (nrm @ m)[:, None] * m
        return mirrored[keep], reflected[keep]

    def translated(self, offset) -> 'ViewRays':
        """The same view in the frame translated by ``offset (3,)`` (every point ``p`` there is
        ``p + offset``): points, viewpoint, table plane, centre plane and back points moved; the
        image look-up is unchanged (it depends only on ``q - viewpoint``)."""
        from scipy.spatial import cKDTree
        t = np.asarray(offset, dtype=np.float64).reshape(3)
        out = copy.copy(self)
        out.points = self.points + t
        out.viewpoint = self.viewpoint + t
        if self.plane is not None:
            out.plane = np.concatenate([self.plane[:3], [self.plane[3] - self.plane[:3] @ t]])
        out.mirror_offset = self.mirror_offset + float(self.mirror_normal @ t)
        out.back_points = self.back_points + t
        out._back_tree = cKDTree(out.back_points) if len(out.back_points) else None
        return out

    def _vertical(self, pts: np.ndarray, up) -> np.ndarray:
        """The image's vertical unit axis (3,): ``up`` (e.g. the table normal) in the image
        plane, else the cloud's longest extent there (a standing object's axis)."""
        a = self.axis
        cand = []
        if up is not None:
            cand.append(np.asarray(up, dtype=np.float64).reshape(3))
        c = pts - pts.mean(0)
        c = c - (c @ a)[:, None] * a
        cand.append(np.linalg.eigh(c.T @ c)[1][:, -1])
        cand.append(np.eye(3)[int(np.argmin(np.abs(a)))])
        for v in cand:
            v = v - (v @ a) * a
            if np.linalg.norm(v) > 0.3:
                return _unit(v)
        raise ValueError('ViewRays: no image axes')                   # pragma: no cover

    def image(self, q: np.ndarray) -> np.ndarray:
        """Pinhole image coordinates (Q, 2) of points ``q (Q, 3)`` about the mean view axis
        (points behind the sensor get coordinates far outside the image)."""
        r = np.asarray(q, dtype=np.float64).reshape(-1, 3) - self.viewpoint
        z = r @ self.axis
        z = np.where(z > 1e-9, z, 1e-9)
        return np.stack([(r @ self.e1) / z, (r @ self.e2) / z], 1)

    def lookup(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points ``q (Q, 3)``: ``(hit (Q,) bool, front (Q,) m, thickness (Q,) m)``: whether
        the ray to each point hits the observed surface, the depth of that surface along the
        ray (the mean of the observed points near the ray; NaN where no hit) and the plausible
        thickness of the object behind it (module docstring; NaN where no hit)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        d, idx = self.tree.query(self.image(q), k=4, distance_upper_bound=self.radius)
        near = np.isfinite(d)                                              # (Q, 4)
        hit = near.any(1)
        safe = np.where(near, idx, 0)
        front = np.where(near, self.depth[safe], 0.0).sum(1) / np.maximum(near.sum(1), 1)
        u = _unit(q - self.viewpoint)                                      # (Q, 3) unit rays
        f = self.viewpoint + front[:, None] * u                            # front surface points
        along = np.maximum(u @ self.mirror_normal, 0.2)
        back = 2.0 * np.maximum(self.mirror_offset - f @ self.mirror_normal, 0.0) / along
        if self.plane is not None:                                         # the table ends it
            down = -(u @ self.plane[:3])
            height = f @ self.plane[:3] + self.plane[3]
            back = np.where(down > 1e-6, np.minimum(back, height / np.maximum(down, 1e-6)), back)
        thick = np.clip(back, self.min_thickness_m, self.max_thickness_m)
        nan = np.full(q.shape[0], np.nan)
        return hit, np.where(hit, front, nan), np.where(hit, thick, nan)

    def depth_behind(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(hit (Q,) bool, t (Q,) metres)``: how far behind the observed surface each point of
        ``q (Q, 3)`` lies along its ray (< 0: in front; NaN where the ray hits nothing)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        hit, front, _ = self.lookup(q)
        return hit, np.linalg.norm(q - self.viewpoint, axis=1) - front

    def unknown(self, q, margin_m: float = FREE_MARGIN_M) -> np.ndarray:
        """(Q,) bool: points behind the observed surface by more than ``margin_m`` (neither free
        space nor the observed surface)."""
        hit, t = self.depth_behind(q)
        return hit & (np.nan_to_num(t, nan=-1.0) > margin_m)

    def nearest_back(self, q) -> np.ndarray:
        """(Q,) indices into ``back_points`` (the observed points mirrored about the centre
        plane, where they stay hidden and above the table) of the nearest to ``q (Q, 3)``;
        -1 when there are none."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        if self._back_tree is None:
            return np.full(q.shape[0], -1, dtype=np.int64)
        return np.asarray(self._back_tree.query(q)[1], dtype=np.int64)

    def free(self, q, margin_m: float = FREE_MARGIN_M) -> np.ndarray:
        """(Q,) bool: points known to be empty: beside the silhouette, or more than
        ``margin_m`` in front of the observed surface along their ray."""
        hit, t = self.depth_behind(q)
        return ~hit | (np.nan_to_num(t, nan=0.0) < -margin_m)

    def hidden_depth(self, q, margin_m: float = FREE_MARGIN_M) -> np.ndarray:
        """(Q,) metres >= 0: the plausible depth inside the object of points in unknown space,
        ``min(t, thickness - t)`` for ``t`` behind the observed surface (0 in free space, on
        the observed surface and beyond the plausible back)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        hit, front, thick = self.lookup(q)
        t = np.linalg.norm(q - self.viewpoint, axis=1) - front
        inside = hit & (np.nan_to_num(t, nan=-1.0) > margin_m)
        return np.where(inside, np.clip(np.minimum(t, thick - t), 0.0, None), 0.0)


FRONT_TOLERANCE_M = 0.005
"""A slice point belongs to the front envelope when it lies at most this far behind the
nearest point of its lateral bin (``centre_depth``)."""


def _front_envelope(x: np.ndarray, y: np.ndarray, bin_m: float, tolerance_m: float) -> np.ndarray:
    """(n,) bool: the points of a slice (lateral ``x``, depth ``y``) at most ``tolerance_m``
    behind the nearest point of their lateral bin of width ``bin_m``."""
    if x.size == 0:
        return np.zeros(0, dtype=bool)
    b = np.floor((x - x.min()) / bin_m).astype(np.int64)
    nearest = np.full(int(b.max()) + 1, np.inf)
    np.minimum.at(nearest, b, y)
    return y <= nearest[b] + tolerance_m


def centre_depth(rays: ViewRays, pts: np.ndarray, m: np.ndarray) -> float:
    """The depth along ``m (3,)`` of the object's centre, from the observed ``pts (P, 3)``: the
    cloud is cut into horizontal slices (3 angular spacings high, along the image's vertical
    axis); a circle is fitted to each slice in the plane (lateral, depth) (algebraic
    least-squares fit): a solid of revolution about the vertical, a sphere or a box seen
    across an edge gives arcs centred on its axis. A slice that is no arc (less deep than a
    fifth of its half width, or a fitted radius much larger than its half width: a flat face)
    gives its deepest point instead (a thin slab). The median over the slices, weighted by their points.
    Only a slice's front envelope is fitted (per lateral bin the points within
    ``FRONT_TOLERANCE_M`` of the nearest): a camera looking down sees, beyond the near wall,
    the inside of the far wall of a cup or a ring, which is no part of the near arc.
    With a support plane (``m`` then horizontal) the slices are horizontal in the world, along
    the table normal: slices along the image's vertical of a camera looking down at the object
    are tilted, and a tilted slice of a round object is no circle in (lateral, depth) (an
    apple seen from 40-55 deg had its centre estimated 1.6-3.1 cm too deep)."""
    e2 = rays.e2
    if rays.plane is not None:
        up = _unit(rays.plane[:3])
        if abs(float(up @ m)) < 1e-6:
            e2 = up
    e1 = _unit(np.cross(e2, m))
    x, y, h = pts @ e1, pts @ m, pts @ e2
    step = max(rays.spacing, 1e-6) * float(np.median(rays.depth))      # metres between samples
    row = np.floor(h / (3.0 * step)).astype(np.int64)
    centres, weights = [], []
    for r in np.unique(row):
        sel = np.nonzero(row == r)[0]
        sel = sel[_front_envelope(x[sel], y[sel], 4.0 * step, FRONT_TOLERANCE_M)]
        if sel.size < 8:
            continue
        xs, ys = x[sel], y[sel]
        half = 0.5 * float(xs.max() - xs.min())
        A = np.stack([xs, ys, np.ones_like(xs)], 1)
        sol, *_ = np.linalg.lstsq(A, -(xs * xs + ys * ys), rcond=None)
        cx, cy = -0.5 * sol[0], -0.5 * sol[1]
        rad2 = cx * cx + cy * cy - sol[2]
        curved = float(ys.max() - ys.min()) > 0.2 * half            # no flat strip
        arc = curved and rad2 > 0 and np.sqrt(rad2) < 1.5 * half + 0.005 and cy > float(ys.min())
        centres.append(cy if arc else float(ys.max()))
        weights.append(float(sel.size))
    if not centres:
        return float(np.percentile(y, 90))
    order = np.argsort(centres)
    cum = np.cumsum(np.asarray(weights)[order])
    return float(np.asarray(centres)[order][np.searchsorted(cum, 0.5 * cum[-1])])
