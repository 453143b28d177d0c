"""The ROS-free grasp pipeline: object cloud + controls -> refined grasps (paper Fig. 2).

:meth:`GraspPipeline.generate` runs, for one request, five named steps:

1. **preprocess** (:mod:`.preprocess`): validate the request; ``geometry.clean_cloud``;
   normals estimated when missing (``geometry.estimate_normals``); farthest-point downsampling
   to ``max_points``; the cloud is centred at its bounding-box centre (the object-centric frame
   of the model and the BPS); missing controls are sampled (see :class:`GraspRequest`).
2. **candidates** (:mod:`.candidates`): N candidates ``(D_hat, gamma_hat, theta_hat)`` from a
   :class:`CandidateSource`: the diffusion sampler (3-branch guidance, DDIM) when a checkpoint
   is available (``generator = "diffusion"``); otherwise the refinement-only path
   (``generator = "placement"``): ``placement.place_hand`` candidates, and as target profile
   the placed hand's own profile pulled towards contact,
   ``D_hat = max(D_placed - placement_contact_offset_m, 0)``.
3. **refinement** (paper Sec. 3.3, ``refinement.refine``): target profile = the generated
   profile, target root distance = the requested one.
4. **metrics** per grasp (:class:`GraspQuality`, names :data:`METRIC_KEYS`, from
   ``core.metrics.quality``) and the best grasp (see :func:`select_best`).
5. **result**: a :class:`GraspResult`.

Everything in :class:`GraspResult` is in the caller's cloud frame (the internal centring is
undone), numpy float32, metres / radians.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from dcgrasp_ros.core.common.constants import JOINT_NAMES, KEYPOINT_NAMES, NUM_JOINTS
from dcgrasp_ros.core.common.progress import ProgressFn, notify
from dcgrasp_ros.core.diffusion.checkpoint import resolve_checkpoint
from dcgrasp_ros.core.hand import conventions
from dcgrasp_ros.core.hand.model import HandOutput, hand_direction, load_hand_model
from dcgrasp_ros.core.metrics.measures import CloudDistance
from dcgrasp_ros.core.metrics.quality import (
    CONTACT_THRESHOLD_M,
    METRIC_KEYS,
    GraspQuality,
    grasp_qualities,
    measure_grasps,
)
from dcgrasp_ros.core.pipeline.candidates import (
    Candidates,
    CandidateSource,
    DiffusionCandidates,
    PlacementCandidates,
    pooled_candidates,
)
from dcgrasp_ros.core.pipeline.config import (
    DEFAULT_CHECKPOINT,
    MAX_ABS_BETA,
    MAX_SAMPLES,
    NO_CHECKPOINT,
    ROOT_DISTANCE_RANGE,
    SAMPLED_ROOT_DISTANCE_RANGE,
    GraspRequest,
    PipelineConfig,
)
from dcgrasp_ros.core.pipeline import handedness
from dcgrasp_ros.core.pipeline.pregrasp import PreGrasp, pre_grasps
from dcgrasp_ros.core.pipeline.selection import select_best
from dcgrasp_ros.core.pipeline.scene import (
    NO_SCENE,
    Scene,
    complete_view,
    direction_warning,
    prepare_scene,
    scene_view,
    shift_plane,
    table_clearances,
)
from dcgrasp_ros.core.pipeline.preprocess import (
    Controls,
    ObjectCloud,
    draw_controls,
    prepare_cloud,
    request_seed,
)
from dcgrasp_ros.core.refinement.config import RefinementConfig
from dcgrasp_ros.core.pipeline.robot_stage import ROBOT_HAND_NONE, RobotStage
from dcgrasp_ros.core.robot.grasps import RobotGrasps
from dcgrasp_ros.core.refinement.refine import RefinementResult, refine

__all__ = ['GraspRequest', 'PipelineConfig', 'GraspResult', 'GraspPipeline', 'GraspQuality', 'request_cloud',
           'to_npz_dict', 'select_best', 'DEFAULT_CHECKPOINT', 'METRIC_KEYS', 'ROOT_DISTANCE_RANGE',
           'SAMPLED_ROOT_DISTANCE_RANGE', 'MAX_ABS_BETA', 'MAX_SAMPLES', 'NO_CHECKPOINT',
           'CONTACT_THRESHOLD_M', 'joint_position_names', 'NPZ_KEYS', 'PRE_GRASP_NPZ_KEYS',
           'HAND_CONVENTION_NPZ_KEYS', 'SCENE_NPZ_KEYS', 'scene_arrays', 'ROBOT_NPZ_KEYS',
           'robot_arrays']

PRE_GRASP_NPZ_KEYS = ('pre_grasp_translation', 'pre_grasp_pose', 'pre_grasp_root',
                      'pre_grasp_joint_positions', 'pre_grasp_clearance_m', 'pre_grasp_clear',
                      'pre_grasp_retreat_m')
"""The pre-grasp arrays of :func:`to_npz_dict` (written when the result has a pre-grasp)."""
HAND_CONVENTION_NPZ_KEYS = ('keypoint_names', 'keypoint_names_mediapipe', *conventions.CONVENTION_KEYS,
                            'hand_length_m')
SCENE_NPZ_KEYS = ('viewpoint', 'support_plane', 'support_plane_mode', 'table_clearance',
                  'warnings')
"""The scene of :func:`to_npz_dict` (:mod:`.scene`): NaN arrays when absent, warnings (W,)."""
"""The human-hand conventions of :func:`to_npz_dict` (``core.hand.conventions``); ``hand_length_m``
is written when the result has it."""
NPZ_KEYS = ('hand_vertices', 'init_hand_vertices', 'hand_faces', 'root', 'direction',
            'direction_vertex_ids', 'translation', 'pose', 'shape', 'joint_names',
            'joint_position_names', 'joint_positions', 'distance_profile', 'profile_vertex_ids',
            'requested_direction', 'requested_root_distance', 'keypoints', 'init_translation',
            'init_pose', 'best_index', 'generator', 'seed', *PRE_GRASP_NPZ_KEYS,
            *HAND_CONVENTION_NPZ_KEYS, *SCENE_NPZ_KEYS, 'hand_side')
"""Keys written by :func:`to_npz_dict` (plus ``metric_<name> (N,)`` and ``timing_<stage>``)."""
ROBOT_NPZ_KEYS = ('robot_hand', 'robot_joint_names', 'robot_joint_positions', 'robot_base_pose',
                  'robot_hand_vertices', 'robot_hand_faces', 'robot_fingertip_names',
                  'robot_fingertips')
"""The robot-hand arrays of :func:`to_npz_dict`, written only when the result has robot grasps
(``PipelineConfig.robot_hand``; :class:`RobotGrasps`): the hand's name or URDF path, URDF joint
names ``(J,)``, joint positions ``(N, J)``, the root link's pose ``(N, 4, 4)``, the posed merged
collision mesh ``(N, V, 3)`` with its faces ``(F, 3)``, fingertip link names ``(T,)`` and
positions ``(N, T, 3)``; plus ``robot_metric_<name> (N,)`` for every robot metric."""


def joint_position_names() -> tuple[str, ...]:
    """Names of the ``joint_positions`` columns: ``<joint>_x/_y/_z`` for the 16 joints in MANO
    order, i.e. ``joint_positions = pose.reshape(N, 48)`` (axis-angle components, radians;
    column 0-2 the global orientation, the rest the local joint rotations)."""
    return tuple(f'{n}_{a}' for n in JOINT_NAMES for a in 'xyz')


# --------------------------------------------------------------------------------------------
# result


@dataclass
class GraspResult:
    """N grasps for one request, in the caller's cloud frame (numpy, metres / radians).

    Arrays: ``hand_vertices`` / ``init_hand_vertices (N, S, 3)`` (refined / candidates),
    ``hand_faces (F, 3)``, ``root (N, 3)`` (joint 0), ``direction (N, 3)`` (achieved),
    ``translation (N, 3)``, ``pose (N, 16, 3)`` (axis-angle, pose[:, 0] global),
    ``shape (N, 10)``, ``joint_positions (N, 48)`` (= pose flattened, column names
    ``joint_position_names``), ``keypoints (N, 21, 3)``, ``distance_profile (N, k)`` (the
    generated target profile), ``requested_direction (3,)``, ``requested_root_distance``.
    Pre-grasps (:mod:`.pregrasp`; None on records built without one): ``pre_grasp_translation
    / pre_grasp_root (N, 3)``, ``pre_grasp_pose (N, 16, 3)``, ``pre_grasp_joint_positions
    (N, 48)``, ``pre_grasp_clearance_m (N,)``, ``pre_grasp_clear (N,)`` bool and
    ``pre_grasp_retreat_m``.
    ``sampled_controls``: the controls that were drawn (and the seed); ``metrics``: one
    :class:`GraspQuality` per grasp (names :data:`METRIC_KEYS`); ``timings`` seconds per stage.
    """

    hand_vertices: np.ndarray
    init_hand_vertices: np.ndarray
    hand_faces: np.ndarray
    root: np.ndarray
    direction: np.ndarray
    translation: np.ndarray
    pose: np.ndarray
    shape: np.ndarray
    joint_positions: np.ndarray
    keypoints: np.ndarray
    distance_profile: np.ndarray
    requested_direction: np.ndarray
    requested_root_distance: float
    sampled_controls: dict
    metrics: list[GraspQuality]
    best_index: int
    timings: dict
    generator: str = 'placement'
    """'diffusion' (sampler candidates) or 'placement' (refinement-only path)."""
    init_translation: np.ndarray | None = None
    init_pose: np.ndarray | None = None
    joint_names: tuple = JOINT_NAMES
    joint_position_names: tuple = field(default_factory=joint_position_names)
    direction_vertex_ids: np.ndarray | None = None
    profile_vertex_ids: np.ndarray | None = None
    seed: int = 0
    pre_grasp_translation: np.ndarray | None = None
    pre_grasp_pose: np.ndarray | None = None
    pre_grasp_root: np.ndarray | None = None
    pre_grasp_joint_positions: np.ndarray | None = None
    pre_grasp_clearance_m: np.ndarray | None = None
    pre_grasp_clear: np.ndarray | None = None
    pre_grasp_retreat_m: float | None = None
    hand_length_m: np.ndarray | None = None
    """(N,) rest-hand wrist -> middle fingertip, metres (``core.hand.conventions``)."""
    viewpoint: np.ndarray | None = None
    """(3,) the sensor position used (NaN: none; :mod:`.scene`)."""
    support_plane: np.ndarray | None = None
    """(4,) the support plane used, unit normal away from the table (NaN: none)."""
    support_plane_mode: str = 'none'
    """'none', 'given' or 'auto' (detected)."""
    table_clearance: np.ndarray | None = None
    """(N,) lowest signed height of hand and forearm above the support plane, metres (NaN:
    no plane)."""
    robot: RobotGrasps | None = None
    """The robot-hand grasps (``PipelineConfig.robot_hand``; ``core.robot.grasps``), or None."""
    hand_side: str = 'right'
    """'right' or 'left' (``GraspRequest.hand_side``)."""
    warnings: list = field(default_factory=list)
    """Problems of the request the grasps could not fix, e.g. a direction that only reaches
    the object through the table (``<code>: <text>`` strings)."""


ROOT_DISTANCE_WARNING_M = 0.02
"""The best grasp's wrist further than this from the requested root distance is reported in
the result's ``warnings`` (``root_distance_not_kept``)."""


def root_distance_warning(quality: GraspQuality, requested: float) -> str | None:
    """A warning when the best grasp's achieved root distance is more than
    :data:`ROOT_DISTANCE_WARNING_M` off the request: the refinement gave up the requested
    distance to clear the object or the table (e.g. fingers that would have gone through a
    flat object lying on the table, or a single view's hidden side). The test reads the grasp's
    own ``root_distance_error_m`` (measured against the requested distance). None otherwise."""
    error, achieved = float(quality.root_distance_error_m), float(quality.root_distance_m)
    if not math.isfinite(error) or error <= ROOT_DISTANCE_WARNING_M:
        return None
    return (f'root_distance_not_kept: the best grasp\'s wrist is {achieved:.3f} m from the object '
            f'against the requested {float(requested):.3f} m (moved to clear the object or the '
            f'support plane); its metrics say how well it holds')


def _np32(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy().astype(np.float32)


# --------------------------------------------------------------------------------------------


def request_cloud(points, normals, request: GraspRequest, config: PipelineConfig, seed: int,
                  dtype: torch.dtype, device: torch.device) -> tuple[ObjectCloud, Scene]:
    """Step 1 of a request: the scene (``scene.prepare_scene``: table points dropped, normals of
    a view estimated from the viewpoint; ``complete_view`` with ``view_completion='mirror'``)
    when the request has a viewpoint or a support plane, then ``preprocess.prepare_cloud``;
    the cloud carries the support plane in its centred frame and whether it is a single view.
    The training's scene views (``training.scene_views``) go through this function too."""
    scene = NO_SCENE
    if request.viewpoint is not None or request.support_plane is not None:
        points, normals, scene = prepare_scene(points, normals, request,
                                               config.support_plane_threshold_m, seed,
                                               config.max_points, config.view_denoise_iterations)
        if config.view_completion == 'mirror':
            points, normals, scene = complete_view(points, normals, scene,
                                                   config.view_completion_margin_m)
    cloud = prepare_cloud(points, normals, config.max_points, seed, dtype, device)
    plane = None if scene.plane is None else shift_plane(scene.plane, cloud.centre)
    return replace(cloud, support_plane=plane, single_view=scene.single_view), scene


class GraspPipeline:
    """Object cloud + controls -> N refined grasps. See the module docstring."""

    def __init__(self, config: PipelineConfig | None = None):
        config = PipelineConfig() if config is None else config
        if not isinstance(config, PipelineConfig):
            raise ValueError(f'config must be a PipelineConfig, got {type(config).__name__}')
        self.config = config
        self.device = torch.device(config.device)
        if self.device.type == 'cuda' and not torch.cuda.is_available():
            raise ValueError(f"device={config.device!r} but CUDA is not available; use 'cpu'")
        self.hand = load_hand_model(config.hand_model, device=self.device)
        self.checkpoint_path = resolve_checkpoint(config.checkpoint)
        self.source: CandidateSource
        if self.checkpoint_path is not None:
            self.source = DiffusionCandidates.from_checkpoint(self.checkpoint_path, self.hand,
                                                              self.device, config)
        else:
            self.source = PlacementCandidates(self.hand, config)
        self._robot_stages: dict[str, RobotStage] = {}
        self._warm_up()

    @property
    def generator_name(self) -> str:
        """'diffusion' or 'placement': where the candidates come from."""
        return self.source.name

    @property
    def sampler(self):
        """The diffusion sampler, or None on the refinement-only path."""
        return getattr(self.source, 'sampler', None)

    # -- configuration ----------------------------------------------------------------------
    def update_config(self, config: PipelineConfig) -> None:
        """Apply a new config whose checkpoint, hand model and device are unchanged."""
        if not isinstance(config, PipelineConfig):
            raise ValueError(f'config must be a PipelineConfig, got {type(config).__name__}')
        for name in ('checkpoint', 'hand_model', 'device'):
            if getattr(config, name) != getattr(self.config, name):
                raise ValueError(f'{name} cannot change on a running pipeline '
                                 f'({getattr(self.config, name)!r} -> {getattr(config, name)!r}); '
                                 f'build a new GraspPipeline')
        self.config = config
        self.source.config = config

    def _warm_up(self) -> None:
        """One small request on a synthetic sphere: loads kernels, caches and the model (a
        request of the robot hand's side, so that its robot stage warms up too)."""
        rng = np.random.default_rng(0)
        n = rng.normal(size=(256, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        pts = 0.04 * n
        side = handedness.robot_hand_side(self.config.robot_hand) or 'right'
        self.generate(pts, n, GraspRequest(direction=(1.0, 0.0, 0.0), root_distance=0.08,
                                           num_samples=1, seed=0, hand_side=side),
                      _refine_iterations=2)

    # -- generation -------------------------------------------------------------------------
    def generate(self, points, normals, request: GraspRequest, *,
                 progress: ProgressFn | None = None,
                 _refine_iterations: int | None = None,
                 _mirrored_left: bool = False) -> GraspResult:
        """Grasps for ``points (P, 3)`` (+ ``normals (P, 3)`` or None) and ``request``.

        ``progress(stage, fraction)`` is called at the start of every stage (see
        ``common.progress.STAGES``), after every DDIM step and every refinement iteration; a
        ``common.progress.Cancelled`` raised by it stops the request and propagates.
        ValueError when the request's hand side is not the robot hand's
        (``handedness.check_robot_hand``). ``_mirrored_left``: the mirrored request of a left
        one (``handedness.generate_left``; its robot stage runs on the left grasps)."""
        if isinstance(request, GraspRequest) and not _mirrored_left:
            if request.hand_side == 'left':           # generate_left checks the robot hand's side
                return handedness.generate_left(self, points, normals, request, progress=progress,
                                                _refine_iterations=_refine_iterations)
            handedness.check_robot_hand(self.config.robot_hand, request.hand_side)
        threads = torch.get_num_threads()
        n = self.config.cpu_threads
        limit = n > 0 and self.device.type == 'cpu' and n != threads
        if limit:
            torch.set_num_threads(n)
        try:
            return self._generate(points, normals, request, _refine_iterations, progress,
                                  _mirrored_left)
        finally:
            if limit:
                torch.set_num_threads(threads)

    def _generate(self, points, normals, request, refine_iterations, progress,
                  mirrored_left: bool = False) -> GraspResult:
        """preprocess -> candidates -> refine -> metrics -> select -> result, timed."""
        t_start = time.perf_counter()
        notify(progress, 'preprocess', 0.0)
        if not isinstance(request, GraspRequest):
            raise ValueError(f'request must be a GraspRequest, got {type(request).__name__}')
        seed = request_seed(request)
        cloud, scene = request_cloud(points, normals, request, self.config, seed, self.hand.dtype,
                                     self.device)
        controls = draw_controls(request, seed, self.hand.dtype, self.device)
        plane = cloud.support_plane
        gen = torch.Generator().manual_seed(seed)
        view = scene_view(scene, cloud.points, cloud.centre, plane)       # None: complete cloud
        t_pre = time.perf_counter()
        notify(progress, 'sampling', 0.0)
        rcfg = self._refinement_config(refine_iterations, single_view=view is not None)
        cand = pooled_candidates(self.source, self.hand, cloud, controls, gen,
                                 self.config.candidate_pool if plane is None
                                 else self.config.candidate_pool_table,
                                 self.config.min_table_clearance_m,
                                 rcfg.forearm_length_m, rcfg.forearm_radius_m, rcfg.tau_col,
                                 progress, scope=self.config.candidate_pool_scope,
                                 rank=self.config.candidate_pool_rank,
                                 contact_target_m=rcfg.contact_target_m,
                                 table_step_m=self.config.candidate_pool_table_step_m)
        t_samp = time.perf_counter()
        res = refine(self.hand, cand.translation, cand.pose, controls.shape, cand.target_profile,
                     controls.root_distance, cloud.points, cloud.normals, config=rcfg,
                     generator=gen, points_fps_ordered=cloud.fps_ordered, progress=progress,
                     support_plane=plane, viewpoint=view, target_direction=controls.direction)
        t_ref = time.perf_counter()
        notify(progress, 'metrics', 0.0)
        final, init, metrics = self._metrics(cand, res, controls, cloud, view)
        clearance = table_clearances(final.vertices, final.joints, plane, rcfg.forearm_length_m,
                                     rcfg.forearm_radius_m)                     # (N,) metres
        best = select_best(metrics, rcfg.tau_col, None if plane is None else clearance,
                           self.config.min_table_clearance_m)
        pre = pre_grasps(self.hand, res.translation, res.pose, controls.shape,
                         hand_direction(final.vertices, self.hand), cloud.points, cloud.normals,
                         self.config.pre_grasp_retreat_m)
        t_met = time.perf_counter()
        result = self._result(cloud, controls, cand, res, final, init, metrics, best, seed, pre)
        self._scene_fields(result, scene, cloud, controls, plane, clearance)
        t_robot = time.perf_counter()
        if self.config.robot_hand != ROBOT_HAND_NONE:
            result.robot = self.robot_stage().for_pipeline(result, cloud.points + torch.as_tensor(
                cloud.centre, dtype=cloud.points.dtype, device=cloud.points.device), cloud.normals,
                mirrored_left)
        t_end = time.perf_counter()
        result.timings = {'preprocess_s': t_pre - t_start, 'sampling_s': t_samp - t_pre,
                          'refinement_s': t_ref - t_samp, 'metrics_s': t_met - t_ref,
                          'total_s': t_end - t_start}
        if result.robot is not None:
            result.timings['robot_s'] = t_end - t_robot
        return result

    def robot_stage(self) -> RobotStage:
        """The :class:`RobotStage` of ``config.robot_hand`` (built on first use, then cached
        per robot hand)."""
        name = self.config.robot_hand
        if name not in self._robot_stages:
            self._robot_stages[name] = RobotStage(name, self.hand)
        return self._robot_stages[name]

    def _scene_fields(self, result: 'GraspResult', scene: Scene, cloud: ObjectCloud,
                      controls: Controls, plane, clearance: torch.Tensor) -> None:
        """The result's viewpoint, support plane (caller's frame), table clearances and
        warnings (:mod:`.scene`)."""
        rcfg, tol = self.config.refinement, self.config.min_table_clearance_m
        warnings = list(scene.warnings)
        through = direction_warning(controls.requested_direction,
                                    controls.requested_root_distance,
                                    cloud.points.detach().cpu().double().numpy(), plane,
                                    rcfg.forearm_length_m, rcfg.forearm_radius_m, -tol)
        if through is not None:
            warnings.append(through)
        lowest = float(clearance[result.best_index]) if plane is not None else math.nan
        if lowest < tol:
            warnings.append(f'all_grasps_below_support_plane: no grasp keeps its hand and forearm '
                            f'within {-tol:.3f} m of the support plane; the best one reaches '
                            f'{-lowest:.3f} m below it')
        kept = root_distance_warning(result.metrics[result.best_index], controls.requested_root_distance)
        if kept is not None:
            warnings.append(kept)
        nan = np.float32(np.nan)
        result.viewpoint = (np.full(3, nan) if scene.viewpoint is None
                            else scene.viewpoint.astype(np.float32))
        result.support_plane = (np.full(4, nan) if scene.plane is None
                                else scene.plane.astype(np.float32))
        result.support_plane_mode = scene.mode
        result.table_clearance = _np32(clearance)
        result.warnings = warnings

    def _refinement_config(self, iterations: int | None, single_view: bool = False) -> RefinementConfig:
        """The config's refinement settings (a single view's: ``for_single_view``), or a short
        run of ``iterations`` (warm-up)."""
        rcfg = self.config.refinement
        if iterations is not None:
            return rcfg.replace(iterations=iterations, min_iterations=0)
        return rcfg.for_single_view() if single_view else rcfg

    def _metrics(self, cand: Candidates, res: RefinementResult, controls: Controls,
                 cloud: ObjectCloud, view=None) -> tuple[HandOutput, HandOutput, list[GraspQuality]]:
        """The refined and the candidate hands (one batched forward) and the per-grasp
        metrics of both (:func:`core.metrics.quality.measure_grasps`; ``view``: the single
        view's ``ViewRays`` or None)."""
        n = cand.translation.shape[0]

        def both(a, b):
            return torch.cat([a, b])
        with torch.no_grad():
            out = self.hand(both(res.translation, cand.translation), both(res.pose, cand.pose),
                            both(controls.shape, controls.shape))
        cols = measure_grasps(out.vertices, out.joints[:, 0], self.hand,
                              both(cand.target_profile, cand.target_profile),
                              both(controls.direction, controls.direction),
                              both(controls.root_distance, controls.root_distance),
                              CloudDistance(cloud.points, cloud.normals),
                              both(res.max_penetration_m, res.initial_max_penetration_m),
                              delta=self.config.refinement.delta, view=view,
                              margin_m=self.config.refinement.hidden_margin_m)
        halves = [HandOutput(vertices=out.vertices[sl], normals=out.normals[sl],
                             joints=out.joints[sl], keypoints=out.keypoints[sl])
                  for sl in (slice(None, n), slice(n, None))]
        metrics = grasp_qualities({k: v[:n] for k, v in cols.items()},
                                  {k: v[n:] for k, v in cols.items()}, res.failed, res.converged)
        return halves[0], halves[1], metrics

    def _result(self, cloud: ObjectCloud, controls: Controls, cand: Candidates,
                res: RefinementResult, final: HandOutput, init: HandOutput,
                metrics: list[GraspQuality], best: int, seed: int, pre: PreGrasp) -> GraspResult:
        """The :class:`GraspResult` in the caller's frame (the centring undone)."""
        hand = self.hand
        c = torch.as_tensor(cloud.centre, dtype=hand.dtype, device=self.device)
        n = res.translation.shape[0]
        return GraspResult(
            hand_vertices=_np32(final.vertices + c),
            init_hand_vertices=_np32(init.vertices + c),
            hand_faces=hand.faces.detach().cpu().numpy().astype(np.int64),
            root=_np32(final.joints[:, 0] + c),
            direction=_np32(hand_direction(final.vertices, hand)),
            translation=_np32(res.translation + c),
            pose=_np32(res.pose),
            shape=_np32(controls.shape),
            joint_positions=_np32(res.pose.reshape(n, NUM_JOINTS * 3)),
            keypoints=_np32(final.keypoints + c),
            distance_profile=_np32(cand.target_profile),
            requested_direction=controls.requested_direction.astype(np.float32),
            requested_root_distance=float(controls.requested_root_distance),
            sampled_controls=controls.sampled,
            metrics=metrics,
            best_index=int(best),
            timings={},
            generator=self.generator_name,
            init_translation=_np32(cand.translation + c),
            init_pose=_np32(cand.pose),
            joint_names=tuple(hand.joint_names),
            direction_vertex_ids=hand.direction_vertex_ids.cpu().numpy().astype(np.int64),
            profile_vertex_ids=hand.profile_vertex_ids.cpu().numpy().astype(np.int64),
            seed=seed,
            pre_grasp_translation=_np32(pre.translation + c),
            pre_grasp_pose=_np32(pre.pose),
            pre_grasp_root=_np32(pre.root + c),
            pre_grasp_joint_positions=_np32(pre.pose.reshape(n, NUM_JOINTS * 3)),
            pre_grasp_clearance_m=_np32(pre.clearance_m),
            pre_grasp_clear=pre.clear.cpu().numpy().astype(np.bool_),
            pre_grasp_retreat_m=pre.retreat_m,
            hand_length_m=_np32(conventions.hand_length_m(hand, controls.shape)),
        )

    @staticmethod
    def to_npz_dict(result: GraspResult) -> dict:
        """The CLI ``.npz`` content of a result (see :func:`to_npz_dict`)."""
        return to_npz_dict(result)


def scene_arrays(result: GraspResult) -> dict:
    """The :data:`SCENE_NPZ_KEYS` arrays of a result (NaN / 'none' / empty when it has no
    scene, e.g. a record built without one)."""
    n = len(result.translation)

    def nan_or(x, size):
        return np.full(size, np.nan, np.float32) if x is None else np.asarray(x, np.float32)
    return {'viewpoint': nan_or(result.viewpoint, 3),
            'support_plane': nan_or(result.support_plane, 4),
            'support_plane_mode': np.asarray(result.support_plane_mode, dtype=np.str_),
            'table_clearance': nan_or(result.table_clearance, n),
            'warnings': np.asarray([str(w) for w in result.warnings], dtype=np.str_).reshape(-1)}


def robot_arrays(robot: RobotGrasps) -> dict:
    """The :data:`ROBOT_NPZ_KEYS` arrays (and ``robot_metric_<name>``) of robot grasps."""
    out = {'robot_hand': np.asarray(str(robot.hand), dtype=np.str_),
           'robot_joint_names': np.asarray([str(n) for n in robot.joint_names], dtype=np.str_),
           'robot_joint_positions': np.asarray(robot.joint_positions, np.float32),
           'robot_base_pose': np.asarray(robot.base_pose, np.float32),
           'robot_hand_vertices': np.asarray(robot.vertices, np.float32),
           'robot_hand_faces': np.asarray(robot.faces, np.int64),
           'robot_fingertip_names': np.asarray([str(n) for n in robot.fingertip_names],
                                               dtype=np.str_),
           'robot_fingertips': np.asarray(robot.fingertips, np.float32)}
    for key in robot.metrics[0] if robot.metrics else ():
        vals = [row[key] for row in robot.metrics]
        dtype = np.bool_ if isinstance(vals[0], (bool, np.bool_)) else np.float32
        out[f'robot_metric_{key}'] = np.asarray(vals, dtype=dtype)
    return out


def to_npz_dict(result: GraspResult) -> dict:
    """Plain numeric / unicode arrays (no pickled objects) for ``numpy.savez``.

    Keys :data:`NPZ_KEYS`, plus ``metric_<name> (N,)`` for every metric, ``timing_<stage>``
    scalars, ``sampled_<control>`` for the controls that were drawn and, with robot grasps,
    :data:`ROBOT_NPZ_KEYS` and ``robot_metric_<name> (N,)``. ``joint_names (16,)``
    are the hand's joints in MANO order; ``joint_positions (N, 48)`` is the flattened pose with
    column names ``joint_position_names (48,)``.
    """
    out = {
        'hand_vertices': np.asarray(result.hand_vertices, np.float32),
        'init_hand_vertices': np.asarray(result.init_hand_vertices, np.float32),
        'hand_faces': np.asarray(result.hand_faces, np.int64),
        'root': np.asarray(result.root, np.float32),
        'direction': np.asarray(result.direction, np.float32),
        'direction_vertex_ids': np.asarray(result.direction_vertex_ids, np.int64),
        'translation': np.asarray(result.translation, np.float32),
        'pose': np.asarray(result.pose, np.float32),
        'shape': np.asarray(result.shape, np.float32),
        'joint_names': np.asarray([str(n) for n in result.joint_names], dtype=np.str_),
        'joint_position_names': np.asarray([str(n) for n in result.joint_position_names],
                                           dtype=np.str_),
        'joint_positions': np.asarray(result.joint_positions, np.float32),
        'distance_profile': np.asarray(result.distance_profile, np.float32),
        'profile_vertex_ids': np.asarray(result.profile_vertex_ids, np.int64),
        'requested_direction': np.asarray(result.requested_direction, np.float32),
        'requested_root_distance': np.asarray(result.requested_root_distance, np.float32),
        'keypoints': np.asarray(result.keypoints, np.float32),
        'init_translation': np.asarray(result.init_translation, np.float32),
        'init_pose': np.asarray(result.init_pose, np.float32),
        'best_index': np.asarray(result.best_index, np.int64),
        'generator': np.asarray(result.generator, dtype=np.str_),
        'seed': np.asarray(result.seed, np.int64),
        'keypoint_names': np.asarray(KEYPOINT_NAMES, dtype=np.str_),
        'keypoint_names_mediapipe': np.asarray(conventions.MEDIAPIPE_KEYPOINT_NAMES, dtype=np.str_),
    }
    if result.hand_length_m is not None:
        out['hand_length_m'] = np.asarray(result.hand_length_m, np.float32)
    out.update(handedness.npz_fields(result))    # hand_side + that side's conventions
    out.update(scene_arrays(result))
    rows = [m.as_dict() for m in result.metrics]
    for key in rows[0] if rows else ():
        vals = [row[key] for row in rows]
        dtype = np.bool_ if isinstance(vals[0], (bool, np.bool_)) else np.float32
        out[f'metric_{key}'] = np.asarray(vals, dtype=dtype)
    if result.robot is not None:
        out.update(robot_arrays(result.robot))
    if result.pre_grasp_translation is not None:
        for key in PRE_GRASP_NPZ_KEYS:
            dtype = np.bool_ if key == 'pre_grasp_clear' else np.float32
            out[key] = np.asarray(getattr(result, key), dtype)
    for key, val in result.timings.items():
        out[f'timing_{key}'] = np.asarray(val, np.float64)
    for key, val in result.sampled_controls.items():
        if key != 'seed':
            out[f'sampled_{key}'] = np.asarray(val, np.float32)
    return out
