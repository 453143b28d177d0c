"""The grasp energy L_opt of the refinement (DCGrasp paper Sec. 3.3, Eq. 9-14) and the
penetration measures built on the same robust signed distance.

    L_opt = w_ge L_ge + w_root L_root + w_reg L_reg + w_col L_col + w_limit L_limit      (Eq. 9)

* ``L_ge`` (Eq. 10-11), the distance-aware grasp energy::

      w_i  = exp(-delta * D_hat_i^2)                     (delta = 5000 per m^2)
      L_ge = sum_i w_i (D_opt_i - D_hat_i)^2 / (sum_i w_i + 1e-9)

  with ``D_opt`` recomputed at every step from the posed hand: the signed distance
  ``<n_nn, v - p_nn>`` of the k profile vertices to their nearest object point
  (``geometry.plane_distance``, the formula of ``geometry.signed_distance``).
* ``L_root = (r_opt - r_hat)^2``, ``r`` = distance from the root joint (joint 0, wrist) to the
  nearest object point (``geometry.root_distance``).
* ``L_reg = sum_{j=1..15} ||theta_opt^j - theta_hat^j||^2`` over the LOCAL joint rotations
  (the global orientation ``pose[:, 0]`` is free).
* ``L_col`` (Eq. 13-14), both directions, penalising only the excess over ``tau_col``::

      hand -> object: d_h = <N_obj[nn(h)], h - O[nn(h)]>    for the profile + collision vertices
      object -> hand: d_o = <N_hand[nn(o)], o - H[nn(o)]>   for the object points near the hand
      L_col = sum max(-d_h - tau, 0)^2 + sum max(-d_o - tau, 0)^2

  Robust sign (thin walls, rims, creases): with a sparse cloud, the single nearest object
  point of a vertex just outside a thin wall or a rim is often a sample of the *other* side,
  whose normal makes the vertex look deep inside; likewise the nearest of the sparse hand
  vertices at a crease between fingers has a normal that is only approximate. So each
  collision distance is the largest of the point-to-plane distances to the ``sign_neighbours``
  nearest object points (object side) / the 3 nearest loop hand vertices (hand side): a point
  counts as inside only when all of its nearest neighbours agree. (For K = 1 this is the
  paper's plain nearest-point distance; the profile ``D_opt`` always uses K = 1, the
  definition the target profiles were generated with.) The object -> hand term only uses the
  object points that are among the K nearest of some loop vertex within
  ``object_hand_radius_m`` (the others cannot be inside the hand); their nearest hand
  vertices are searched among the candidate's own loop vertices (a false "nearest" vertex,
  e.g. on the far side of a finger, was the main source of false collisions).
* ``L_limit = hand.joint_limit_violation(pose)`` (sum of squared excess over the anatomical
  limits), because a refined grasp that breaks a finger is not a grasp.
* ``L_table`` (only with a support plane ``[n, d]``, issue 13): the squared depths below the
  plane of the loop's hand vertices, ``sum max(-(n . v + d), 0)^2``, plus those of the forearm
  capsule (radius ``forearm_radius_m``) at the wrist and at its far end ``forearm_length_m``
  behind it along the forearm axis (wrist -> middle knuckle: the global rotation of the rest
  axis), ``max(R - (n . p + d), 0)^2``; weight ``w_table``.

* ``L_hidden`` (only with a viewpoint, issue 13; ``geometry.visibility.ViewRays``): a single
  view tells that the space between the sensor and the observed surface is empty and nothing
  about what lies behind it. A loop vertex more than ``hidden_margin_m`` behind the observed
  surface along its view ray (``t``) is in unknown space: the observed-surface distance there
  is meaningless (the nearest observed point is on the front, its normal faces the sensor: a
  finger on the hidden back looked ``t`` deep inside, and the collision pushed the whole hand
  towards the camera, issue 13's "refinement moves the hand 2-3 cm away"). For those vertices
  the distance is ``sd_vis = -min(t, T - t)`` with ``T`` the plausible thickness along the ray
  (the object mirrored about its centre plane, at least 1 cm): inside between the front and
  the plausible back, outside beyond it. It replaces their collision distance (``L_hidden =
  sum max(-sd_vis - tau, 0)^2``, weight ``w_hidden``) and their profile distance ``D_opt``,
  and the wrist's distance is the smallest of the observed one, the one to the plausible back
  surface (``ViewRays.back_points``) and, in unknown space, ``|sd_vis|`` (its nearest observed
  point is on the front: the root term pulled hidden-side hands through the object);
  everywhere else the observed-surface distance is kept.
* ``L_contact`` (weight ``w_contact``, issue 14): the contact attraction, the weighted mean of
  ``max(D_opt - D_hat, 0)^2`` over the profile vertices the target puts in contact
  (``D_hat < contact_target_m``, weights ``w_i``): a gap there costs more than an equal
  penetration within ``tau_col``, so that removing penetration does not pull the contacts
  away from the surface (what made the refined grasps hold worse than the candidates).
* ``L_dir`` (weight ``w_dir``, issue 14; only when the requested direction is given): keeps
  the hand direction on the request, ``2 (1 - <R u, d_req>)`` (about the squared angle, rad^2),
  ``R`` the global rotation and ``u`` the unit direction of the candidate's hand with zero
  pose (dorsal wrist -> dorsal knuckle, ``hand.model.hand_direction``; both vertices sit on
  the palm, so the finger joints barely move it). The paper's energy has no direction term;
  the diffusion prior alone kept the direction 4-5 deg off on the training-like objects.

Only the k profile vertices and a fixed farthest-point subset of ``num_collision_vertices``
further hand vertices (:func:`collision_vertex_ids`) are skinned (``hand.skin.SubsetSkin``).
Correspondences are refreshed on request (every ``nn_refresh`` steps in the loop); in between,
the distances are recomputed differentiably from the posed hand against the fixed neighbours
(the paper's signed distance on the local tangent plane).
"""
from __future__ import annotations

import weakref

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.constants import NUM_BETAS
from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix
from dcgrasp_ros.core.geometry import farthest_point_indices, neighbour_plane_distance, plane_distance
from dcgrasp_ros.core.hand.model import hand_direction
from dcgrasp_ros.core.hand.skin import SubsetSkin
from dcgrasp_ros.core.refinement.neighbours import NearestNeighbours

__all__ = ['LOSS_NAMES', 'GraspEnergy', 'collision_vertex_ids', 'robust_signed_distance',
           'penetration_depth', 'max_penetration', 'vertex_depths']

LOSS_NAMES = ('ge', 'root', 'reg', 'col', 'limit', 'table', 'hidden', 'contact', 'dir', 'total')
"""Keys of the energy's terms (each a ``(B,)`` tensor, unweighted terms + weighted total)."""

_NO_HIT_M = 1e3
"""Front depth given to rays that miss the observed object (no vertex on them is ever behind
it)."""
_COLLISION_IDS_CACHE: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()


def collision_vertex_ids(hand, num: int) -> Tensor:
    """Fixed subset of ``num`` hand vertices for collisions: farthest-point sampling on the
    zero-shape rest mesh among the vertices that are not profile vertices (those are always
    used), from the one farthest from their centroid. Deterministic; cached per hand model.
    Returns sorted LongTensor (num',) on the hand device.
    """
    key = int(num)
    per_hand = _COLLISION_IDS_CACHE.setdefault(hand, {})
    if key in per_hand:
        return per_hand[key]
    device = hand.faces.device
    with torch.no_grad():
        rest = hand.rest_vertices(torch.zeros(1, NUM_BETAS, dtype=hand.dtype, device=device))[0]
    rest = rest.detach().cpu().double().numpy()               # (S, 3) metres
    mask = np.ones(rest.shape[0], dtype=bool)
    mask[hand.profile_vertex_ids.cpu().numpy()] = False
    cand = np.nonzero(mask)[0]
    pts = rest[cand]
    start = int(np.argmax(((pts - pts.mean(0)) ** 2).sum(1))) if cand.size else None
    chosen = cand[farthest_point_indices(pts, min(key, cand.size), start=start)]
    ids = torch.as_tensor(np.sort(chosen), dtype=torch.long, device=device)
    per_hand[key] = ids
    return ids


def _robust_plane_distance(query: Tensor, points: Tensor, normals: Tensor, idx: Tensor) -> Tensor:
    """Largest point-to-plane distance ``max_j <n_j, q - p_j>`` over the neighbours ``idx``
    (B, Q, K) -> (B, Q) metres: inside only when all K agree."""
    sd = neighbour_plane_distance(query, points, normals, idx)
    return sd[..., 0] if sd.shape[-1] == 1 else sd.amax(-1)


def robust_signed_distance(query: Tensor, points: Tensor, normals: Tensor, k: int = 4,
                           neighbours: NearestNeighbours | None = None) -> Tensor:
    """Signed distance of ``query (B, Q, 3)`` to the oriented cloud ``points / normals (P, 3)``
    with the sign decided by the ``k`` nearest points: ``max_j <n_j, q - p_j>`` (inside only
    when all k agree; ``k = 1`` is ``geometry.signed_distance``). -> (B, Q) metres, no grad.
    ``neighbours``: a prepared look-up of ``points`` (else one is built)."""
    with torch.no_grad():
        nn = neighbours if neighbours is not None else NearestNeighbours(points)
        idx = nn.to_object(query, k)                                     # (B, Q, k)
        sd = _robust_plane_distance(query, points, normals, idx)
        return torch.nan_to_num(sd, nan=0.0, posinf=0.0, neginf=0.0)


def penetration_depth(vertices: Tensor, points: Tensor, normals: Tensor,
                      neighbours: NearestNeighbours | None = None, k: int = 1) -> Tensor:
    """Deepest hand vertex inside the object: ``max(0, max_v -sd(v))`` with the normal-signed
    distance to the nearest object point (``k = 1``, ``geometry.signed_distance``) or its robust
    k-neighbour variant (:func:`robust_signed_distance`).

    vertices (B, S, 3), points (P, 3), normals (P, 3) -> (B,) metres.
    """
    sd = robust_signed_distance(vertices, points, normals, k, neighbours)
    return (-sd).clamp_min(0.0).amax(dim=1)


def max_penetration(verts: Tensor, points: Tensor, normals: Tensor, nn: NearestNeighbours,
                    k: int, view=None, margin_m: float = 0.004) -> Tensor:
    """:func:`penetration_depth` restricted to the vertices inside the object's bounding box
    (the others cannot be inside): (B, S, 3) -> (B,). With ``view`` (a
    ``geometry.visibility.ViewRays`` in the same frame), vertices more than ``margin_m``
    behind the observed surface count with their plausible depth ``min(t, T - t)`` instead
    (``ViewRays.hidden_depth``; they may lie outside the observed bounding box)."""
    out = torch.zeros(verts.shape[0], dtype=verts.dtype, device=verts.device)
    unknown = None
    if view is not None:
        flat = verts.detach().reshape(-1, 3).cpu().double().numpy()
        unknown = torch.as_tensor(view.unknown(flat, margin_m).reshape(verts.shape[:2]),
                                  device=verts.device)
        depth = torch.as_tensor(view.hidden_depth(flat, margin_m).reshape(verts.shape[:2]),
                                dtype=verts.dtype, device=verts.device)
        out = torch.where(unknown, depth, torch.zeros_like(depth)).amax(1)
    return torch.maximum(out, vertex_depths(verts, points, normals, nn, k, unknown).amax(1))


def vertex_depths(verts: Tensor, points: Tensor, normals: Tensor, nn: NearestNeighbours, k: int,
                  skip: Tensor | None = None) -> Tensor:
    """Depth inside the object (robust sign, :func:`robust_signed_distance`) of every vertex
    ``verts (B, S, 3)`` inside the bounding box of ``points`` and not in ``skip (B, S)``
    (0 elsewhere): -> (B, S) metres, no grad."""
    inside = _in_box(verts, points)                                      # (B, S)
    if skip is not None:
        inside &= ~skip
    depth = torch.zeros(verts.shape[:2], dtype=verts.dtype, device=verts.device)
    if not bool(inside.any()):
        return depth
    b, s = torch.nonzero(inside, as_tuple=True)
    sd = robust_signed_distance(verts[b, s][None], points, normals, k, nn)[0]   # (n,)
    depth[b, s] = (-sd).clamp_min(0.0)
    return depth


def _in_box(verts: Tensor, points: Tensor) -> Tensor:
    """(B, S) bool: vertices inside the bounding box of ``points``."""
    lo = points.min(0).values
    hi = points.max(0).values
    return ((verts >= lo) & (verts <= hi)).all(-1)


def rest_direction(hand, shape: Tensor) -> Tensor:
    """(B, 3) unit hand direction (``hand.model.hand_direction``) of the hands ``shape
    (B, 10)`` with zero pose: rotated by the global orientation, the direction of a posed hand
    up to the small finger-joint effect on its two palm vertices."""
    with torch.no_grad():
        return hand_direction(hand.rest_vertices(shape), hand)


class GraspEnergy:
    """Evaluates the per-candidate terms of L_opt on the subset hand (the loop's objective).

    Correspondences (the ``sign_neighbours`` nearest object points of every loop vertex, the
    nearest loop vertex of every object point near the hand, the root's nearest object point)
    are recomputed by :meth:`refresh`; every call recomputes the distances from the posed hand
    against them (differentiable).

    hand: a ``HandModel``; shape (B, 10); target_profile (B, k) m; target_root (B,) m;
    pose_hat (B, 16, 3) the candidates (for L_reg); points / normals (P', 3) the loop's object
    cloud; config a ``RefinementConfig``; query_ids (k + M,) loop vertices, profile ids first;
    plane (4,) tensor or None: the support plane in the cloud's frame (``L_table``);
    view: a ``geometry.visibility.ViewRays`` of the observed cloud in the same frame, or None
    (``L_hidden``).
    """

    def __init__(self, hand, shape, target_profile, target_root, pose_hat, points, normals,
                 config, query_ids, plane: Tensor | None = None, view=None,
                 target_direction: Tensor | None = None):
        self.hand = hand
        self.target = target_profile                              # (B, k) metres
        self.target_root = target_root                            # (B,) metres
        self.pose_hat_local = pose_hat[:, 1:]                     # (B, 15, 3) rad
        self.points = points                                      # (P', 3)
        self.normals = normals                                    # (P', 3)
        self.cfg = config
        self.k = target_profile.shape[1]
        self.skin = SubsetSkin(hand, shape, query_ids)           # profile ids first
        self.shape = shape
        self.ids = query_ids
        self.nn = NearestNeighbours(points)
        self.K = max(1, min(config.sign_neighbours, points.shape[0]))
        w = torch.exp(-config.delta * target_profile ** 2)        # (B, k)
        self.w = w / (w.sum(1, keepdim=True) + 1e-9)              # normalised weights
        wc = w * (target_profile < config.contact_target_m).to(w.dtype)
        self.w_contact = wc / (wc.sum(1, keepdim=True) + 1e-9)    # (B, k) intended contacts
        self.view = view
        self._ray = self._root_ray = None                         # (front, thickness) (B, Q)
        self._idx_h = self._flat_o = self._b_o = self._pts_o = self._idx_r = None
        self._obj_active = False
        self.plane = plane                                        # (4,) or None
        self.target_direction = target_direction                  # (B, 3) unit or None
        self.rest_direction = (None if target_direction is None or config.w_dir <= 0
                               else rest_direction(hand, shape))  # (B, 3) unit, zero pose

    @property
    def collision_neighbours(self) -> Tensor:
        """(B, Q) the object point chosen (robust sign) for each loop vertex at the last
        refresh."""
        return self._idx_h[:, self.k:]

    def repeated(self, n: int, rows: Tensor) -> 'GraspEnergy':
        """A copy of this energy for the candidates ``rows`` repeated ``n`` times (trials)."""
        e = GraspEnergy.__new__(GraspEnergy)
        e.__dict__.update(self.__dict__)
        e.target = self.target[rows].repeat(n, 1)
        e.target_root = self.target_root[rows].repeat(n)
        e.pose_hat_local = self.pose_hat_local[rows].repeat(n, 1, 1)
        e.w = self.w[rows].repeat(n, 1)
        e.w_contact = self.w_contact[rows].repeat(n, 1)
        e._ray = e._root_ray = None
        e.shape = self.shape[rows].repeat(n, 1)
        if self.target_direction is not None:
            e.target_direction = self.target_direction[rows].repeat(n, 1)
        if self.rest_direction is not None:
            e.rest_direction = self.rest_direction[rows].repeat(n, 1)
        e.skin = self.skin.repeated(n, rows)
        e._idx_h = e._idx_r = None
        return e

    def refresh(self, verts: Tensor, vnorm: Tensor) -> None:
        """New correspondences for the loop vertices ``verts, vnorm (B, Q, 3)``: for each
        vertex the nearest object point (profile) and, of its K nearest, the one with the
        largest point-to-plane distance (collision; the robust sign); for each object point
        near the hand its nearest loop vertex."""
        with torch.no_grad():
            idx_h, dist_h = self.nn.to_object(verts, self.K, with_distance=True)    # (B, Q, K)
            if idx_h.shape[2] > 1:
                sd = neighbour_plane_distance(verts, self.points, self.normals, idx_h)  # (B, Q, K)
                col = idx_h.gather(2, sd.argmax(2, keepdim=True))[..., 0]           # (B, Q)
            else:
                col = idx_h[..., 0]
            self._idx_h = torch.cat([idx_h[:, :self.k, 0], col], 1)                 # (B, k+Q)
            # object -> hand pairs: the object points among the K nearest of some loop vertex
            # within object_hand_radius_m (from the hand -> object neighbour lists: no second
            # search)
            near = dist_h <= self.cfg.object_hand_radius_m                          # (B, Q, K)
            self._obj_active = bool(near.any())
            if self._obj_active:
                self._refresh_object_side(verts, vnorm, idx_h, near)
            if self.view is not None:
                self._ray = self._rays(verts)

    def _rays(self, verts: Tensor) -> tuple[Tensor, Tensor]:
        """(front, thickness) (B, Q) each: the observed surface's depth and the plausible
        thickness along the view ray of the points ``verts (B, Q, 3)`` (a ray that misses the
        object: front ``_NO_HIT_M``, thickness 0)."""
        hit, front, thick = self.view.lookup(verts.detach().reshape(-1, 3).cpu().double().numpy())
        as_t = lambda a: torch.as_tensor(a.reshape(verts.shape[:2]), dtype=verts.dtype,  # noqa: E731
                                         device=verts.device)
        self._vp = torch.as_tensor(self.view.viewpoint, dtype=verts.dtype, device=verts.device)
        return as_t(np.where(hit, front, _NO_HIT_M)), as_t(np.where(hit, thick, 0.0))

    def _refresh_object_side(self, verts: Tensor, vnorm: Tensor, idx_h: Tensor,
                             near: Tensor) -> None:
        """For the object points ``idx_h[near]`` (unique per candidate), the loop vertex that
        decides their object -> hand distance."""
        P, Q = self.points.shape[0], verts.shape[1]
        b, q, j = torch.nonzero(near, as_tuple=True)                        # (n0,)
        key = b * P + idx_h[b, q, j]                                        # (b, p) pair
        uniq = torch.unique(key)                                            # (n,)
        ob_b = uniq // P
        o = self.points[uniq % P]                                           # (n, 3)
        # their 3 nearest loop vertices (of the own candidate) and, the robust sign again, of
        # those the one with the largest point-to-plane distance decides
        nearest = self.nn.nearest_vertices(verts, ob_b, o, 3)                # (n, kk)
        hv = verts[ob_b[:, None], nearest]                                  # (n, kk, 3)
        hn = vnorm[ob_b[:, None], nearest]
        so = plane_distance(o[:, None], hv, hn)                             # (n, kk)
        qsel = nearest.gather(1, so.argmax(1, keepdim=True))[:, 0]          # (n,)
        self._pts_o = o
        self._flat_o = ob_b * Q + qsel                                      # (n,)
        self._b_o = ob_b

    def __call__(self, translation, pose, refresh: bool = True, terms: bool = True):
        """Per-candidate terms (B,) each (``terms=False``: only the weighted total (B,), not
        sanitised). ``refresh``: recompute the correspondences first (else the previous ones
        are reused; distances are always recomputed)."""
        cfg = self.cfg
        verts, vnorm, root = self.skin(translation, pose)         # (B, Q, 3) x2, (B, 3)
        if refresh or self._idx_h is None:
            self.refresh(verts, vnorm)
        l_ge, l_col, l_hidden, l_contact = self._contact_terms(verts, vnorm)
        # root distance: wrist to its nearest object point (looked up at every refresh)
        if refresh or self._idx_r is None:
            self._idx_r = self.nn.root(root)                       # (B,)
            if self.view is not None:
                self._root_ray = self._rays(root[:, None])         # (B, 1) each
                self._idx_rb = self.view.nearest_back(root.detach().cpu().double().numpy())
        diff = root - self.points[self._idx_r]                     # (B, 3)
        r_opt = torch.sqrt((diff * diff).sum(-1) + 1e-12)          # (B,) metres, safe at 0
        if self.view is not None:                                  # the wrist near the back
            r_opt = self._hidden_root(root, r_opt)
        l_root = (r_opt - self.target_root) ** 2
        dp = pose[:, 1:] - self.pose_hat_local
        l_reg = (dp * dp).sum((1, 2))                              # (B,) rad^2
        l_limit = self.hand.joint_limit_violation(pose)           # (B,) rad^2
        total = (cfg.w_ge * l_ge + cfg.w_root * l_root + cfg.w_reg * l_reg
                 + cfg.w_col * l_col + cfg.w_limit * l_limit + cfg.w_hidden * l_hidden
                 + cfg.w_contact * l_contact)
        if self.rest_direction is not None:
            d = (axis_angle_to_matrix(pose[:, 0]) @ self.rest_direction[..., None])[..., 0]
            l_dir = 2.0 * (1.0 - (d * self.target_direction).sum(-1))     # (B,) ~ angle^2
            total = total + cfg.w_dir * l_dir
        else:
            l_dir = torch.zeros_like(l_root)
        if self.plane is not None:
            l_table = self._table_term(verts, root, pose)
            total = total + cfg.w_table * l_table
        else:
            l_table = torch.zeros_like(l_root)
        if not terms:
            return total                                           # (B,) the loop's objective
        out = {'ge': l_ge, 'root': l_root, 'reg': l_reg, 'col': l_col, 'limit': l_limit,
               'table': l_table, 'hidden': l_hidden, 'contact': l_contact, 'dir': l_dir, 'total': total}
        return {n: torch.nan_to_num(v, nan=1e6, posinf=1e6, neginf=1e6) for n, v in out.items()}

    def _table_term(self, verts: Tensor, root: Tensor, pose: Tensor) -> Tensor:
        """L_table (B,) m^2: loop vertices and forearm capsule below the support plane."""
        n, d = self.plane[:3], self.plane[3]
        axis = self.forearm_axis(pose)                                # (B, 3) posed
        hand = (-(verts @ n + d)).clamp_min(0.0) ** 2                # (B, Q)
        r = self.cfg.forearm_radius_m
        ends = torch.stack([root, root - self.cfg.forearm_length_m * axis], 1)  # (B, 2, 3)
        arm = (r - (ends @ n + d)).clamp_min(0.0) ** 2                # (B, 2)
        return hand.sum(1) + arm.sum(1)

    def forearm_axis(self, pose: Tensor, rows: Tensor | None = None) -> Tensor:
        """(B, 3) unit forearm axis of the posed candidates (``rows`` of them: ``pose`` holds
        only those): the rest wrist -> middle knuckle direction under the global rotation."""
        j = self.skin.j_rest if rows is None else self.skin.j_rest[rows]
        rest = j[:, 4] - j[:, 0]                                      # (B, 3) rest forearm axis
        rest = rest / rest.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return (axis_angle_to_matrix(pose[:, 0]) @ rest[..., None])[..., 0]

    def _hidden_root(self, root: Tensor, r_opt: Tensor) -> Tensor:
        """The wrist's distance (B,) to the plausible object: the nearest of the observed and
        the plausible back points, or ``|sd_vis|`` for a wrist in unknown space."""
        unknown, sd_vis = self._hidden(root[:, None], self._root_ray)
        r_opt = torch.where(unknown[:, 0], torch.minimum(r_opt, sd_vis[:, 0].abs()), r_opt)
        if int(self._idx_rb.min()) < 0:
            return r_opt
        back = torch.as_tensor(self.view.back_points[self._idx_rb], dtype=root.dtype,
                               device=root.device)                 # (B, 3)
        d = root - back
        return torch.minimum(r_opt, torch.sqrt((d * d).sum(-1) + 1e-12))

    def _hidden(self, verts: Tensor, ray: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        """(unknown (B, Q) bool, sd_vis (B, Q) m) of points ``verts (B, Q, 3)`` with their
        refreshed ``ray``: in unknown space and their plausible signed distance ``-min(t, T -
        t)`` (see the module docstring; 0 elsewhere)."""
        front, thick = ray
        t = (verts - self._vp).norm(dim=-1) - front                    # (B, Q) behind the front
        unknown = t > self.cfg.hidden_margin_m                         # inf front: never
        sd_vis = -torch.minimum(t, thick - t)
        return unknown, torch.where(unknown, sd_vis, torch.zeros_like(sd_vis))

    def _contact_terms(self, verts: Tensor, vnorm: Tensor) -> tuple[Tensor, ...]:
        """L_ge, L_col, L_hidden, L_contact (B,) each from the posed loop vertices against the
        correspondences (and, with a view, the rays)."""
        tau, k = self.cfg.tau_col, self.k
        # hand -> object point-to-plane distances: profile (nearest), collision (robust)
        q = torch.cat([verts[:, :k], verts], 1)                    # (B, k+Q, 3)
        sd = plane_distance(q, self.points[self._idx_h], self.normals[self._idx_h])  # (B, k+Q) m
        d_opt, sd_col = sd[:, :k], sd[:, k:]                       # (B, k) D_opt, (B, Q)
        l_hidden = torch.zeros_like(d_opt[:, 0])
        if self._ray is not None:
            unknown, sd_vis = self._hidden(verts, self._ray)       # (B, Q) each
            d_opt = torch.where(unknown[:, :k], sd_vis[:, :k], d_opt)
            sd_col = torch.where(unknown, torch.zeros_like(sd_col), sd_col)
            l_hidden = ((-sd_vis - tau).clamp_min(0.0) ** 2).sum(1)
        l_ge = (self.w * (d_opt - self.target) ** 2).sum(1)        # (B,)
        l_contact = (self.w_contact * (d_opt - self.target).clamp_min(0.0) ** 2).sum(1)
        l_col = ((-sd_col - tau).clamp_min(0.0) ** 2).sum(1)
        # object -> hand: object points near the hand against their chosen hand vertex
        if self._obj_active:
            h_nn = verts.reshape(-1, 3)[self._flat_o]                 # (n, 3)
            hn_nn = vnorm.reshape(-1, 3)[self._flat_o]
            so = plane_distance(self._pts_o, h_nn, hn_nn)              # (n,) metres
            pen = (-so - tau).clamp_min(0.0) ** 2
            l_col = l_col.index_add(0, self._b_o, pen)
        return l_ge, l_col, l_hidden, l_contact
