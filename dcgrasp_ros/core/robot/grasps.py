"""Robot-hand grasps of one request: what the robot stage adds to a ``GraspResult``.

``GraspResult.robot`` is a :class:`RobotGrasps` when ``PipelineConfig.robot_hand`` is not
'none' (else None). All poses are in the caller's cloud frame, metres / radians. The ROS side
(topics ``grasp/robot_*``, the JSON ``robot`` block, the action's Grasp) and the npz
``robot_*`` keys are built from these fields only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['RobotGrasps']


@dataclass
class RobotGrasps:
    """N robot-hand grasps (one per human grasp, same order)."""

    hand: str
    """Robot hand name ('allegro_right', ...) or the URDF path."""
    joint_names: tuple
    """(J,) URDF joint names of the actuated joints, in the order of ``joint_positions``."""
    joint_positions: np.ndarray
    """(N, J) radians (metres for prismatic joints), within the URDF limits."""
    base_pose: np.ndarray
    """(N, 4, 4) pose of the URDF root link in the cloud frame."""
    vertices: np.ndarray
    """(N, V, 3) the posed robot hand's merged mesh (``mesh_kind``)."""
    faces: np.ndarray
    """(F, 3) int faces of that mesh (the same for every grasp)."""
    fingertip_names: tuple
    """(T,) link names of the fingertips."""
    fingertips: np.ndarray
    """(N, T, 3) fingertip positions."""
    metrics: list = field(default_factory=list)
    """One dict per grasp: ``max_penetration_m``, ``fingertips_in_contact`` (count within
    5 mm of the object), ``fingertip_error_m`` (mean distance to the human fingertips),
    ``joint_limit_violation`` (radians, 0 when within limits), ``refined`` (bool)."""
    mesh_kind: str = 'collision'
    """'collision' or 'visual': which URDF meshes ``vertices`` merges."""
    timings: dict = field(default_factory=dict)
    """Seconds: ``retarget_s``, ``refine_s``."""
