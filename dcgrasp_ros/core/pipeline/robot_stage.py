"""The robot stage: a request's refined human grasps -> robot-hand grasps (``GraspResult.robot``).

Runs when ``PipelineConfig.robot_hand`` is not 'none'. For N human grasps it

1. **retargets** (``robot.retarget``, ``fit_base=True``): keypoint matching in the
   robot-convention wrist frame of the grasps' side (right: ``core.hand.conventions``; left:
   the frame ``C_L`` of ``pipeline.handedness``, which a left robot hand's spec also uses, so
   a left human grasp goes to a left robot hand without any mirror), with the per-grasp scale
   robot length / ``hand_length_m``,
   then the base pose and joints fitted to the unscaled human keypoints in the cloud frame;
2. **refines** against the object cloud the human grasps were refined against
   (``robot.refine``, the distance-aware energy): the human Distance Profile -- the signed
   distance of each human profile vertex to the object, measured on the refined human hand --
   is the target of robot surface points matched by hand segment, with the collision of the
   robot's link surfaces, the fingertips near the human ones and the joint limits;
3. poses the robot's merged collision mesh and measures each grasp (``RobotGrasps.metrics``).

:class:`RobotStage` is built once per robot hand (URDF, meshes, surface samples) and serves
every request; everything it returns is in the caller's cloud frame, numpy float32. A robot
hand serves the human grasps of its own side (``RobotHandSpec.side``; ValueError otherwise).
"""
from __future__ import annotations

import time

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.geometry import neighbour_plane_distance
from dcgrasp_ros.core.pipeline import handedness
from dcgrasp_ros.core.robot.grasps import RobotGrasps
from dcgrasp_ros.core.robot.refine import NEAR_M, ObjectCloud, RobotRefineConfig, RobotRefiner
from dcgrasp_ros.core.robot.retarget import Retargeter
from dcgrasp_ros.core.robot.spec import robot_hand_spec
from dcgrasp_ros.core.robot.surface import RobotSurface

__all__ = ['RobotStage', 'ROBOT_HAND_NONE', 'CONTACT_THRESHOLD_M', 'check_robot_hand_value']

ROBOT_HAND_NONE = 'none'
CONTACT_THRESHOLD_M = 0.005
"""A fingertip is in contact when its pad comes within 5 mm of the object (or penetrates)."""


def check_robot_hand_value(value: str) -> str | None:
    """``None`` for 'none' (or empty), else ``value`` after checking that it names a shipped
    hand or a spec / URDF file (ValueError naming ``robot_hand`` otherwise)."""
    if value in (None, '', ROBOT_HAND_NONE):
        return None
    robot_hand_spec(value)
    return value


def _tensor(x, dtype) -> Tensor:
    if isinstance(x, Tensor):
        return x.detach().to('cpu', dtype)
    return torch.as_tensor(np.asarray(x, np.float64), dtype=dtype)


class RobotStage:
    """Retargeting + refinement for one robot hand (``robot_hand``: a shipped name, a spec
    JSON or a URDF with its spec; see ``core.robot.spec``)."""

    def __init__(self, robot_hand: str, hand, config: RobotRefineConfig | None = None,
                 dtype: torch.dtype = torch.float32):
        if check_robot_hand_value(robot_hand) is None:
            raise ValueError(f"robot_hand={robot_hand!r}: the robot stage needs a robot hand, "
                             "not 'none'")
        self.name = robot_hand
        self.dtype = dtype
        self.retargeter = Retargeter(robot_hand_spec(robot_hand), dtype)
        self.side = self.retargeter.spec.side
        self.surface = RobotSurface(self.retargeter.fk)
        self.refiner = RobotRefiner(self.retargeter, self.surface, config)
        weights = hand.weights.detach().cpu().numpy()                           # (S, 16)
        self.profile_ids = hand.profile_vertex_ids.detach().cpu().numpy()
        self.vertex_segment = weights[self.profile_ids].argmax(1)               # (k,) MANO joint

    def for_pipeline(self, result, points, normals, mirrored_left: bool = False) -> RobotGrasps:
        """The pipeline's call: ``result`` and the cloud as the pipeline holds them; with
        ``mirrored_left`` they are the right-hand mirror of a left request
        (``handedness.generate_left``), so the left grasps on the cloud mirrored back are
        retargeted and the robot grasps are in the left request's frame."""
        if mirrored_left:
            result = handedness.mirror_result(result, 'left')
            points, normals = handedness.mirror_points(points), handedness.mirror_points(normals)
        return self(result, points, normals)

    def __call__(self, result, points, normals, refine: bool = True) -> RobotGrasps:
        """Robot grasps of a ``GraspResult`` (caller's frame; ``result.hand_side`` must be this
        robot hand's side) on the object cloud ``points / normals (P, 3)`` (caller's frame) it
        was refined against."""
        dt, rt = self.dtype, self.retargeter
        side = str(getattr(result, 'hand_side', 'right') or 'right')
        if side != self.side:
            raise ValueError(f'hand_side={side!r} grasps cannot be retargeted to '
                             f'robot_hand={self.name!r}, a {self.side} robot hand; accepted: '
                             f'hand_side {self.side!r}')
        t0 = time.perf_counter()
        conv = handedness.convention_arrays(result.keypoints, result.pose, result.root, side)
        human_kp = _tensor(result.keypoints, dt)                                # (N, 21, 3)
        ret = rt.retarget(_tensor(conv['keypoints_wrist'], dt), _tensor(result.hand_length_m, dt),
                          _tensor(conv['wrist_pose_robot'], dt), keypoints=human_kp,
                          fit_base=True)
        t1 = time.perf_counter()
        obj = ObjectCloud(_tensor(points, dt), _tensor(normals, dt))
        q, base = ret.q, ret.base_pose
        if refine:
            verts = _tensor(np.asarray(result.hand_vertices)[:, self.profile_ids], dt)
            prof = neighbour_plane_distance(verts, obj.points, obj.normals,
                                            obj.neighbours(verts, 1))[..., 0]    # (N, k) m
            tips = human_kp[:, rt.human_ids[rt.tip_mask]]                       # (N, F, 3)
            targets = self.refiner.targets(q, base, verts, prof, self.vertex_segment, tips)
            solved = self.refiner.refine(q, base, obj, targets)
            q, base = solved.q, solved.base
        t2 = time.perf_counter()
        return self._grasps(q, base, obj, human_kp, refine,
                            {'retarget_s': t1 - t0, 'refine_s': t2 - t1}, ret.scale)

    def _grasps(self, q: Tensor, base: Tensor, obj: ObjectCloud, human_kp: Tensor, refined: bool,
                timings: dict, scale: Tensor) -> RobotGrasps:
        rt, fk = self.retargeter, self.retargeter.fk
        with torch.no_grad():
            poses = fk(q, base)                                                 # (N, L, 4, 4)
            tips = poses[:, rt.link_ids[rt.tip_mask], :3, 3]                    # (N, F, 3)
            err = (tips - human_kp[:, rt.human_ids[rt.tip_mask]]).norm(dim=-1).mean(1)
            s, _ = self.surface.posed_samples(poses)
            sd = obj.signed(s, self.refiner.config.sign_neighbours, NEAR_M)[0]  # (N, Q)
            depth = (-sd).clamp_min(0.0).amax(1)
            pads = self.refiner.fingertip_distances(poses, obj)                # (N, F)
            violation = fk.limit_violation(q).sqrt()
        metrics = [{'max_penetration_m': float(depth[i]),
                    'fingertips_in_contact': int((pads[i] < CONTACT_THRESHOLD_M).sum()),
                    'fingertip_error_m': float(err[i]),
                    'joint_limit_violation': float(violation[i]),
                    'retarget_scale': float(scale[i]),
                    'refined': bool(refined)} for i in range(q.shape[0])]
        f32 = np.float32
        return RobotGrasps(
            hand=self.name, joint_names=tuple(fk.joint_names),
            joint_positions=q.detach().cpu().numpy().astype(f32),
            base_pose=base.detach().cpu().numpy().astype(f32),
            vertices=self.surface.posed_mesh(poses).cpu().numpy().astype(f32),
            faces=self.surface.faces.copy(), fingertip_names=tuple(rt.tip_links),
            fingertips=tips.cpu().numpy().astype(f32), metrics=metrics,
            mesh_kind=self.surface.mesh_kind, timings=timings)
