"""Refining a retargeted robot hand against the object with the distance-aware energy.

The DCGrasp refinement (paper Sec. 3.3) moves the human hand so that its Distance Profile
matches the generated one without penetrating the object. :class:`RobotRefiner` does the same
for a robot hand, over its joint values ``q`` and its base pose, with the energy

    E = w_ge      sum_i w_i (d(r_i) - D_i)^2 / sum_i w_i       (profile, w_i = exp(-delta D_i^2))
      + w_col     sum_s max(c - d_K(s), 0)^2                    (collision of the link surfaces)
      + w_contact sum_f (min_{s in pad f} d_K(s) - c)^2         (fingertip pads within NEAR_M)
      + w_tip     sum_f ||t_f - h_f||^2                         (fingertips near the human ones)
      + w_prior   ||q - q_ret||^2                               (the retargeted finger shape)

subject to the joint limits (every iterate is clamped into them), where

* ``D_i`` is the human grasp's Distance Profile: the signed distance of human profile vertex
  ``i`` to the object (at least ``c``), and ``r_i`` its robot point: fixed once, after
  retargeting, as the robot surface sample nearest to the human vertex among the samples on
  the robot links of the vertex's hand segment (``RobotHandSpec.segments``; the segment is the
  joint that moves the vertex most, by the skinning weights); vertices of a segment the robot
  does not have (Allegro's pinky) are left out, and only the :data:`PROFILE_ROWS` of the
  largest weights are kept;
* ``d(x) = <n, x - o>`` is the paper's signed distance to the nearest object point ``o`` with
  normal ``n``; ``d_K`` its robust variant for collisions, the largest of the point-to-plane
  distances to the ``sign_neighbours`` nearest object points (inside only when all agree, as
  ``refinement.energy.robust_signed_distance``), looked up only within :data:`NEAR_M`;
* ``c = clearance_m``: a margin for the cloud's sampling (the true surface lies between the
  cloud's points);
* ``s`` are the surface samples of the robot's collision meshes (``robot.surface``); a
  fingertip's pad is the samples of the link carrying it within :data:`FINGERTIP_PAD_RADIUS_M`
  of the fingertip frame; ``t_f`` are the robot fingertips and ``h_f`` the human fingertips.
  The contact term is what makes the robot touch with its fingertip pads: human grasps touch
  with the finger pads, rarely with the very tips the retargeting matches.

The energy is minimised by the batched Levenberg-Marquardt solver of ``robot.solver`` (analytic
Jacobians); the neighbours (a scipy k-d tree, screened by an occupancy grid) are looked up
again on every ``nn_refresh``-th linearisation and reused in between.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.config import setting, validate
from dcgrasp_ros.core.geometry import neighbour_plane_distance
from dcgrasp_ros.core.robot.retarget import Retargeter
from dcgrasp_ros.core.robot.solver import (LinkPoints, Normal, normal_equations, normal_rows,
                                           point_jacobian, point_rows, posed_points, prior_rows,
                                           solve, sparse_normal_equations, sparse_point_jacobian)
from dcgrasp_ros.core.robot.spec import SEGMENT_NAMES
from dcgrasp_ros.core.robot.surface import RobotSurface

__all__ = ['RobotRefineConfig', 'RobotRefiner', 'ObjectCloud', 'profile_correspondence',
           'fingertip_pads', 'FINGERTIP_PAD_RADIUS_M', 'NEAR_M', 'PROFILE_ROWS']

PROFILE_ROWS = 48
"""Profile vertices per grasp the energy keeps: those of the largest weights ``w_i`` (the others
weigh less than ``exp(-delta D^2)`` of the 48th, e.g. < 0.01 for D > 3 cm)."""
NEAR_M = 0.025
"""Surface look-ups stop at this distance: a sample farther from every object point is outside
(not in collision), and a fingertip pad this near the object is pulled onto it (contact)."""
FINGERTIP_PAD_RADIUS_M = 0.02
"""A fingertip's pad: the surface samples of the link carrying the fingertip within this
distance of the fingertip frame."""


@dataclass(frozen=True)
class RobotRefineConfig:
    """Weights and solver settings of :class:`RobotRefiner` (module docstring)."""
    iterations: int = setting(12, low=0, high=500, description='Levenberg-Marquardt iterations (at most).')
    w_ge: float = setting(4.0, low=0.0, high=1e6, description='Weight of the Distance-Profile term.')
    w_col: float = setting(50.0, low=0.0, high=1e6, description='Weight of the collision term.')
    w_tip: float = setting(0.3, low=0.0, high=1e6, description='Weight of the fingertip term.')
    w_prior: float = setting(1e-4, low=0.0, high=1e6, description='Weight of the joint prior.')
    delta: float = setting(5000.0, low=0.0, high=1e6, unit='1/m^2',
                           description='Profile weighting exp(-delta D^2) (the paper: 5000).')
    clearance_m: float = setting(0.001, low=0.0, high=0.01, unit='m', description="""
        The collision term keeps the link surfaces this far outside the object's cloud (a
        margin for the cloud's sampling); contacts aim at it too.""")
    w_contact: float = setting(6.0, low=0.0, high=1e6, description="""
        Weight of the fingertip contact term (each fingertip pad within near reach of the
        object pulled onto it).""")
    sign_neighbours: int = setting(4, low=1, high=16,
                                   description='Object neighbours that must agree on "inside".')
    nn_refresh: int = setting(3, low=1, high=100, description="""
        Neighbours are looked up again on every nn_refresh-th linearisation (reused between).""")

    def __post_init__(self):
        validate(self)


class ObjectCloud:
    """An oriented object cloud ``points / normals (P, 3)`` with a k-d tree for look-ups and
    an occupancy grid that screens out queries farther than ``near_m`` from every point
    (cells of ``near_m / 2``, dilated by two cells: every point within ``near_m`` of the
    cloud lies in a marked cell)."""

    def __init__(self, points: Tensor, normals: Tensor, near_m: float = NEAR_M):
        from scipy.spatial import cKDTree
        self.points, self.normals = points, normals
        self.tree = cKDTree(points.detach().double().cpu().numpy())
        self.near_m = float(near_m)
        self.cell = self.near_m / 2
        self.origin = points.detach().min(0).values - 3 * self.cell             # (3,) m
        cells = ((points.detach() - self.origin) / self.cell).floor().long()    # (P, 3)
        shape = tuple(int(v) + 4 for v in cells.max(0).values)
        occ = torch.zeros(shape, dtype=torch.float32)
        occ[cells[:, 0], cells[:, 1], cells[:, 2]] = 1.0
        grown = torch.nn.functional.max_pool3d(occ[None, None], 5, stride=1, padding=2)
        self.occupied = grown[0, 0] > 0                                         # (nx, ny, nz)

    def near(self, flat: Tensor) -> Tensor:
        """``flat (n, 3)`` -> ``(n,)`` bool: may lie within ``near_m`` of the cloud."""
        idx = ((flat - self.origin) / self.cell).floor().long()                 # (n, 3)
        size = torch.tensor(self.occupied.shape)
        inside = ((idx >= 0) & (idx < size)).all(1)
        idx = torch.minimum(idx.clamp_min(0), size - 1)
        return inside & self.occupied[idx[:, 0], idx[:, 1], idx[:, 2]]

    def neighbours(self, query: Tensor, k: int, within_m: float = np.inf) -> Tensor:
        """``query (B, Q, 3)`` -> ``(B, Q, k)`` indices of the nearest object points; with
        ``within_m``, a neighbour farther than that is ``P`` (no point), and (for ``within_m <=
        near_m``) queries the occupancy grid rules out are not looked up at all."""
        B, Q = query.shape[:2]
        flat = query.detach().reshape(-1, 3)
        P = self.points.shape[0]
        if np.isfinite(within_m):
            out = torch.full((B * Q, k), P, dtype=torch.long)
            screen = self.near(flat) if within_m <= self.near_m else torch.ones(len(flat), dtype=torch.bool)
            sel = torch.nonzero(screen)[:, 0]
            if sel.numel():
                _, idx = self.tree.query(flat[sel].double().cpu().numpy(), k=k,
                                         distance_upper_bound=within_m)
                out[sel] = torch.from_numpy(np.asarray(idx, np.int64).reshape(-1, k))
            return out.reshape(B, Q, k).to(query.device)
        _, idx = self.tree.query(flat.double().cpu().numpy(), k=k)
        return torch.from_numpy(np.asarray(idx, np.int64).reshape(B, Q, k)).to(query.device)

    def signed(self, query: Tensor, k: int, within_m: float = np.inf,
               idx: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Robust signed distance ``(B, Q)`` (max over the ``k`` nearest points' planes), the
        normal of the plane that gave it ``(B, Q, 3)`` (its gradient w.r.t. the query) and the
        neighbours ``(B, Q, k)`` used (``idx``: given ones, e.g. of an earlier look-up). With
        ``within_m``, neighbours farther than that are left out, and a query with none gets
        ``within_m`` (outside; a point deeper than ``within_m`` inside is not seen)."""
        idx = self.neighbours(query, k, within_m) if idx is None else idx       # (B, Q, k)
        P = self.points.shape[0]
        missing = idx >= P
        safe = idx.clamp_max(P - 1)
        sd = neighbour_plane_distance(query, self.points, self.normals, safe)   # (B, Q, k)
        if np.isfinite(within_m):
            sd = sd.masked_fill(missing, -np.inf)
        best, arg = sd.max(-1)                                                  # (B, Q)
        normal = self.normals[safe.gather(-1, arg[..., None])[..., 0]]          # (B, Q, 3)
        if np.isfinite(within_m):
            best = torch.where(missing.all(-1), torch.full_like(best, within_m), best)
        return best.clamp_max(within_m), normal, idx


class _Lookups:
    """Neighbour look-ups of one solve, refreshed on every ``refresh``-th linearisation and
    reused in between (the distances are always recomputed from the posed points)."""

    def __init__(self, obj: ObjectCloud, refresh: int):
        self.obj, self.refresh, self.calls, self.cache = obj, max(1, refresh), 0, {}

    def tick(self) -> None:
        self.calls += 1

    def _fresh(self, key: str) -> bool:
        return (self.calls - 1) % self.refresh == 0 or key not in self.cache

    def neighbours(self, key: str, query: Tensor, k: int, within_m: float) -> Tensor:
        if self._fresh(key):
            self.cache[key] = self.obj.neighbours(query, k, within_m)
        return self.cache[key]

    def signed(self, key: str, query: Tensor, k: int, within_m: float):
        sd, n, idx = self.obj.signed(query, k, within_m, None if self._fresh(key) else self.cache[key])
        self.cache[key] = idx
        return sd, n


def fingertip_pads(rt: Retargeter, surface: RobotSurface) -> list[Tensor]:
    """Sample indices of every fingertip's pad (:data:`FINGERTIP_PAD_RADIUS_M`): the samples of
    the link carrying the fingertip (its own link, or its parent when it has no geometry)
    within that distance of the fingertip frame at rest."""
    fk, model = rt.fk, rt.model
    poses = fk(rt.q_rest[None])
    samples, _ = surface.posed_samples(poses)
    pads = []
    for name in rt.tip_links:
        link = fk.link_index(name)
        joint = next(j for j in model.joints if j.child == name)
        carrier = [link] if bool((surface.samples.links == link).any()) \
            else [fk.link_index(joint.parent)]
        ids = surface.link_samples(carrier)
        near = (samples[0, ids] - poses[0, link, :3, 3]).norm(dim=-1) < FINGERTIP_PAD_RADIUS_M
        pads.append(ids[near] if bool(near.any()) else ids)
    return pads


def profile_correspondence(surface: RobotSurface, spec_segments, vertex_segment: np.ndarray,
                           human_vertices: Tensor, poses: Tensor) -> Tensor:
    """Robot sample index per human profile vertex (-1: its segment has no robot links).

    ``vertex_segment (k,)``: each profile vertex's segment (index into ``SEGMENT_NAMES``);
    ``human_vertices (B, k, 3)`` and the retargeted link ``poses (B, L, 4, 4)``, cloud frame.
    -> ``(B, k)`` long."""
    fk = surface.fk
    samples, _ = surface.posed_samples(poses)                                   # (B, Q, 3)
    out = torch.full(human_vertices.shape[:2], -1, dtype=torch.long)
    links = {name: [fk.link_index(n) for n in names] for name, names in spec_segments}
    for s, name in enumerate(SEGMENT_NAMES):
        cols = np.nonzero(vertex_segment == s)[0]
        if name not in links or cols.size == 0:
            continue
        ids = surface.link_samples(links[name])                                 # (n,)
        if ids.numel() == 0:
            continue
        d = torch.cdist(human_vertices[:, cols], samples[:, ids])               # (B, c, n)
        out[:, torch.as_tensor(cols)] = ids[d.argmin(-1)]
    return out


@dataclass(frozen=True)
class _Targets:
    """One batch's fixed targets: profile rows (sample ids ``(B, k)``, distances, weights),
    human fingertips ``(B, F, 3)``, the retargeted joints ``(B, J)``."""
    profile_ids: Tensor
    profile_d: Tensor
    profile_w: Tensor
    tips: Tensor
    q_ret: Tensor


class RobotRefiner:
    """Refinement of one robot hand's grasps against an object (module docstring)."""

    def __init__(self, retargeter: Retargeter, surface: RobotSurface,
                 config: RobotRefineConfig | None = None):
        self.rt, self.surface = retargeter, surface
        self.config = RobotRefineConfig() if config is None else config
        fk = retargeter.fk
        self.tips = LinkPoints(torch.tensor([fk.link_index(n) for n in retargeter.tip_links]),
                               torch.zeros(len(retargeter.tip_links), 3, dtype=fk.origins.dtype))
        self.pads = fingertip_pads(retargeter, surface)
        width = max(len(p) for p in self.pads)
        self.pad_ids = torch.stack([torch.cat([p, p[:1].expand(width - len(p))])
                                    for p in self.pads])                          # (F, m)

    def targets(self, q_ret: Tensor, base: Tensor, human_vertices: Tensor, human_profile: Tensor,
                vertex_segment: np.ndarray, human_tips: Tensor) -> _Targets:
        """Fix the correspondences and targets of a batch (module docstring)."""
        poses = self.rt.fk(q_ret, base)
        ids = profile_correspondence(self.surface, self.rt.spec.segments, vertex_segment,
                                     human_vertices, poses)                      # (B, k)
        d = human_profile.clamp_min(self.config.clearance_m)                      # (B, k) m
        w = torch.exp(-self.config.delta * d ** 2) * (ids >= 0)
        keep = w.topk(min(PROFILE_ROWS, w.shape[1]), dim=1).indices                # (B, n)
        ids, d, w = ids.gather(1, keep), d.gather(1, keep), w.gather(1, keep)
        w = w / w.sum(1, keepdim=True).clamp_min(1e-9)
        return _Targets(ids.clamp_min(0), d, w, human_tips, q_ret)

    def _surface_distances(self, poses: Tensor, look: '_Lookups') -> tuple[Tensor, Tensor, Tensor]:
        """Posed samples ``(B, Q, 3)``, their robust signed distances ``(B, Q)`` (``NEAR_M``
        for samples with no object point that near) and normals ``(B, Q, 3)``; distances are
        computed only for the samples that have object points within ``NEAR_M``."""
        k = self.config.sign_neighbours
        s, _ = self.surface.posed_samples(poses)                                  # (B, Q, 3)
        idx = look.neighbours('surface', s, k, NEAR_M)                            # (B, Q, k)
        b, i = torch.nonzero((idx < look.obj.points.shape[0]).any(-1), as_tuple=True)
        sd_near, n_near, _ = look.obj.signed(s[b, i][None], k, NEAR_M, idx[b, i][None])
        sd = torch.full(s.shape[:2], NEAR_M, dtype=s.dtype)
        n = torch.zeros_like(s)
        sd[b, i], n[b, i] = sd_near[0], n_near[0]
        return s, sd, n

    def _collision(self, poses: Tensor, s: Tensor, sd: Tensor, n: Tensor) -> Normal:
        """The collision term's normal equations: rows only for the penetrating samples."""
        cfg = self.config
        depth = cfg.clearance_m - sd                                              # (B, Q)
        b, i = torch.nonzero(depth > 0, as_tuple=True)
        J = sparse_point_jacobian(self.rt.fk, poses, b, self.surface.samples.links[i], s[b, i],
                                  True)                                           # (n, 3, D)
        w = cfg.w_col ** 0.5
        return sparse_normal_equations(b, -w * depth[b, i],
                                       w * torch.einsum('nc,ncd->nd', n[b, i], J), s.shape[0])

    def _contact(self, poses: Tensor, s: Tensor, sd: Tensor, n: Tensor) -> Normal:
        """The fingertip contact term: per fingertip, the pad sample nearest the object (when
        within ``NEAR_M``) pulled to ``clearance_m``."""
        cfg = self.config
        pad_sd = sd[:, self.pad_ids]                                              # (B, F, m)
        best, arg = pad_sd.min(-1)                                                # (B, F)
        b, f = torch.nonzero(best < NEAR_M, as_tuple=True)
        i = self.pad_ids[f, arg[b, f]]                                            # (n,) samples
        J = sparse_point_jacobian(self.rt.fk, poses, b, self.surface.samples.links[i], s[b, i],
                                  True)                                           # (n, 3, D)
        w = cfg.w_contact ** 0.5
        return sparse_normal_equations(b, w * (best[b, f] - cfg.clearance_m),
                                       w * torch.einsum('nc,ncd->nd', n[b, i], J), s.shape[0])

    def _profile(self, poses: Tensor, q: Tensor, look: '_Lookups', tg: _Targets) -> Normal:
        """The Distance-Profile term (k = 1: the paper's signed distance)."""
        cfg, fk, samples = self.config, self.rt.fk, self.surface.samples
        rows = torch.arange(q.shape[0])[:, None]
        links, local = samples.links[tg.profile_ids], samples.local[tg.profile_ids]  # (B, k)
        T = poses[rows, links]                                                    # (B, k, 4, 4)
        p = (T[..., :3, :3] @ local[..., None])[..., 0] + T[..., :3, 3]            # (B, k, 3)
        Jp = point_jacobian(fk, poses, LinkPoints(links, local), p, True)         # (B, k, 3, D)
        d, n = look.signed('profile', p, 1, np.inf)                               # (B, k)
        return normal_equations(*normal_rows(d - tg.profile_d, n, Jp, cfg.w_ge * tg.profile_w))

    def _linearise(self, obj: ObjectCloud, tg: _Targets):
        cfg, fk = self.config, self.rt.fk
        dims = fk.num_joints + 6
        look = _Lookups(obj, cfg.nn_refresh)

        def linearise(q, base):
            look.tick()
            poses = fk(q, base)
            t, _ = posed_points(poses, self.tips)
            eq = self._profile(poses, q, look, tg) + normal_equations(*point_rows(
                t, point_jacobian(fk, poses, self.tips, t, True), tg.tips,
                torch.full(t.shape[:2], cfg.w_tip, dtype=t.dtype)))
            eq = eq + normal_equations(*prior_rows(q, tg.q_ret, cfg.w_prior, dims))
            surface = self._surface_distances(poses, look)
            return eq + self._collision(poses, *surface) + self._contact(poses, *surface)
        return linearise

    def refine(self, q: Tensor, base: Tensor, obj: ObjectCloud, targets: _Targets,
               iterations: int | None = None):
        """Solve from the retargeted ``q (B, J)``, ``base (B, 4, 4)`` -> ``SolveResult``."""
        its = self.config.iterations if iterations is None else iterations
        return solve(self.rt.fk, q, base, self._linearise(obj, targets), its)

    def fingertip_distances(self, poses: Tensor, obj: ObjectCloud) -> Tensor:
        """``(B, F)``: the smallest robust signed distance of each fingertip's pad to the
        object (negative: it penetrates), metres."""
        s, _ = self.surface.posed_samples(poses)
        sd = obj.signed(s, self.config.sign_neighbours, NEAR_M)[0]                # (B, Q)
        return torch.stack([sd[:, ids].amin(1) for ids in self.pads], 1)
