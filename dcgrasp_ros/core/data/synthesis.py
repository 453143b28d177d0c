"""Optimisation-based grasp synthesis for the training corpus (issue 4; in the spirit of
DexGraspNet and Liu et al. 2021, "Synthesizing diverse and physically stable grasps").

For every sampled control (grasp type, hand direction ``d``, root distance ``r``, shape
``beta``) a candidate is initialised with :func:`placement.place_hand` (open hand pointing
along ``d``, palm towards the object, wrist at about ``r``), its fingers set to the type's
pre-shape, then a batch of candidates is optimised together with Adam over the translation,
a rotation increment of the global orientation and the anatomical joint angles (projected
onto the joint limits after every step) to minimise

    E = w_c E_contact + w_p E_pen + w_o E_obj_in_hand + w_f E_finger + w_s E_stability
        + w_a E_prior + w_d E_direction + w_r E_root

* ``E_contact``: for each contact group of the grasp type (finger pads, the index tip, the
  palm, the radial side of the index), the distance of the group's closest vertex to the
  surface (grid SDF), plus a weak pull of the type's "closing" vertices towards the surface.
* ``E_pen``: hand vertices deeper than ``pen_tolerance_m`` inside the object.
* ``E_obj_in_hand``: object points inside capsule proxies of the phalanges (thin parts
  between hand vertices).
* ``E_finger``: overlap of sphere proxies of different fingers (finger-finger collision).
* ``E_stability``: squared norm of the mean contact normal (a force-closure surrogate: for a
  wrap or a pinch the contact normals must cancel).
* ``E_prior``: distance of the anatomical angles from the type's mean pose (weaker for the
  contact fingers), coupled distal/middle flexion, abduction and twist kept small.
* ``E_direction = 1 - <d_hand, d>``, ``E_root = (r_wrist - r)^2``.
* ``E_table`` (only for an object standing on a support plane, corpus v3, issue 13): how far
  the hand vertices reach below the plane, plus how far the forearm capsule's axis ends (the
  wrist and ``forearm_length_m`` behind it, the refinement's forearm) come closer to it than
  ``forearm_radius_m``, ``sum max(-h, 0) + sum max(R - h_end, 0)`` (metres, like ``E_pen``).
  Directions pointing up out of the plane more than ``max_up_direction`` are mirrored down
  about it (a hand cannot come from under the table).

The stored conditions are the achieved ones (``hand_direction`` and ``root_distance`` of the
final pose). A grasp is kept only when it passes :class:`FilterThresholds`, measured on the
final pose with the full hand mesh: penetration (grid SDF and, as the evaluation does, the
``metrics`` module on the object cloud), contact of enough contact groups, joint limits,
stability (stable types) and the root-distance range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.common.constants import NUM_BETAS
from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d
from dcgrasp_ros.core.data.grasp_types import GRASP_TYPES, STABLE_TYPES
from dcgrasp_ros.core.data.proxies import HandProxies, capsule_distance
from dcgrasp_ros.core.metrics.wrench import wrench_quality, wrench_residual
from dcgrasp_ros.core.geometry import ObjectSDF
from dcgrasp_ros.core.geometry.plane import forearm_axis, hand_forearm_clearance
from dcgrasp_ros.core.hand.model import hand_direction
from dcgrasp_ros.core.hand.placement import place_hand
from dcgrasp_ros.core.hand.skin import SubsetSkin
from dcgrasp_ros.core.metrics import grasp as metrics

__all__ = ['GRASP_TYPES', 'STABLE_TYPES', 'QUALITY_KEYS', 'FilterThresholds', 'SynthesisConfig',
           'SynthesisResult', 'GraspSynthesizer']


@dataclass(frozen=True)
class FilterThresholds:
    """Acceptance thresholds (metres)."""
    max_penetration_m: float = 0.004        # metrics (cloud + object points in hand)
    max_grid_penetration_m: float = 0.003   # grid SDF, every hand vertex
    contact_m: float = 0.005                # a contact group touches within this distance
    max_joint_violation: float = 1e-6       # hand.joint_limit_violation, rad^2
    max_stability: float = 0.3              # squared norm of the mean contact normal
    root_distance_range_m: tuple = (0.02, 0.15)


@dataclass(frozen=True)
class SynthesisConfig:
    batch_size: int = 48
    iterations: int = 100
    lr_translation: float = 2.5e-3           # Adam step sizes: m, rad, rad
    lr_rotation: float = 1.5e-2
    lr_joints: float = 4e-2
    type_probs: tuple = (0.3, 0.2, 0.2, 0.1, 0.1, 0.1)
    root_distance_range_m: dict = field(default_factory=lambda: {
        'power_wrap': (0.04, 0.08), 'pinch': (0.05, 0.12), 'tripod': (0.05, 0.11),
        'lateral': (0.04, 0.09), 'poke': (0.06, 0.12), 'touch': (0.04, 0.09)})
    beta_uniform_prob: float = 0.2           # else N(0, I)
    beta_uniform_range: float = 3.0
    pen_tolerance_m: float = 0.0005
    num_collision_vertices: int = 120        # besides the profile vertices
    num_object_points: int = 64              # nearest ones, for the object-in-hand term
    near_points_every: int = 20              # iterations between refreshes of those points
    w_contact: float = 60.0
    w_close: float = 5.0
    w_pen: float = 600.0
    w_obj_in_hand: float = 100.0
    w_finger: float = 2000.0
    w_stability: float = 3.0                 # 0.5 -> 3: +13 % accepted on 8 objects
    w_prior: float = 0.05
    w_direction: float = 0.5
    w_root: float = 200.0
    thresholds: FilterThresholds = FilterThresholds()
    # corpus v2 (issue 14); the defaults keep v1's grasps and signature
    w_torque: float = 0.0                    # torque part of the net-wrench residual
    root_weight_power_wrap: float = 0.2      # E_root weight of power wraps (others 1)
    wrench_mu: float = 1.0                   # friction of the epsilon quality (filter)
    wrench_contact_m: float = 0.004          # hand vertices this close are contacts (filter)
    min_wrench_quality: float | None = None  # stable types need epsilon >= this (None: off)
    # corpus v3 (issues 13/14); the defaults keep the v1/v2 grasps and signatures
    close_whole_fingers: bool = False        # the closing pull acts on whole fingers, not pads
    w_table: float = 600.0                   # E_table, only for objects on a support plane
    forearm_length_m: float = 0.25           # the refinement's forearm capsule
    forearm_radius_m: float = 0.035
    max_up_direction: float = 0.17           # sin 10 deg: steeper upward directions mirrored
    max_below_table_m: float = 0.005         # filter: hand or forearm deeper below the plane

    def __post_init__(self):
        if not 1 <= int(self.batch_size) <= 4096:
            raise ValueError(f'batch_size: {self.batch_size} outside [1, 4096]')
        if not 1 <= int(self.iterations) <= 10000:
            raise ValueError(f'iterations: {self.iterations} outside [1, 10000]')
        if not 1 <= int(self.near_points_every) <= 10000:
            raise ValueError(f'near_points_every: {self.near_points_every} outside [1, 10000]')
        if len(self.type_probs) != len(GRASP_TYPES) or min(self.type_probs) < 0 \
                or sum(self.type_probs) <= 0:
            raise ValueError(f'type_probs: {self.type_probs} must be {len(GRASP_TYPES)} '
                             'non-negative weights with a positive sum')
        if not 0.0 <= self.beta_uniform_prob <= 1.0:
            raise ValueError(f'beta_uniform_prob: {self.beta_uniform_prob} outside [0, 1]')
        if not 0.0 < self.wrench_contact_m <= 0.02:
            raise ValueError(f'wrench_contact_m: {self.wrench_contact_m} outside (0, 0.02] m')
        if not 0.0 <= self.wrench_mu <= 10.0:
            raise ValueError(f'wrench_mu: {self.wrench_mu} outside [0, 10]')

    def signature_repr(self) -> str:
        """``repr`` without the v2 fields left at their defaults: what a v1 corpus' shard
        signature was computed from, so v1 builds keep their signature."""
        defaults = SynthesisConfig.__dataclass_fields__
        parts = [f'{f}={getattr(self, f)!r}' for f in defaults
                 if f not in V2_FIELDS or getattr(self, f) != defaults[f].default]
        return f'SynthesisConfig({", ".join(parts)})'


V2_FIELDS = ('w_torque', 'root_weight_power_wrap', 'wrench_mu', 'wrench_contact_m',
             'min_wrench_quality', 'close_whole_fingers', 'w_table', 'forearm_length_m',
             'forearm_radius_m', 'max_up_direction', 'max_below_table_m')
"""SynthesisConfig fields added for corpora v2 and v3 (left out of older signatures at their
defaults; the support plane's only act on objects that stand on one)."""


@dataclass
class SynthesisResult:
    """Accepted grasps of one :meth:`GraspSynthesizer.synthesize` call (N rows) plus the
    counts of attempts and acceptances per grasp type and rejection reasons."""
    beta: np.ndarray              # (N, 10)
    direction: np.ndarray         # (N, 3) achieved, unit
    root_distance: np.ndarray     # (N,) achieved, metres
    translation: np.ndarray       # (N, 3) metres
    pose: np.ndarray              # (N, 16, 3) axis-angle
    rot6d: np.ndarray             # (N, 16, 6)
    distance_profile: np.ndarray  # (N, k) metres
    grasp_type: np.ndarray        # (N,) int, index into GRASP_TYPES
    target_direction: np.ndarray  # (N, 3) the sampled control
    target_root_distance: np.ndarray  # (N,)
    quality: dict                 # name -> (N,) float32
    attempts: np.ndarray          # (T,) per grasp type
    accepted: np.ndarray          # (T,) per grasp type
    rejections: dict              # reason -> count (a candidate may fail several)

    def __len__(self) -> int:
        return int(self.grasp_type.shape[0])


QUALITY_KEYS = ('max_penetration_m', 'grid_penetration_m', 'contact_dist_m',
                'min_distance_m', 'stability', 'num_contacts', 'joint_violation',
                'vcon_pct', 'angle_error_deg', 'root_error_m', 'wrench_quality', 'torque',
                'num_contact_vertices', 'table_clearance_m')
"""Per-grasp quality values; wrench_quality, torque and num_contact_vertices came with v2,
table_clearance_m (lowest height of hand and forearm above the support plane; NaN without one)
with v3 (NaN when an older shard lacks them)."""




# ---------------------------------------------------------------------------------------
class GraspSynthesizer:
    """Batched grasp synthesis for one hand model (see the module docstring)."""

    def __init__(self, hand, config: SynthesisConfig = SynthesisConfig()):
        self.hand = hand
        self.config = config
        self.proxies = HandProxies(hand, config.num_collision_vertices,
                                   close_whole_fingers=config.close_whole_fingers)

    # -----------------------------------------------------------------------------------
    def sample_controls(self, count: int, generator: torch.Generator,
                        plane: Tensor | None = None) -> dict:
        """Grasp type, direction, root distance and shape for ``count`` candidates; with a
        support ``plane`` (4,), directions pointing up out of it more than
        ``max_up_direction`` are mirrored about it (the same random draws either way)."""
        cfg = self.config
        dt = self.hand.dtype
        probs = torch.tensor(cfg.type_probs, dtype=torch.float64)
        gtype = torch.multinomial(probs / probs.sum(), count, replacement=True,
                                  generator=generator)                   # (N,)
        d = torch.randn(count, 3, generator=generator, dtype=torch.float64)
        d = d / d.norm(dim=1, keepdim=True).clamp_min(1e-12)
        if plane is not None:
            n = plane[:3].to(torch.float64)
            up = d @ n                                                   # (N,)
            d = torch.where((up > cfg.max_up_direction)[:, None], d - 2.0 * up[:, None] * n, d)
        u = torch.rand(count, generator=generator, dtype=torch.float64)
        lo = torch.tensor([cfg.root_distance_range_m[t][0] for t in GRASP_TYPES],
                          dtype=torch.float64)[gtype]
        hi = torch.tensor([cfg.root_distance_range_m[t][1] for t in GRASP_TYPES],
                          dtype=torch.float64)[gtype]
        r = lo + (hi - lo) * u
        normal = torch.randn(count, NUM_BETAS, generator=generator, dtype=torch.float64)
        unif = (torch.rand(count, NUM_BETAS, generator=generator, dtype=torch.float64) * 2 - 1) \
            * cfg.beta_uniform_range
        pick = torch.rand(count, generator=generator, dtype=torch.float64) < cfg.beta_uniform_prob
        beta = torch.where(pick[:, None], unif, normal)
        return {'grasp_type': gtype, 'direction': d.to(dt), 'root_distance': r.to(dt),
                'beta': beta.to(dt)}

    # -----------------------------------------------------------------------------------
    def synthesize(self, points: np.ndarray, normals: np.ndarray, sdf_grid,
                   num_candidates: int, generator: torch.Generator,
                   plane: np.ndarray | None = None) -> SynthesisResult:
        """Optimise ``num_candidates`` sampled controls on one object; keep the good ones.
        ``plane`` (4,) ``[n, d]``: the object stands on the support plane ``n . x + d = 0``
        (unit ``n`` away from it): ``E_table`` and the below-table filter apply.

        ``points``/``normals`` ``(P, 3)``: the object cloud (object frame, metres);
        ``sdf_grid``: an object with ``values (nx, ny, nz)``, ``origin (3,)``, ``spacing``
        (e.g. ``training_objects.GridSDF``) or a ``geometry.ObjectSDF``.
        """
        if not isinstance(generator, torch.Generator):
            raise ValueError(f'generator: expected torch.Generator, got {type(generator).__name__}')
        if int(num_candidates) < 1:
            raise ValueError(f'num_candidates: {num_candidates} must be >= 1')
        sdf = sdf_grid if isinstance(sdf_grid, ObjectSDF) else ObjectSDF(
            torch.as_tensor(np.asarray(sdf_grid.values)), np.asarray(sdf_grid.origin),
            float(sdf_grid.spacing))
        pts = torch.as_tensor(np.asarray(points), dtype=self.hand.dtype)
        nrm = torch.as_tensor(np.asarray(normals), dtype=self.hand.dtype)
        ctx = metrics.ObjectContext(np.asarray(points, np.float64),
                                    np.asarray(normals, np.float64))
        if plane is not None:
            plane = torch.as_tensor(np.asarray(plane, np.float64), dtype=self.hand.dtype)
            if plane.shape != (4,) or not torch.isfinite(plane).all() \
                    or abs(float(plane[:3].norm()) - 1.0) > 1e-4:
                raise ValueError('plane: expected 4 finite numbers [n, d] with a unit normal n')
        parts = []
        T = len(GRASP_TYPES)
        attempts, accepted = np.zeros(T, np.int64), np.zeros(T, np.int64)
        rejections: dict[str, int] = {}
        remaining = int(num_candidates)
        while remaining > 0:
            B = min(self.config.batch_size, remaining)
            remaining -= B
            res = self._run_batch(sdf, pts, nrm, ctx, B, generator, plane)
            attempts += np.bincount(res['all_types'], minlength=T)
            accepted += np.bincount(res['grasp_type'], minlength=T)
            for k, v in res['rejections'].items():
                rejections[k] = rejections.get(k, 0) + v
            parts.append(res)
        cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]
               if k not in ('rejections', 'all_types', 'quality')}
        quality = {k: np.concatenate([p['quality'][k] for p in parts]).astype(np.float32)
                   for k in QUALITY_KEYS}
        return SynthesisResult(quality=quality, attempts=attempts, accepted=accepted,
                               rejections=rejections, **cat)

    # -----------------------------------------------------------------------------------
    def _start(self, ctrl: dict, pts: Tensor, nrm: Tensor, generator: torch.Generator):
        """Initial placement: open hand along d at about r, palm towards the object (the wrist
        stays where place_hand put it); the fingers at the type's pre-shape plus jitter.
        Returns translation (B, 3), global rotation (B, 3, 3), anatomical angles (B, 15, 3)."""
        p, B = self.proxies, ctrl['grasp_type'].shape[0]
        t0, pose0 = place_hand(self.hand, ctrl['direction'], ctrl['root_distance'], ctrl['beta'],
                               pts, nrm, finger_flex=0.1, generator=generator)
        R0 = axis_angle_to_matrix(pose0[:, 0])                           # (B, 3, 3)
        anat = p.type_pre[ctrl['grasp_type']].clone()                    # (B, 15, 3)
        jitter = torch.randn(B, 15, 3, generator=generator, dtype=self.hand.dtype) * 0.05
        return t0, R0, torch.maximum(torch.minimum(anat + jitter, p.lim_hi), p.lim_lo)

    def _run_batch(self, sdf, pts, nrm, ctx, B, generator, plane=None) -> dict:
        cfg, p = self.config, self.proxies
        ctrl = self.sample_controls(B, generator, plane)
        ctrl['plane'] = plane
        masks = p.type_masks(ctrl['grasp_type'])
        masks['root_w'] = torch.where(ctrl['grasp_type'] == 0, cfg.root_weight_power_wrap,
                                      1.0).to(self.hand.dtype)
        ctrl['centre'] = pts.mean(0)                                    # torque origin (3,)
        ctrl['rho'] = float((pts - ctrl['centre']).norm(dim=1).max().clamp_min(0.01))
        t0, R0, anat = self._start(ctrl, pts, nrm, generator)
        skin = SubsetSkin(self.hand, ctrl['beta'], p.ids)
        size = torch.exp(0.045 * ctrl['beta'][:, :1]) * torch.exp(0.05 * ctrl['beta'][:, 4:5])
        seg_r = p.segment_radius[None] * size                            # (B, 15) metres
        K = min(cfg.num_object_points, pts.shape[0])
        t = t0.clone().requires_grad_(True)
        omega = torch.zeros(B, 3, dtype=self.hand.dtype, requires_grad=True)
        anat = anat.requires_grad_(True)
        opt = torch.optim.Adam([{'params': [t], 'lr': cfg.lr_translation},
                                {'params': [omega], 'lr': cfg.lr_rotation},
                                {'params': [anat], 'lr': cfg.lr_joints}])
        n_it = cfg.iterations
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda i: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * i / n_it)))
        for it in range(n_it):
            R = R0 @ axis_angle_to_matrix(omega)
            if it % cfg.near_points_every == 0:  # object points nearest to the capsules
                obj_pts = self._near_points(pts, skin, t, R, anat, K, seg_r)   # (B, K, 3)
            total, _ = self._energy(sdf, obj_pts, skin, seg_r, t, R, anat, ctrl, masks,
                                    it / max(n_it - 1, 1))
            opt.zero_grad(set_to_none=True)
            total.sum().backward()
            opt.step()
            sched.step()
            with torch.no_grad():
                anat.copy_(torch.maximum(torch.minimum(anat, p.lim_hi), p.lim_lo))
        with torch.no_grad():
            R = R0 @ axis_angle_to_matrix(omega)
            _, e = self._energy(sdf, obj_pts, skin, seg_r, t, R, anat, ctrl, masks, 1.0)
            pose = torch.cat([matrix_to_axis_angle(R)[:, None], p.local_pose(anat)], 1)  # (B, 16, 3)
            return self._filter(sdf, pts, nrm, ctx, ctrl, t.detach(), pose, masks, e)

    def _posed(self, skin: SubsetSkin, t: Tensor, R: Tensor, anat: Tensor) -> tuple[Tensor, Tensor]:
        """Subset vertices (B, M, 3) and joints (B, 16, 3) for translation, global rotation
        (B, 3, 3) and anatomical angles (B, 15, 3)."""
        rot = torch.cat([R[:, None], axis_angle_to_matrix(self.proxies.local_pose(anat))], 1)  # (B, 16, 3, 3)
        verts, _, joints = skin.from_rotations(t, rot, normals=False, all_joints=True)
        return verts, joints

    @torch.no_grad()
    def _near_points(self, pts: Tensor, skin: SubsetSkin, t: Tensor, R: Tensor, anat: Tensor,
                     K: int, seg_r: Tensor) -> Tensor:
        """The ``K`` object points closest to each hand's phalanx/palm capsules (B, K, 3)."""
        verts, joints = self._posed(skin, t, R, anat)
        starts, ends = self.proxies.capsules(joints, verts, seg_r)
        d = capsule_distance(pts[None], starts, ends).amin(1)           # (B, P)
        idx = d.topk(K, dim=1, largest=False).indices                    # (B, K)
        return pts[idx]

    # -----------------------------------------------------------------------------------
    def _energy(self, sdf: ObjectSDF, obj_pts: Tensor, skin: SubsetSkin, seg_r: Tensor,
                t: Tensor, R: Tensor, anat: Tensor, ctrl: dict, masks: dict, phase: float):
        """Total energy (B,) and its terms (see the module docstring) at optimisation ``phase``."""
        cfg = self.config
        verts, joints = self._posed(skin, t, R, anat)                    # (B, M, 3), (B, 16, 3)
        sd = sdf(verts)                                                  # (B, M) metres
        e, gdist, sd_g = self._contact_terms(sd, masks)
        e['pen'] = ((-sd - cfg.pen_tolerance_m).clamp_min(0.0)).sum(1)
        e.update(self._collision_terms(obj_pts, joints, verts, seg_r))
        e['stability'], e['torque'] = self._stability(sdf, verts, gdist, sd_g, masks, ctrl)
        e['prior'] = self._prior(anat, ctrl['grasp_type'])
        d_hand = verts[:, self.proxies.dir_local[0]] - verts[:, self.proxies.dir_local[1]]
        d_hand = d_hand / d_hand.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        e['direction'] = 1.0 - (d_hand * ctrl['direction']).sum(-1)
        r_now = sdf(joints[:, 0])                                        # (B,) m
        e['root'] = (r_now - ctrl['root_distance']) ** 2 * masks['root_w']
        e['table'] = self._table(verts, joints, ctrl['plane'])
        ramp = 0.3 + 0.7 * phase                                         # penetration ramps up
        total = (cfg.w_contact * e['contact'] + cfg.w_close * e['close']
                 + cfg.w_pen * ramp * e['pen'] + cfg.w_obj_in_hand * ramp * e['obj_in_hand']
                 + cfg.w_finger * e['finger'] + cfg.w_stability * e['stability']
                 + cfg.w_torque * e['torque']
                 + cfg.w_prior * e['prior'] + cfg.w_direction * e['direction']
                 + cfg.w_root * e['root'] + cfg.w_table * ramp * e['table'])
        return total, e

    def _table(self, verts: Tensor, joints: Tensor, plane: Tensor | None) -> Tensor:
        """E_table (B,) metres: hand vertices below ``plane`` and the forearm capsule's axis
        ends closer to it than its radius (zero without a plane)."""
        if plane is None:
            return verts.new_zeros(verts.shape[0])
        cfg = self.config
        n, d = plane[:3], plane[3]
        hand = (-(verts @ n + d)).clamp_min(0.0).sum(1)
        root = joints[:, 0]
        ends = torch.stack([root, root - cfg.forearm_length_m * forearm_axis(joints)], 1)
        arm = (cfg.forearm_radius_m - (ends @ n + d)).clamp_min(0.0).sum(1)
        return hand + arm

    def _contact_terms(self, sd: Tensor, masks: dict):
        """E_contact (soft-min distance of each required group) and the closing pull; also the
        group distances (B, G) and the padded per-vertex ones (B, G, n_max)."""
        p = self.proxies
        sd_g = sd[:, p.group_sel].abs()                                  # (B, G, n_max)
        gdist = -0.002 * torch.logsumexp(sd_g.masked_fill(~p.group_valid, float('inf'))
                                         / -0.002, dim=-1)               # (B, G) soft min
        close = (sd[:, p.prof_local].clamp_min(0.0) * masks['close']).sum(1) \
            / masks['close'].sum(1).clamp_min(1.0)
        return {'contact': (gdist * masks['group']).sum(1), 'close': close}, gdist, sd_g

    def _collision_terms(self, obj_pts: Tensor, joints: Tensor, verts: Tensor, seg_r: Tensor) -> dict:
        """E_obj_in_hand (object points inside the capsules) and E_finger (overlap of the mid and
        end spheres of different fingers' segments)."""
        p = self.proxies
        starts, ends = p.capsules(joints, verts, seg_r)                  # (B, C, 3) each
        dist = capsule_distance(obj_pts, starts, ends)                   # (B, C, P)
        obj_in_hand = (seg_r[:, :, None] - 0.002 - dist).clamp_min(0.0).sum((1, 2))
        nf = p.num_finger_segments
        ab = (ends - starts)[:, :nf]
        centres = torch.cat([starts[:, :nf] + 0.5 * ab, ends[:, :nf]], 1)  # (B, 30, 3)
        rad = torch.cat([seg_r[:, :nf], seg_r[:, :nf]], 1)               # (B, 30)
        cd = torch.cdist(centres, centres)                               # (B, 30, 30)
        overlap = (rad[:, :, None] + rad[:, None] - cd - 0.001).clamp_min(0.0) * p.pair_mask
        return {'obj_in_hand': obj_in_hand, 'finger': (overlap ** 2).sum((1, 2))}

    def _stability(self, sdf: ObjectSDF, verts: Tensor, gdist: Tensor, sd_g: Tensor, masks: dict,
                   ctrl: dict) -> tuple[Tensor, Tensor]:
        """E_stability (squared norm of the mean surface normal at the groups in contact) and
        E_torque (squared mean torque of those unit normals about the object centre over the
        object radius), both (B,) and zero for the non-holding types."""
        p = self.proxies
        w_g = torch.exp(-(gdist / 0.005) ** 2) * masks['group']          # (B, G)
        arg = sd_g.detach().masked_fill(~p.group_valid, float('inf')).argmin(-1)  # (B, G)
        chosen = p.group_sel[p.group_arange[None], arg]                  # (B, G)
        pts_c = torch.gather(verts, 1, chosen[..., None].expand(-1, -1, 3))  # (B, G, 3)
        nrm_c = sdf.normal(pts_c)                                        # (B, G, 3)
        force, torque = wrench_residual(pts_c, nrm_c, w_g, ctrl['centre'], ctrl['rho'])
        return force * masks['stable'], torque * masks['stable']

    def _prior(self, anat: Tensor, grasp_type: Tensor) -> Tensor:
        """E_prior: weighted distance from the type's mean pose, plus coupled distal/middle
        flexion of the four fingers (B,)."""
        p = self.proxies
        prior = (p.type_prior_w[grasp_type] * (anat - p.type_mean[grasp_type]) ** 2).sum((1, 2))
        return prior + 2.0 * ((anat[:, p.dip_idx, 0] - 0.7 * anat[:, p.pip_idx, 0]) ** 2).sum(1)

    # -----------------------------------------------------------------------------------
    def _filter(self, sdf, pts, nrm, ctx, ctrl, t, pose, masks, e) -> dict:
        """Measure the final poses with the full hand mesh and keep those that pass."""
        hand = self.hand
        t = t.to(torch.float32).to(hand.dtype)
        pose = pose.to(torch.float32).to(hand.dtype)
        beta = ctrl['beta'].to(torch.float32).to(hand.dtype)
        out = hand(t, pose, beta)
        verts = out.vertices                                             # (B, S, 3)
        q, reasons = self._grid_checks(sdf, verts, out.joints, pts, pose, ctrl, masks, e)
        ok = torch.ones(t.shape[0], dtype=torch.bool)
        for v in reasons.values():
            ok &= ~v
        reasons['metrics_penetration_or_contact'] = self._metrics_checks(verts, ctx, ok, q)
        ok &= ~reasons['metrics_penetration_or_contact']
        keep = torch.nonzero(ok).flatten()
        prof = geometry.distance_profile(verts[keep], hand.profile_vertex_ids, pts, nrm) \
            if len(keep) else torch.zeros(0, hand.num_profile_vertices, dtype=hand.dtype)
        rot6d = matrix_to_rot6d(axis_angle_to_matrix(pose[keep]))
        d_ach = q.pop('direction')

        def np32(x):
            return x.detach().to(torch.float32).numpy()
        return {
            'beta': np32(beta[keep]), 'direction': np32(d_ach[keep]),
            'root_distance': np32(q['root_distance'][keep]), 'translation': np32(t[keep]),
            'pose': np32(pose[keep]), 'rot6d': np32(rot6d), 'distance_profile': np32(prof),
            'grasp_type': ctrl['grasp_type'][keep].numpy().astype(np.int64),
            'target_direction': np32(ctrl['direction'][keep]),
            'target_root_distance': np32(ctrl['root_distance'][keep]),
            'quality': {k: np32(q[k][keep]) for k in QUALITY_KEYS},
            'all_types': ctrl['grasp_type'].numpy().astype(np.int64),
            'rejections': {k: int(v.sum()) for k, v in reasons.items()},
        }

    def _grid_checks(self, sdf, verts, joints, pts, pose, ctrl, masks, e) -> tuple[dict, dict]:
        """Grid-SDF penetration, contact groups, joint limits, stability and the achieved root
        distance: the quality values (B,) and the rejection masks (B,) bool."""
        th, hand, p = self.config.thresholds, self.hand, self.proxies
        B, root = verts.shape[0], joints[:, 0]
        sd = sdf(verts)                                                  # (B, S)
        grid_pen = (-sd).clamp_min(0.0).amax(1)
        gd = torch.stack([sd[:, torch.as_tensor(p.groups_full[g])].abs().amin(1)
                          for g in p.group_names], 1)                    # (B, G)
        n_contact = ((gd <= th.contact_m) & (masks['group'] > 0)).sum(1)
        need = p.type_min_contacts[ctrl['grasp_type']]
        # contact distance: the need-th smallest group distance of the type's groups
        masked = torch.where(masks['group'] > 0, gd, torch.full_like(gd, float('inf')))
        contact_dist = masked.sort(1).values[torch.arange(B), (need - 1).clamp_min(0)]
        jv = hand.joint_limit_violation(pose)
        r_ach = geometry.root_distance(root, pts)
        d_ach = hand_direction(verts, hand)
        stab = e['stability']
        eps, n_cv = self._wrench_check(sdf, verts, ctrl)
        if ctrl['plane'] is None:
            clearance = torch.full((B,), float('nan'), dtype=hand.dtype)
        else:
            clearance = hand_forearm_clearance(
                verts, root, forearm_axis(joints), ctrl['plane'],
                self.config.forearm_length_m, self.config.forearm_radius_m)
        reasons = {
            'grid_penetration': grid_pen > th.max_grid_penetration_m,
            'no_contact': n_contact < need,
            'joint_limits': jv > th.max_joint_violation,
            'unstable': (masks['stable'] > 0) & (stab > th.max_stability),
            'root_distance': (r_ach < th.root_distance_range_m[0]) | (r_ach > th.root_distance_range_m[1]),
        }
        if ctrl['plane'] is not None:
            reasons['below_table'] = clearance < -self.config.max_below_table_m
        if self.config.min_wrench_quality is not None:
            reasons['weak_wrench'] = (masks['stable'] > 0) & (eps < self.config.min_wrench_quality)
        ang = torch.rad2deg(torch.acos((d_ach * ctrl['direction']).sum(-1).clamp(-1, 1)))
        q = {'grid_penetration_m': grid_pen, 'contact_dist_m': contact_dist, 'stability': stab,
             'num_contacts': n_contact.to(hand.dtype), 'joint_violation': jv, 'angle_error_deg': ang,
             'root_error_m': (r_ach - ctrl['root_distance']).abs(), 'root_distance': r_ach,
             'direction': d_ach, 'wrench_quality': eps, 'torque': e['torque'],
             'num_contact_vertices': n_cv.to(hand.dtype), 'table_clearance_m': clearance}
        return q, reasons

    def _wrench_check(self, sdf, verts: Tensor, ctrl: dict) -> tuple[Tensor, Tensor]:
        """Epsilon quality (B,) of the final hands (``wrench.wrench_quality``): the vertices of
        the optimisation subset within ``wrench_contact_m`` of the surface (not deeper than the
        grid-penetration limit) push on their closest surface points; and their count (B,)."""
        cfg = self.config
        v = verts[:, self.proxies.ids]                                   # (B, M, 3)
        sd = sdf(v)                                                      # (B, M)
        n = sdf.normal(v)                                                # (B, M, 3)
        mask = (sd <= cfg.wrench_contact_m) & (sd >= -cfg.thresholds.max_grid_penetration_m)
        foot = v - sd[..., None] * n                                     # on the surface
        eps = wrench_quality(foot, n, mask, ctrl['centre'], ctrl['rho'], mu=cfg.wrench_mu)
        return eps, mask.sum(1)

    def _metrics_checks(self, verts: Tensor, ctx, ok: Tensor, q: dict) -> Tensor:
        """The evaluation's measurements (cloud signed distance, object points in the hand) on
        the candidates still ``ok``: fills q's max_penetration_m, min_distance_m, vcon_pct (NaN
        elsewhere) and returns the failure mask (B,)."""
        th, dt, B = self.config.thresholds, self.hand.dtype, verts.shape[0]
        for k in ('max_penetration_m', 'min_distance_m', 'vcon_pct'):
            q[k] = torch.full((B,), float('nan'), dtype=dt)
        fail = torch.zeros(B, dtype=torch.bool)
        cand = torch.nonzero(ok).flatten()
        if not len(cand):
            return fail
        ms = metrics.evaluate_grasps(verts[cand].numpy(), self.hand.faces.numpy(), ctx,
                                     config=metrics.MetricsConfig(compute_volume=False))
        for i, m in zip(cand.tolist(), ms):
            q['max_penetration_m'][i] = m.max_pen_mm / 1000.0
            q['min_distance_m'][i] = m.min_distance_mm / 1000.0
            q['vcon_pct'][i] = m.vcon_pct
            if m.max_pen_mm / 1000.0 > th.max_penetration_m or m.min_distance_mm / 1000.0 >= th.contact_m:
                fail[i] = True
        return fail
