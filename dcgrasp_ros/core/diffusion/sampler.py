"""DDIM sampling of the denoiser with multi-condition CFG and optional Distance-Profile guidance.

    sampler = DiffusionSampler.from_checkpoint('dcgrasp_ros/weights/dcgrasp')
    out = sampler.sample(bps (1|N, 4096), rest_vertices (N, S, 3), direction (N, 3), root_distance (N,),
                         ddim_steps=6, guidance_shape=1.0, guidance_pose=2.0, generator=g)
    out.distance_profile (N, k) metres | None (Baseline), out.translation (N, 3) metres,
    out.rot6d (N, 16, 6), out.pose (N, 16, 3) axis-angle (a :class:`SamplerOutput`)

Per DDIM step: one forward of the tripled batch gives M0, M1, M2 (paper Eq. 5-8); the guided x0
is optionally corrected by Distance-Profile guidance (a caller's differentiable energy of the
de-normalised prediction) and clipped; the DDIM update then moves x_t to the previous timestep
of the schedule array. Condition tokens are encoded once per call (they do not depend on t).

A Distance-Profile guidance energy, as the pipeline builds it (hand, geometry and the object
cloud stay outside the core model):

    def dp_fn(profile, translation, rot6d):            # profile is None for the Baseline
        hand_out = hand(translation, rot6d_to_axis_angle(rot6d), shape)
        measured = geometry.distance_profile(hand_out.vertices, hand.profile_vertex_ids, points, normals)
        sd, _ = geometry.signed_distance(hand_out.vertices, points, normals)
        return profile_consistency_energy(profile, measured, penetration=(-sd).clamp_min(0).sum(1))
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.progress import ProgressFn, notify
from dcgrasp_ros.core.diffusion.checkpoint import Checkpoint, load_checkpoint
from dcgrasp_ros.core.diffusion.guidance import (
    DPGuidanceConfig,
    distance_profile_guidance,
    encode_guidance_conditions,
    multi_condition_x0,
)
from dcgrasp_ros.core.diffusion.model import Denoiser, subsample_rest_vertices
from dcgrasp_ros.core.diffusion.schedule import DDIMScheduler, NoiseSchedule, ScheduleConfig

DPGuidanceFn = Callable[[Tensor | None, Tensor, Tensor], Tensor]
"""(distance_profile (N, k) m | None, translation (N, 3) m, rot6d (N, 16, 6)) -> energy (N,)."""

DEFAULT_DDIM_STEPS = 6
"""DDIM steps of a sampling call (the pipeline's ``PipelineConfig.ddim_steps`` default): 6
since the pipeline draws twice the candidates it refines (``PipelineConfig.candidate_pool``);
on the main benchmark 6 steps held and penetrated as well as 10 (issue 14, BENCHMARKS.md
"Shipped weights v2") at the sampling cost of 10 steps without the pool."""
DEFAULT_GUIDANCE_SHAPE = 1.0
DEFAULT_GUIDANCE_POSE = 2.0
DEFAULT_DP_GUIDANCE_SCALE = 0.05


@dataclass(frozen=True)
class TargetParts:
    """The de-normalised target X0 = [D | gamma | theta_6d] of N samples, physical units."""

    distance_profile: Tensor | None     # (N, k) metres; None for a Baseline checkpoint
    translation: Tensor                 # (N, 3) metres
    rot6d: Tensor                       # (N, J, 6) 6D rotations, joint 0 the global one


@dataclass(frozen=True)
class SamplerOutput(TargetParts):
    """N samples of :meth:`DiffusionSampler.sample` (``rot6d`` re-orthonormalised)."""

    pose: Tensor                        # (N, J, 3) axis-angle radians, from rot6d
    dp_energy: Tensor | None = None     # (N,) DP-guidance energy before its last step, or None


class DiffusionSampler:
    """Owns a denoiser (eval mode), its schedule and target normalisation."""

    def __init__(self, model: Denoiser, schedule_config: ScheduleConfig, target_mean: Tensor,
                 target_std: Tensor, *, hand_model_id: str = 'unknown', bps_basis: Tensor | None = None,
                 bps_params: dict | None = None, checkpoint: Checkpoint | None = None):
        self.model = model          # from_checkpoint gives it in eval mode; sample() never leaves it changed
        self.config = model.config
        self.schedule = NoiseSchedule(schedule_config)
        self.device = next(model.parameters()).device
        X = self.config.x_dim
        self.target_mean = torch.as_tensor(target_mean, dtype=torch.float32, device=self.device)
        self.target_std = torch.as_tensor(target_std, dtype=torch.float32, device=self.device)
        if self.target_mean.shape != (X,) or self.target_std.shape != (X,):
            raise ValueError(f'target_mean/target_std: expected ({X},) each')
        self.hand_model_id = hand_model_id
        self.bps_basis = bps_basis
        self.bps_params = dict(bps_params or {})
        self.checkpoint = checkpoint

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = 'cpu', *,
                        expected_hand_id: str | None = None) -> 'DiffusionSampler':
        ck = load_checkpoint(path, expected_hand_id=expected_hand_id, device=device)
        return cls(ck.model, ck.schedule_config, ck.target_mean, ck.target_std, hand_model_id=ck.hand_model_id,
                   bps_basis=ck.bps_basis, bps_params=ck.bps_params, checkpoint=ck)

    # -- properties ----------------------------------------------------------------------------
    @property
    def predict_profile(self) -> bool:
        return self.config.predict_profile

    @property
    def profile_size(self) -> int:
        return self.config.profile_dim

    @property
    def num_train_timesteps(self) -> int:
        return self.schedule.num_train_timesteps

    # -- normalisation -------------------------------------------------------------------------
    def normalize(self, x0: Tensor) -> Tensor:
        return (x0 - self.target_mean) / self.target_std

    def denormalize(self, x0n: Tensor) -> TargetParts:
        """(N, X) normalised -> distance_profile (N, k) m | None, translation (N, 3) m, rot6d (N, J, 6)."""
        x = x0n * self.target_std + self.target_mean                       # (N, X) physical
        sl = self.config.slices
        N = x.shape[0]
        return TargetParts(
            distance_profile=x[:, sl['distance_profile']] if self.predict_profile else None,
            translation=x[:, sl['translation']],
            rot6d=x[:, sl['rot6d']].reshape(N, self.config.num_joints, 6))

    # -- inputs --------------------------------------------------------------------------------
    def _tensor(self, x, name: str) -> Tensor:
        if isinstance(x, np.ndarray):
            x = torch.from_numpy(np.asarray(x, np.float32))
        if not isinstance(x, Tensor):
            try:
                x = torch.as_tensor(x, dtype=torch.float32)
            except (TypeError, ValueError, RuntimeError) as e:
                raise ValueError(f'{name}: {type(x).__name__} is not array-like') from e
        x = x.to(device=self.device, dtype=torch.float32)
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f'{name}: contains non-finite values')
        return x

    def _inputs(self, bps, rest_vertices, direction, root_distance):
        cfg = self.config
        bps = self._tensor(bps, 'bps')
        if bps.dim() == 1:
            bps = bps[None]
        if bps.dim() != 2 or bps.shape[1] != cfg.bps_size:
            raise ValueError(f'bps: shape {tuple(bps.shape)}: expected (1 or N, {cfg.bps_size})')
        sizes = [bps.shape[0]]
        if direction is not None:
            direction = self._tensor(direction, 'direction')
            if direction.dim() == 1:
                direction = direction[None]
            if direction.dim() != 2 or direction.shape[1] != 3:
                raise ValueError(f'direction: shape {tuple(direction.shape)}: expected (N, 3) unit vectors')
            norm = direction.norm(dim=1)
            if bool((norm < 1e-6).any()):
                raise ValueError('direction: a zero vector; expected unit vectors (|d| = 1)')
            if bool(((norm - 1.0).abs() > 1e-3).any()):
                raise ValueError(f'direction: norms in [{float(norm.min()):.4f}, {float(norm.max()):.4f}]: '
                                 'expected unit vectors (|d| = 1 within 1e-3); normalise it')
            sizes.append(direction.shape[0])
        if root_distance is not None:
            root_distance = self._tensor(root_distance, 'root_distance').reshape(-1)
            if bool((root_distance < 0).any()):
                raise ValueError(f'root_distance: min {float(root_distance.min()):.4f} m: expected >= 0 metres')
            sizes.append(root_distance.shape[0])
        if (direction is None) != (root_distance is None):
            raise ValueError('direction / root_distance: give both (the pose condition) or neither')
        if rest_vertices is not None:
            rest_vertices = self._tensor(rest_vertices, 'rest_vertices')
            if rest_vertices.dim() == 2:
                rest_vertices = rest_vertices[None]
            rest_vertices = subsample_rest_vertices(rest_vertices, cfg)     # (N|1, S', 3)
            sizes.append(rest_vertices.shape[0])
        N = max(sizes)
        if any(s not in (1, N) for s in sizes):
            raise ValueError(f'batch sizes {sizes} of bps / direction / root_distance / rest_vertices: '
                             f'expected 1 or N each')

        def expand(x):
            return None if x is None else (x.expand(N, *x.shape[1:]) if x.shape[0] == 1 else x).contiguous()
        return N, expand(bps), expand(rest_vertices), expand(direction), expand(root_distance)

    # -- sampling ------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, bps, rest_vertices, direction, root_distance, *, ddim_steps: int = DEFAULT_DDIM_STEPS,
               eta: float = 0.0, guidance_shape: float = DEFAULT_GUIDANCE_SHAPE,
               guidance_pose: float = DEFAULT_GUIDANCE_POSE, generator: torch.Generator | None = None,
               dp_guidance_fn: DPGuidanceFn | None = None,
               dp_guidance_scale: float = DEFAULT_DP_GUIDANCE_SCALE,
               dp_guidance: DPGuidanceConfig | None = None, clip_x0: float | None = 6.0,
               progress: ProgressFn | None = None) -> SamplerOutput:
        """Generate N samples; see the module docstring. Inputs may be numpy or torch.

        rest_vertices: (N|1, S, 3) full hand or (N|1, S', 3) subsampled, metres, from
        `hand.rest_vertices(shape)`; None drops the shape condition (then guidance_shape has no
        effect). direction (N|1, 3) unit and root_distance (N|1,) metres; both None drops the pose
        condition. dp_guidance_fn: see `DPGuidanceFn`; None switches Distance-Profile guidance
        off. dp_guidance overrides the other DP settings (its scale wins over dp_guidance_scale).
        clip_x0: clamp of the normalised x0 prediction (in target standard deviations).
        progress: ``progress('sampling', fraction)`` after every DDIM step (see
        ``common.progress``; a ``Cancelled`` it raises stops sampling).
        """
        was_training = self.model.training
        self.model.eval()           # restored below: dropout off while sampling
        try:
            return self._sample(bps, rest_vertices, direction, root_distance, ddim_steps=ddim_steps, eta=eta,
                                guidance_shape=guidance_shape, guidance_pose=guidance_pose,
                                generator=generator, dp_guidance_fn=dp_guidance_fn,
                                dp_guidance_scale=dp_guidance_scale, dp_guidance=dp_guidance, clip_x0=clip_x0,
                                progress=progress)
        finally:
            self.model.train(was_training)

    def _sample(self, bps, rest_vertices, direction, root_distance, *, ddim_steps, eta, guidance_shape,
                guidance_pose, generator, dp_guidance_fn, dp_guidance_scale, dp_guidance,
                clip_x0, progress) -> SamplerOutput:
        N, bps, rest, d, r = self._inputs(bps, rest_vertices, direction, root_distance)
        if clip_x0 is not None and not clip_x0 > 0:
            raise ValueError(f'clip_x0={clip_x0}: expected > 0 or None')
        dp_cfg = dp_guidance or DPGuidanceConfig(scale=dp_guidance_scale)
        ddim = DDIMScheduler(self.schedule)
        ddim.set_timesteps(int(ddim_steps))
        if generator is None:
            generator = torch.Generator(device=self.device)
            generator.seed()
        X = self.config.x_dim
        gdev = generator.device
        x = torch.randn((N, X), generator=generator, device=gdev).to(self.device)  # (N, X) x_T
        cond3 = encode_guidance_conditions(self.model, bps, rest, d, r)     # (3N, 4, Q)
        mask = self._dp_mask(dp_cfg.target)
        energy_fn = None
        if dp_guidance_fn is not None and dp_cfg.scale > 0:
            def energy_fn(x0n: Tensor) -> Tensor:
                out = self.denormalize(x0n)
                return dp_guidance_fn(out.distance_profile, out.translation, out.rot6d)
        dp_energy = None
        steps = ddim.timesteps.tolist()
        for i, t in enumerate(steps):
            tt = torch.full((N,), t, dtype=torch.long, device=self.device)
            x0 = multi_condition_x0(self.model, x, tt, cond3, guidance_shape=guidance_shape,
                                    guidance_pose=guidance_pose)             # (N, X) normalised
            if energy_fn is not None and (dp_cfg.max_timestep is None or t <= dp_cfg.max_timestep):
                x0, dp_energy = distance_profile_guidance(x0, energy_fn, scale=dp_cfg.scale,
                                                          num_steps=dp_cfg.num_steps,
                                                          max_grad_norm=dp_cfg.max_grad_norm, mask=mask)
            if clip_x0 is not None:
                x0 = x0.clamp(-clip_x0, clip_x0)
            noise = None
            if eta > 0:
                noise = torch.randn((N, X), generator=generator, device=gdev).to(self.device)
            x = ddim.step(x0, t, x, eta=eta, noise=noise).prev_sample
            notify(progress, 'sampling', (i + 1) / len(steps))
        return self._outputs(x, dp_energy)

    def _dp_mask(self, target: str) -> Tensor | None:
        if target == 'all':
            return None
        sl = self.config.slices
        m = torch.zeros(self.config.x_dim, device=self.device)
        if target == 'profile':
            if not self.predict_profile:
                raise ValueError("DPGuidanceConfig.target='profile': this checkpoint (Baseline) has no profile")
            m[sl['distance_profile']] = 1.0
        else:
            m[sl['translation']] = 1.0
            m[sl['rot6d']] = 1.0
        return m

    def _outputs(self, x0n: Tensor, dp_energy: Tensor | None) -> SamplerOutput:
        from dcgrasp_ros.core.common.rotation import matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
        out = self.denormalize(x0n)
        R = rot6d_to_matrix(out.rot6d)                                      # (N, J, 3, 3)
        return SamplerOutput(distance_profile=out.distance_profile, translation=out.translation,
                             rot6d=matrix_to_rot6d(R), pose=matrix_to_axis_angle(R),
                             dp_energy=dp_energy)
