"""Candidate sources (step 2 of :mod:`.grasp_pipeline`): N initial grasps and their target
Distance Profiles, in the object-centric frame.

* :class:`DiffusionCandidates` (``generator = "diffusion"``): the diffusion sampler (3-branch
  guidance, DDIM, optional Distance-Profile guidance) on the BPS of the cloud;
* :class:`PlacementCandidates` (``generator = "placement"``, no checkpoint): ``place_hand``
  candidates, and as target profile the placed hand's own profile pulled towards contact,
  ``D_hat = max(D_placed - placement_contact_offset_m, 0)``.

Both follow :class:`CandidateSource`; the pipeline refines whatever a source gives.

:func:`pooled_candidates` (``PipelineConfig.candidate_pool``, ``candidate_pool_table`` for
requests with a support plane; every request with the default ``candidate_pool_scope =
'all'``, only those with a support plane with ``'support_plane'``):
the source draws ``pool x N`` candidates and the N whose hand and forearm reach least below the
plane (when there is one), then least deep into the object, are refined. The model knows
nothing of the table, so many of its candidates put fingers through it, and the refinement
then had to lift the whole hand (single-view protocol, pool 2: Pen 5 mm 19.1 -> 13.7 %, r-Dist
21.1 -> 17.3 mm, F-Con 97.4 -> 98.1 %; BENCHMARKS.md region single-view); on complete clouds
the refined shallower half held better and penetrated less (issue 14: simulation 2.98 -> 1.54
cm with the corpus-v2 weights; BENCHMARKS.md, "Shipped weights v2"). An option, not the
default: ``candidate_pool_rank = 'wrench'`` ranks by the stability of the intended contacts
(BENCHMARKS.md, "Candidate pool on complete clouds").
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import torch
from torch import Tensor

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.common.progress import ProgressFn
from dcgrasp_ros.core.common.rotation import rot6d_to_matrix
from dcgrasp_ros.core.diffusion.guidance import DPGuidanceConfig, profile_consistency_energy
from dcgrasp_ros.core.diffusion.sampler import DiffusionSampler
from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.geometry.plane import table_patch
from dcgrasp_ros.core.hand.placement import place_hand
from dcgrasp_ros.core.hand.skin import SubsetSkin
from dcgrasp_ros.core.metrics.wrench import wrench_quality
from dcgrasp_ros.core.pipeline.config import POOL_RANKS, POOL_SCOPES, PipelineConfig
from dcgrasp_ros.core.pipeline.preprocess import Controls, ObjectCloud
from dcgrasp_ros.core.pipeline.scene import table_clearances
from dcgrasp_ros.core.refinement.energy import vertex_depths
from dcgrasp_ros.core.refinement.neighbours import NearestNeighbours

DP_POINTS = 512
"""Object points the Distance-Profile guidance energy measures against (an even stride)."""
DP_ENERGY_UNIT_M2 = 0.005 ** 2
"""The Distance-Profile guidance energy is expressed in units of (5 mm)^2."""


@dataclass(frozen=True)
class Candidates:
    """N initial grasps in the object-centric frame, in the hand's dtype."""

    translation: Tensor                 # (N, 3) metres
    pose: Tensor                        # (N, 16, 3) axis-angle radians, pose[:, 0] global
    target_profile: Tensor              # (N, k) metres >= 0, the refinement's target


class CandidateSource(Protocol):
    """Where the candidates of a request come from."""

    name: str
    """``GraspResult.generator``: 'diffusion' or 'placement'."""
    config: PipelineConfig
    """The pipeline's settings (the pipeline sets it again on ``update_config``)."""

    def candidates(self, cloud: ObjectCloud, controls: Controls, generator: torch.Generator,
                   progress: ProgressFn | None = None) -> Candidates:
        """N candidates for ``controls``; ``progress('sampling', fraction)`` as they come."""


def contact_target(hand, translation: Tensor, pose: Tensor, shape: Tensor, cloud: ObjectCloud,
                   offset_m: float) -> Tensor:
    """A grasp's own Distance Profile pulled towards contact by ``offset_m``, clamped at 0:
    ``(N, k)`` metres (the target when no model predicts one)."""
    with torch.no_grad():
        verts = hand(translation, pose, shape).vertices                # (N, S, 3)
        prof = geometry.distance_profile(verts, hand.profile_vertex_ids, cloud.points,
                                         cloud.normals)                 # (N, k)
    return (prof - offset_m).clamp_min(0.0)


class PlacementCandidates:
    """The refinement-only path: ``place_hand`` candidates and :func:`contact_target`."""

    name = 'placement'

    def __init__(self, hand, config: PipelineConfig):
        self.hand = hand
        self.config = config

    def candidates(self, cloud: ObjectCloud, controls: Controls, generator: torch.Generator,
                   progress: ProgressFn | None = None) -> Candidates:
        cfg, hand = self.config, self.hand
        trans, pose = place_hand(hand, controls.direction, controls.root_distance, controls.shape,
                                 cloud.points, cloud.normals,
                                 finger_flex=cfg.placement_finger_flex, generator=generator)
        target = contact_target(hand, trans, pose, controls.shape, cloud,
                                cfg.placement_contact_offset_m)
        return Candidates(translation=trans, pose=pose, target_profile=target)


class ProfileConsistencyEnergy:
    """The Distance-Profile guidance energy of predicted grasps (a ``DPGuidanceFn``).

    The hand posed from the predicted (gamma, theta) -- only its k profile vertices, skinned
    with ``SubsetSkin``, from the 6D rotations directly -- gives the profile it really has on
    the object (normal-signed distance to the nearest of at most ``DP_POINTS`` object points,
    brute force); ``guidance.profile_consistency_energy`` compares it with the predicted
    profile and adds the penetration depth of those vertices. A Baseline checkpoint (no
    profile) gets ``10 x`` the penetration only. In units of ``DP_ENERGY_UNIT_M2``: the
    guidance clips the gradient on the normalised x0 to norm 1, so a raw m^2 energy would
    move it by nothing at all.
    """

    def __init__(self, hand, shape: Tensor, cloud: ObjectCloud):
        stride = max(1, cloud.points.shape[0] // DP_POINTS)
        self.hand = hand
        self.points = cloud.points[::stride].contiguous()              # (P', 3)
        self.normals = cloud.normals[::stride].contiguous()            # (P', 3)
        self.skin = SubsetSkin(hand, shape, hand.profile_vertex_ids)

    def __call__(self, profile: Tensor | None, translation: Tensor, rot6d: Tensor) -> Tensor:
        dt = self.hand.dtype
        rot = rot6d_to_matrix(rot6d.to(dt))                            # (N, 16, 3, 3)
        verts, _, _ = self.skin.from_rotations(translation.to(dt), rot, normals=False)  # (N, k, 3)
        with torch.no_grad():
            nn = torch.cdist(verts, self.points[None].expand(verts.shape[0], -1, -1)
                             ).argmin(-1)                               # (N, k)
        measured = ((verts - self.points[nn]) * self.normals[nn]).sum(-1)  # (N, k) m
        pen = (-measured).clamp_min(0.0).sum(1)                        # (N,)
        if profile is None:
            e = 10.0 * pen
        else:
            e = profile_consistency_energy(profile.to(dt), measured, penetration=pen)
        return (e / DP_ENERGY_UNIT_M2).to(rot6d.dtype)


class DiffusionCandidates:
    """Diffusion candidates: BPS of the centred cloud with the checkpoint's basis; conditions
    the rest-pose vertices of the requested shape, the direction and the root distance;
    3-branch guidance and DDIM with the config's settings. Distance-Profile guidance
    (``dp_guidance``): on the DDIM steps whose timestep is in the last
    ``dp_guidance_fraction`` of the schedule (the late, low-noise ones, where the predicted
    pose is already a hand near the object), one gradient step of ``dp_guidance_scale`` on
    the predicted x0 of :class:`ProfileConsistencyEnergy`. The target profile is the
    predicted one (clamped at 0), or for a Baseline checkpoint :func:`contact_target`."""

    name = 'diffusion'

    def __init__(self, hand, sampler: DiffusionSampler, bps: BasisPointSet, config: PipelineConfig):
        self.hand = hand
        self.sampler = sampler
        self.bps = bps
        self.config = config
        self.table_codes = (sampler.bps_params or {}).get('table_patch')
        """``{'radius_m', 'spacing_m'}`` when the checkpoint was trained on table scenes
        (``TrainConfig.table_codes``): a request's support plane is then encoded with the cloud."""

    def encode(self, cloud: ObjectCloud) -> Tensor:
        """The BPS code (1, B) of the cloud as the checkpoint was trained (:func:`encode_cloud`)."""
        return encode_cloud(self.bps, cloud, self.table_codes).to(self.sampler.device)

    @classmethod
    def from_checkpoint(cls, path: Path, hand, device: torch.device,
                        config: PipelineConfig) -> 'DiffusionCandidates':
        """Load the sampler (checking its hand and profile size) and its BPS."""
        sampler = DiffusionSampler.from_checkpoint(str(path), device, expected_hand_id=hand.hand_id)
        if sampler.profile_size not in (0, hand.num_profile_vertices):
            raise ValueError(f'checkpoint {path} predicts a profile of {sampler.profile_size} '
                             f'values but the hand model has {hand.num_profile_vertices} '
                             f'profile vertices')
        if sampler.bps_basis is not None:
            bps = BasisPointSet.from_state_dict({'basis': sampler.bps_basis.detach().cpu()})
        else:
            p = sampler.bps_params
            bps = BasisPointSet(int(p.get('num_points', 4096)), float(p.get('radius', 0.15)),
                                int(p.get('seed', 0)))
        return cls(hand, sampler, bps, config)

    def dp_guidance(self, cloud: ObjectCloud, controls: Controls):
        """``(energy, DPGuidanceConfig)`` of Distance-Profile guidance, or ``(None, None)``."""
        cfg = self.config
        if not (cfg.dp_guidance and cfg.dp_guidance_scale > 0):
            return None, None
        T = self.sampler.num_train_timesteps
        return (ProfileConsistencyEnergy(self.hand, controls.shape, cloud),
                DPGuidanceConfig(scale=float(cfg.dp_guidance_scale), num_steps=1,
                                 max_timestep=int(cfg.dp_guidance_fraction * (T - 1))))

    def candidates(self, cloud: ObjectCloud, controls: Controls, generator: torch.Generator,
                   progress: ProgressFn | None = None) -> Candidates:
        cfg, hand, s = self.config, self.hand, self.sampler
        bps = self.encode(cloud)                                       # (1, 4096)
        with torch.no_grad():
            rest = hand.rest_vertices(controls.shape)                  # (N, S, 3)
        dp_fn, dp_cfg = self.dp_guidance(cloud, controls)
        out = s.sample(bps, rest, controls.direction, controls.root_distance,
                       ddim_steps=cfg.ddim_steps, eta=cfg.eta, guidance_shape=cfg.guidance_shape,
                       guidance_pose=cfg.guidance_pose, generator=generator,
                       dp_guidance_fn=dp_fn, dp_guidance=dp_cfg, progress=progress)
        trans = out.translation.to(hand.dtype)
        pose = out.pose.to(hand.dtype)
        if out.distance_profile is not None:
            target = out.distance_profile.to(hand.dtype).clamp_min(0.0)
        else:
            target = contact_target(hand, trans, pose, controls.shape, cloud,
                                    cfg.placement_contact_offset_m)
        return Candidates(translation=trans, pose=pose, target_profile=target)


def encode_cloud(bps, cloud: ObjectCloud, table_codes: dict | None) -> Tensor:
    """The BPS code (1, B) of the centred ``cloud``; with ``table_codes`` (a checkpoint trained
    on table scenes: ``bps_params['table_patch']``) and a support plane, of the cloud plus a
    patch of the plane (``geometry.plane.table_patch``, as the training corpus was encoded). A
    single view gets the patch only when the training views had it (``table_codes['views']``):
    a checkpoint trained on table objects' complete clouds alone never saw a view with a table,
    and its views, rendered without one, are what it knows. The training's scene views
    (``training.scene_views``) are encoded by this function too."""
    pts = cloud.points.detach().float().cpu()
    with_views = bool(table_codes and table_codes.get('views', False))
    if table_codes and cloud.support_plane is not None and (with_views or not cloud.single_view):
        grid = table_patch(cloud.support_plane, float(table_codes['radius_m']),
                           float(table_codes['spacing_m']))
        pts = torch.cat([pts, torch.from_numpy(grid)])
    return bps.encode(pts)


WRENCH_RANK_MAX_DEPTH_M = 0.01
"""The ``wrench`` ranking puts candidates deeper than this in the object last."""


def pooled_candidates(source: CandidateSource, hand, cloud: ObjectCloud, controls: Controls,
                      generator: torch.Generator, pool: int, min_clearance_m: float,
                      forearm_length_m: float, forearm_radius_m: float, tau_col: float,
                      progress: ProgressFn | None = None, *, scope: str = 'support_plane',
                      rank: str = 'depth', contact_target_m: float = 0.01,
                      table_step_m: float = 1e-4) -> Candidates:
    """N candidates for ``controls`` chosen from ``pool x N`` of ``source``, stable order.

    With ``cloud.support_plane`` (the centred frame's ``[n, d]``) first by how far hand and
    forearm reach below it (``max(min_clearance_m - clearance, 0)``, in whole steps of
    ``table_step_m``: candidates within one step tie); then,
    ``rank='depth'``, by the deepest hand vertex in the object (nearest-point signed distance to ``cloud`` of the
    vertices inside its bounding box, ``refinement.energy.vertex_depths``; depths up to
    ``tau_col``, which the refinement tolerates, tie), or ``rank='wrench'``: candidates
    deeper than ``WRENCH_RANK_MAX_DEPTH_M`` last, then the largest Ferrari-Canny epsilon
    (``metrics.wrench.wrench_quality``) of the intended contacts (profile vertices whose target
    distance is below ``contact_target_m``, at their nearest object point with its normal).
    ``pool`` 1, or no plane with ``scope='support_plane'``: the source's N as they are."""
    if scope not in POOL_SCOPES or rank not in POOL_RANKS:
        raise ValueError(f'candidate pool: scope {scope!r} (accepted: {POOL_SCOPES}), rank '
                         f'{rank!r} (accepted: {POOL_RANKS})')
    plane = cloud.support_plane
    if pool <= 1 or (plane is None and scope == 'support_plane'):
        return source.candidates(cloud, controls, generator, progress)
    n = controls.direction.shape[0]
    big = replace(controls, direction=controls.direction.repeat(pool, 1),
                  root_distance=controls.root_distance.repeat(pool),
                  shape=controls.shape.repeat(pool, 1))
    cand = source.candidates(cloud, big, generator, progress)
    with torch.no_grad():
        out = hand(cand.translation, cand.pose, big.shape)
        nn = NearestNeighbours(cloud.points)                                  # one look-up
        depth = vertex_depths(out.vertices, cloud.points, cloud.normals, nn, 1).amax(1)  # (pool N,) m
        if plane is None:
            below = torch.zeros_like(depth)
        else:
            clear = table_clearances(out.vertices, out.joints, plane, forearm_length_m,
                                     forearm_radius_m)                        # (pool N,) m
            below = torch.floor((min_clearance_m - clear).clamp_min(0.0) / table_step_m)
            below = torch.nan_to_num(below, nan=float('inf'))
        if rank == 'wrench':
            second = torch.stack([(depth > WRENCH_RANK_MAX_DEPTH_M).to(depth.dtype),
                                  -_contact_quality(hand, out.vertices, cand.target_profile,
                                                    cloud, nn, contact_target_m)], 1)
        else:
            second = torch.round(depth.clamp_min(tau_col) * 1e4)[:, None]
    keys = torch.cat([below[:, None], second], 1).tolist()
    order = sorted(range(pool * n), key=lambda i: (*keys[i], i))[:n]
    idx = torch.as_tensor(order, dtype=torch.long, device=cand.translation.device)
    return Candidates(translation=cand.translation[idx], pose=cand.pose[idx],
                      target_profile=cand.target_profile[idx])


def _contact_quality(hand, vertices: Tensor, target_profile: Tensor, cloud: ObjectCloud,
                     neighbours: NearestNeighbours, contact_target_m: float) -> Tensor:
    """(B,) epsilon quality of the intended contacts of posed hands ``vertices (B, S, 3)``: the
    profile vertices with ``target_profile < contact_target_m`` projected to their nearest
    object point (``neighbours``: the look-up of ``cloud.points``), with its normal; the torque
    about the cloud's centre (the origin of the centred frame) scaled by its radius."""
    pv = vertices[:, hand.profile_vertex_ids]                                 # (B, k, 3)
    nn = neighbours.to_object(pv, 1)[..., 0]                                  # (B, k)
    rho = max(float(cloud.points.norm(dim=1).max()), 1e-3)
    origin = torch.zeros(3, dtype=torch.float64, device=pv.device)
    return wrench_quality(cloud.points[nn].double(), cloud.normals[nn].double(),
                          target_profile < contact_target_m, origin, rho).to(vertices.dtype)
