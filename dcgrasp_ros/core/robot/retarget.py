"""Retargeting a human grasp onto a robot hand: keypoint position matching over the joint angles.

:class:`Retargeter` solves, per grasp, in the robot-convention wrist frame:

    min_q  sum_k w_k || p_k(q) - s * h_k ||^2  (+ eps ||q - q_rest||^2),   q within the limits

with ``h_k`` the human keypoints in the human wrist frame (``keypoints_wrist``), ``p_k`` the
robot link origins of the spec's pairs (``robot.spec``) and the per-grasp scale
``s = robot_length_m / hand_length_m`` (wrist to middle fingertip of the extended robot hand
over the same length of the human rest hand). The robot's root link is then put where the
human wrist is: ``base_pose = wrist_pose_robot @ inverse(wrist_in_base)``.

``fit_base=True`` adds a second stage for grasping: the base pose (rotation and translation)
and ``q`` are solved together so that the robot's matched points reach the UNSCALED human
keypoints in the cloud frame, with a prior ``BASE_FIT_PRIOR ||q - q_1||^2`` that keeps the
stage-1 finger shape. Both stages are batched Levenberg-Marquardt solves with analytic
Jacobians (``robot.solver``); every iterate is within the joint limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from dcgrasp_ros.core.common.checks import batch_tensor
from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES, NUM_KEYPOINTS
from dcgrasp_ros.core.robot.kinematics import RobotKinematics
from dcgrasp_ros.core.robot.solver import (LinkPoints, normal_equations, point_jacobian, point_rows,
                                           posed_points, prior_rows, solve)
from dcgrasp_ros.core.robot.spec import MIDDLE_WEIGHT, ROBOT_HANDS, RobotHandSpec, robot_hand_spec

__all__ = ['RobotHandSpec', 'ROBOT_HANDS', 'Retargeter', 'RetargetResult', 'robot_hand_spec',
           'MIDDLE_WEIGHT', 'REST_PRIOR', 'BASE_FIT_PRIOR', 'TOLERANCE']

REST_PRIOR = 1e-6
"""Stage 1: weight (m^2 per rad^2) of the pull towards the rest pose (fixes redundant joints)."""
BASE_FIT_PRIOR = 3e-4
"""Stage 2: weight (m^2 per rad^2) of the pull towards the stage-1 joint values."""
TOLERANCE = 1e-2
"""Both stages stop when two steps in a row lower the batch's energy by less than 1 %."""


@dataclass(frozen=True)
class RetargetResult:
    """Per grasp: ``q (B, J)`` (URDF joint order ``joint_names``), ``base_pose (B, 4, 4)`` of the
    root link in the cloud frame, ``fingertips (B, F, 3)`` cloud frame, ``scale (B,)``,
    ``scaled_error_m (B,)`` mean fingertip distance to the scaled targets (wrist frame) and
    ``tip_error_m (B,)`` mean fingertip distance to the human fingertips (cloud frame)."""
    joint_names: tuple
    q: Tensor
    base_pose: Tensor
    fingertips: Tensor
    scale: Tensor
    scaled_error_m: Tensor
    tip_error_m: Tensor


class Retargeter:
    """Keypoint-matching retargeting for one robot hand; see the module docstring."""

    def __init__(self, spec: RobotHandSpec | str, dtype: torch.dtype = torch.float32,
                 device: str | torch.device = 'cpu'):
        self.spec = robot_hand_spec(spec) if isinstance(spec, str) else spec
        self.model = self.spec.load()
        self.spec.check(self.model)
        self.fk = RobotKinematics(self.model, dtype, device)
        fk = self.fk
        self.link_ids = torch.tensor([fk.link_index(link) for _, link, _ in self.spec.pairs])
        self.human_ids = torch.tensor([KEYPOINT_NAMES.index(h) for h, _, _ in self.spec.pairs])
        self.weights = torch.tensor([w for _, _, w in self.spec.pairs], dtype=dtype, device=device)
        self.tip_mask = torch.tensor([h.endswith('_tip') for h, _, _ in self.spec.pairs])
        self.tip_links = tuple(link for h, link, _ in self.spec.pairs if h.endswith('_tip'))
        self.points = LinkPoints(self.link_ids, torch.zeros(len(self.link_ids), 3, dtype=dtype,
                                                            device=device))
        lim = fk.limits
        self.q_rest = torch.clamp(torch.zeros_like(lim[:, 0]), lim[:, 0], lim[:, 1])      # (J,)
        poses = fk(self.q_rest[None])[0]                                                # (L, 4, 4)
        wrist = poses[fk.link_index(self.spec.wrist_link)].clone()
        axes = torch.tensor(self.spec.wrist_axes, dtype=dtype, device=device).T          # columns
        wrist[:3, :3] = wrist[:3, :3] @ axes
        self.wrist_in_base = wrist                                                      # (4, 4)
        middle = [link for h, link, _ in self.spec.pairs if h == 'middle_tip']
        self.robot_length_m = float((poses[fk.link_index(middle[0]), :3, 3] - wrist[:3, 3]).norm())

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.fk.joint_names

    def matched_points(self, q: Tensor, base: Tensor | None = None) -> Tensor:
        """Matched robot points ``(B, K, 3)``: in the wrist frame, or the cloud frame of ``base``."""
        if base is None:
            base = torch.linalg.inv(self.wrist_in_base).expand(q.shape[0], 4, 4)
        return self.fk(q, base)[:, self.link_ids, :3, 3]

    def _linearise(self, target: Tensor, weight: Tensor, q0: Tensor, prior: float, free: bool):
        fk = self.fk
        dims = fk.num_joints + (6 if free else 0)

        def linearise(q, base):
            poses = fk(q, base)
            p, _ = posed_points(poses, self.points)                                    # (B, K, 3)
            r1, J1 = point_rows(p, point_jacobian(fk, poses, self.points, p, free), target, weight)
            r2, J2 = prior_rows(q, q0, prior, dims)
            return normal_equations(r1, J1) + normal_equations(r2, J2)
        return linearise

    def retarget(self, keypoints_wrist, hand_length_m, wrist_pose_robot, *, keypoints=None,
                 iterations: int = 12, fit_base: bool = False,
                 base_iterations: int = 12, q_start: Tensor | None = None) -> RetargetResult:
        """``keypoints_wrist (B, 21, 3)`` (robot-convention wrist frame), ``hand_length_m (B,)``,
        ``wrist_pose_robot (B, 4, 4)`` cloud frame; ``keypoints (B, 21, 3)`` cloud frame (for
        ``tip_error_m`` and ``fit_base``; default: from the wrist-frame ones); ``q_start (B, J)``
        a warm start (default: the rest pose)."""
        fk = self.fk
        dt, dev = fk.origins.dtype, fk.origins.device
        kw = batch_tensor(keypoints_wrist, 'keypoints_wrist', (NUM_KEYPOINTS, 3), dt, dev)
        B = kw.shape[0]
        length = batch_tensor(torch.as_tensor(hand_length_m).reshape(-1, 1), 'hand_length_m', (1,),
                              dt, dev, B)[:, 0]
        if (length <= 0).any():
            raise ValueError(f'hand_length_m must be > 0, got {length.min().item()}')
        W = batch_tensor(wrist_pose_robot, 'wrist_pose_robot', (4, 4), dt, dev, B)
        kp = (kw @ W[:, :3, :3].transpose(1, 2) + W[:, None, :3, 3]) if keypoints is None else \
            batch_tensor(keypoints, 'keypoints', (NUM_KEYPOINTS, 3), dt, dev, B)
        scale = self.robot_length_m / length                                            # (B,)
        target = scale[:, None, None] * kw[:, self.human_ids]                           # (B, K, 3)
        q0 = self.q_rest.expand(B, -1) if q_start is None else fk.clamp(q_start.to(dt))
        to_wrist = torch.linalg.inv(self.wrist_in_base).expand(B, 4, 4)
        stage1 = solve(fk, q0, to_wrist, self._linearise(target, self.weights, self.q_rest,
                                                         REST_PRIOR, False), iterations,
                       tolerance=TOLERANCE)
        q = stage1.q
        base = W @ torch.linalg.inv(self.wrist_in_base)                                 # (B, 4, 4)
        with torch.no_grad():
            tips_w = self.matched_points(q)[:, self.tip_mask]
            scaled_err = (tips_w - target[:, self.tip_mask]).norm(dim=-1).mean(-1)
        if fit_base:
            human = kp[:, self.human_ids]                                               # (B, K, 3)
            fit = solve(fk, q, base, self._linearise(human, self.weights, q, BASE_FIT_PRIOR, True),
                        base_iterations, tolerance=TOLERANCE)
            q, base = fit.q, fit.base
        with torch.no_grad():
            tips = self.matched_points(q, base)[:, self.tip_mask]                       # (B, F, 3)
            tip_err = (tips - kp[:, self.human_ids[self.tip_mask]]).norm(dim=-1).mean(-1)
        return RetargetResult(self.joint_names, q, base, tips, scale, scaled_err, tip_err)
