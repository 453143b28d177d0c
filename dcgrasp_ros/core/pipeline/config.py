"""Requests and configuration of the grasp pipeline: the controls of one request and the
settings the ROS parameters are the dotted paths of.

Every field is declared with :func:`~dcgrasp_ros.core.common.config.setting`; that metadata
validates the dataclasses and is what the ROS parameters, ``config/dcgrasp.yaml`` and the
request JSON schema are generated from.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dcgrasp_ros.core.common.config import setting, validate
from dcgrasp_ros.core.common.constants import NUM_BETAS
from dcgrasp_ros.core.diffusion.checkpoint import NO_CHECKPOINT, SHIPPED_CHECKPOINT
from dcgrasp_ros.core.diffusion.sampler import DEFAULT_DDIM_STEPS
from dcgrasp_ros.core.geometry.plane import normalise_plane
from dcgrasp_ros.core.refinement.config import RefinementConfig

__all__ = ['GraspRequest', 'PipelineConfig', 'DEFAULT_CHECKPOINT', 'NO_CHECKPOINT', 'ROOT_DISTANCE_RANGE',
           'SAMPLED_ROOT_DISTANCE_RANGE', 'MAX_ABS_BETA', 'MAX_SAMPLES', 'MIN_DIRECTION_NORM',
           'SUPPORT_PLANE_AUTO', 'HAND_SIDES', 'VIEW_COMPLETIONS', 'POOL_SCOPES', 'POOL_RANKS']

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
"""The shipped diffusion checkpoint (used when ``PipelineConfig.checkpoint`` is None); the
value ``NO_CHECKPOINT`` ('none') forces the refinement-only (placement) path."""
ROOT_DISTANCE_RANGE = (0.0, 0.3)
"""Accepted requested root distance, metres: 0 < r <= 0.3."""
SAMPLED_ROOT_DISTANCE_RANGE = (0.05, 0.11)
"""A missing root distance is drawn from U[0.05, 0.11] m."""
MAX_ABS_BETA = 5.0
"""Accepted |beta_i| of a requested shape (a missing shape is drawn from N(0, I), clipped)."""
MAX_SAMPLES = 64
PRE_GRASP_RETREAT_RANGE = (0.0, 0.3)
"""Accepted pre-grasp retreat distances, metres (``PipelineConfig.pre_grasp_retreat_m``)."""
SUPPORT_PLANE_AUTO = 'auto'
"""``GraspRequest.support_plane`` value that asks for the plane to be detected."""
HAND_SIDES = ('right', 'left')
"""Accepted ``GraspRequest.hand_side`` values."""
VIEW_COMPLETIONS = ('mirror', 'none')
"""Accepted ``PipelineConfig.view_completion`` values."""
POOL_SCOPES = ('support_plane', 'all')
"""``PipelineConfig.candidate_pool_scope``: pool only requests with a support plane, or all."""
POOL_RANKS = ('depth', 'wrench')
"""``PipelineConfig.candidate_pool_rank``: how the pool orders candidates after the table."""
MIN_DIRECTION_NORM = 1e-9
"""A requested direction shorter than this is refused (it has no direction to normalise)."""


@dataclass(frozen=True)
class GraspRequest:
    """Controls of one request; ``None`` means "sample it" (recorded in ``sampled_controls``).

    * ``direction (3,)``: where the hand points (any non-zero finite vector; normalised).
      Missing: uniform on the unit sphere.
    * ``root_distance`` metres in (0, 0.3]. Missing: U[0.05, 0.11] m.
    * ``shape (10,)`` betas with |beta_i| <= 5. Missing: N(0, I) (clipped to +-5).
    * ``num_samples`` in 1..64; ``seed``: int >= 0 (None: a fresh seed, recorded).
    * ``viewpoint (3,)`` metres or None; ``support_plane``: ``[a, b, c, d]`` (normalised to a
      unit normal), ``'auto'`` or None (see ``core.pipeline.scene``).
    * ``hand_side``: 'right' (default) or 'left' (``core.pipeline.handedness``).
    """

    direction: Any = setting(None, kind='vector', length=3, description="""
        Hand direction d (where the fingers point), 3 numbers in the cloud frame; normalised by
        the node, must be finite and non-zero.""")
    root_distance: float | None = setting(
        None, low=ROOT_DISTANCE_RANGE[0], high=ROOT_DISTANCE_RANGE[1], open_low=True, unit='m',
        description="""Root distance r in metres: distance from the wrist (root joint) to the
        nearest object point.""")
    shape: Any = setting(None, kind='vector', length=NUM_BETAS, low=-MAX_ABS_BETA,
                         high=MAX_ABS_BETA, description=f"""
        Hand shape beta: {NUM_BETAS} shape coefficients.""")
    num_samples: int = setting(8, low=1, high=MAX_SAMPLES, description="""
        Number of grasps to generate.""")
    seed: int | None = setting(None, low=0, high=2 ** 63 - 1, description="""
        Seed of the request's random generator, for reproducible results; null or absent:
        random.""")
    viewpoint: Any = setting(None, kind='vector', length=3, unit='m', description="""
        Sensor position [x, y, z] in the cloud frame: estimated normals are oriented towards
        it (every observed surface faces the sensor; given normals are kept). Absent: the
        node's viewpoint_mode (the CLI: none, a complete cloud).""")
    support_plane: Any = setting(None, kind='other', description="""
        Support plane (table) [a, b, c, d]: a x + b y + c z + d = 0 in the cloud frame, normal
        (a, b, c) pointing away from the table (normalised by the node); or 'auto': detected
        from the cloud. Its points are dropped from the object and every grasp keeps the hand
        and a forearm above it. Absent: no table.""")
    hand_side: str = setting('right', choices=HAND_SIDES, description="""
        Which hand grasps: 'right' (default) or 'left' (the mirror image of a right grasp on
        the mirrored object, with left-hand joints, keypoints, mesh and wrist frame).""")

    def __post_init__(self):
        validate(self)
        plane = self.support_plane
        if plane is not None and not (isinstance(plane, str) and plane == SUPPORT_PLANE_AUTO):
            if isinstance(plane, (str, bytes, dict, bool)):
                raise ValueError(f'GraspRequest.support_plane={str(plane)[:40]!r} is invalid; '
                                 f"accepted: [a, b, c, d] (4 finite numbers, (a, b, c) != 0), "
                                 f"{SUPPORT_PLANE_AUTO!r} or None")
            object.__setattr__(self, 'support_plane',
                               normalise_plane(plane, 'GraspRequest.support_plane'))
        if self.direction is not None:
            direction = self.direction
            with np.errstate(over='ignore'):
                norm = float(np.linalg.norm(direction))
            if not np.isfinite(norm):  # overflow (e.g. [1e200, 1e200, 0]): scale by max |d_i| first
                direction = direction / np.abs(direction).max()
                norm = float(np.linalg.norm(direction))
            if norm < MIN_DIRECTION_NORM:
                raise ValueError(f'GraspRequest.direction={self.direction.tolist()} must be '
                                 f'non-zero; accepted: a 3-vector of norm > {MIN_DIRECTION_NORM}')
            object.__setattr__(self, 'direction', direction / norm)


@dataclass(frozen=True)
class PipelineConfig:
    """Configuration of :class:`GraspPipeline` (the ROS parameters are its dotted paths)."""

    checkpoint: str | None = setting(None, kind='path', empty_is_none=True, description="""
        Diffusion checkpoint directory; None = the shipped weights (dcgrasp_ros/weights/dcgrasp)
        when present, else the refinement-only path; 'none' forces the refinement-only path.""")
    hand_model: str = setting('builtin', kind='path', description="""
        Hand model: 'builtin' (the open hand) or a path to MANO_RIGHT.pkl / .npz.""")
    device: str = setting('cpu', pattern=r'cpu|cuda(:[0-9]+)?', description="""
        Torch device: 'cpu' or 'cuda[:N]'.""")
    ddim_steps: int = setting(DEFAULT_DDIM_STEPS, low=1, high=1000, unit='steps', description="""
        DDIM sampling steps (the sampler's own default).""")
    eta: float = setting(0.0, low=0.0, high=1.0, description='DDIM eta (0 = deterministic).')
    guidance_shape: float = setting(1.0, low=0.0, high=50.0, description="""
        Classifier-free guidance scale lambda_shape (paper Eq. 8).""")
    guidance_pose: float = setting(2.0, low=0.0, high=50.0, description="""
        Classifier-free guidance scale lambda_pose (paper Eq. 8).""")
    dp_guidance: bool = setting(True, description="""
        Distance-Profile guidance during denoising (see ``GraspPipeline._sample``).""")
    dp_guidance_scale: float = setting(0.05, low=0.0, high=100.0, description="""
        Step size of the Distance-Profile guidance on the normalised x0 prediction.""")
    dp_guidance_fraction: float = setting(0.3, low=0.0, high=1.0, description="""
        Distance-Profile guidance only on DDIM steps whose timestep lies in this last fraction
        of the noise schedule (the late, low-noise steps).""")
    refinement: RefinementConfig = setting(default_factory=RefinementConfig, description="""
        Grasp energy-based refinement (paper Sec. 3.3).""")
    max_points: int = setting(2048, low=32, high=100000, description="""
        Object points the model and refinement see (farthest point sampling).""")
    cpu_threads: int = setting(1, low=0, high=256, description="""
        Torch intra-op threads during a request on CPU (restored afterwards; 0 = leave torch's
        setting). The request's tensors are small: on a busy 2-core CPU extra threads cost more
        in synchronisation than they save.""")
    placement_contact_offset_m: float = setting(0.01, low=0.0, high=0.1, unit='m', description="""
        Refinement-only path: target profile = max(placed profile - offset, 0).""")
    placement_finger_flex: float = setting(0.25, low=0.0, high=1.0, description="""
        Refinement-only path: finger flexion of the placed hand (0 flat, 1 fist).""")
    pre_grasp_retreat_m: float = setting(
        0.10, low=PRE_GRASP_RETREAT_RANGE[0], high=PRE_GRASP_RETREAT_RANGE[1], unit='m',
        description="""Pre-grasp for execution: the wrist retracted along -d (the achieved hand
        direction) by this distance, with an opened hand (core.pipeline.pregrasp).""")
    support_plane_threshold_m: float = setting(0.005, low=0.0, high=0.05, open_low=True, unit='m',
                                               description="""
        Support plane: points at most this high above it are the table (dropped from the
        object); also the inlier band of support_plane 'auto' (RANSAC).""")
    view_denoise_iterations: int = setting(2, low=0, high=10, description="""
        Single views (a viewpoint and no normals): the points are smoothed along their view
        rays this many times before their normals are estimated (each moved onto the
        least-squares plane of its 16 nearest neighbours; core.geometry.denoise_along_rays),
        since a depth camera's noise lies along the ray; 0: off.""")
    view_completion: str = setting('mirror', choices=VIEW_COMPLETIONS, description="""
        Single views (a viewpoint and no normals): 'mirror' adds the plausible hidden back (the
        observed points mirrored about the object's centre plane) to the cloud the model and
        the refinement see; 'none': the observed surface only (core.pipeline.scene).""")
    view_completion_margin_m: float = setting(0.006, low=0.0, high=0.02, unit='m',
                                              description="""
        The mirrored back is moved this much further from the sensor (a thicker,
        penetration-safe estimate). 6 mm since the centre plane is found on world-horizontal
        slices (issue 13 single-view protocol: Pen 1 cm 3.3 -> 2.3 %, F-Con 98.1 -> 98.6 %;
        3 mm let fingers into the hidden back, 9 mm put a published grasp 25 mm deep;
        BENCHMARKS.md, "Direction term and the single-view centre").""")
    candidate_pool: int = setting(2, low=1, high=8, description="""
        Draw this many times num_samples candidates and refine the num_samples whose hand and
        forearm reach least below the support plane (when one is given), then least deep into
        the object (candidate_pool_rank) (1: off; sampling time grows with it).""")
    candidate_pool_table: int = setting(4, low=1, high=8, description="""
        The candidate pool of requests with a support plane (replaces candidate_pool there):
        the model knows nothing of the table, so more of its candidates put fingers through
        it, and the refinement then lifts the whole hand away from the requested root
        distance (issue 13 single-view protocol, pool 2 -> 4: r-Dist 16.8 -> 15.3 mm, Pen 5 mm
        12.9 -> 12.0 %, deepest published grasp 8.8 -> 5.3 mm; BENCHMARKS.md, "Candidate pool
        with a table"). Sampling time grows with it.""")
    candidate_pool_table_step_m: float = setting(0.01, low=1e-4, high=0.1, unit='m', description="""
        With a support plane the pool first orders the candidates by how far hand and forearm
        reach below it, in steps of this: candidates within one step tie and the least deep
        in the object win (the refinement lifts, tilts or curls a shallow reach through the
        table, not a hand deep in the object). Issue 13 single-view protocol, 0.1 mm -> 1 cm:
        r-Dist 10.0 -> 9.7 mm, published grasps deeper than 5 mm 5 -> 3 of 72, their mean depth
        1.04 -> 0.81 mm; BENCHMARKS.md, "Curled fingers instead of a lifted wrist").""")
    candidate_pool_scope: str = setting('all', choices=POOL_SCOPES, description="""
        Which requests draw the candidate pool: 'all' (default; complete clouds too, issue 14:
        the refined grasps held better and penetrated less) or 'support_plane' (only requests
        with a table).""")
    candidate_pool_rank: str = setting('depth', choices=POOL_RANKS, description="""
        After the table, the pool prefers: 'depth' the least deep candidates; 'wrench' those
        not deeper than 1 cm, then the most stable intended contacts (Ferrari-Canny epsilon).""")
    min_table_clearance_m: float = setting(-0.005, low=-0.1, high=0.1, unit='m', description="""
        With a support plane, the best grasp is one whose hand and forearm stay at least this
        high above the plane (table_clearance), when any does.""")
    robot_hand: str = setting('none', kind='path', description="""
        Robot hand the human grasps are retargeted to and refined for against the object:
        'none' (default), 'allegro_right', 'fourier_right', 'allegro_left' (left requests), a
        retargeting spec .json, or a .urdf with its spec '<name>.retarget.json' beside it
        (core.robot.spec). A robot hand serves only requests of its own hand_side.""")

    def __post_init__(self):
        validate(self)
        from dcgrasp_ros.core.pipeline.robot_stage import check_robot_hand_value
        check_robot_hand_value(self.robot_hand)
