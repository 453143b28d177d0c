"""The single-view protocol (issue 13): what a robot's depth camera sees, scored against the
full true mesh.

Scene: each evaluation object (:mod:`.eval_objects`) stands on a table, the plane z = 0 of the
world frame, in its rest pose (lowest point on the table). A slab (smallest extent under a
quarter of the middle one: the smartphone) is stood on its long edge for the face-on view, so
that the camera faces its large flat face. The camera (:mod:`.camera`, 320 x 240 over 60 deg)
looks at the object's bounding-box centre from a distance drawn from U[0.4, 0.6] m per object
and view, at an azimuth drawn once per object (every view of an object shares it, so its
requests share their directions), at the view's elevation above the table (face-on: 0 deg, at
the height of the centre). Gaussian depth noise sigma along the ray; optionally a share of
table leftovers (table points around the object, as a segmentation keeps them).

Requests (the same per object for every view and for the full-surface row; same seeds):
directions in the world frame, with ``h`` the horizontal unit vector from the camera towards
the object: ``camera side`` (the hand comes from the camera, fingers pointing along ``h``),
``far side`` (from behind the object, along ``-h``: the contacts are on the hidden side),
``side`` (``h`` turned 90 deg about +z) -- all tilted ``tilt_deg`` downwards -- and ``top``
(straight down). Root distance and shape are drawn as :mod:`.plan` draws them. One request
per (object, direction) and view, ``samples_per_request`` grasps each.

Inputs: the full-surface row gives the pipeline the benchmark's cloud (``num_points`` surface
points with normals, object frame, :mod:`.clouds`); a single view gives the camera-frame cloud
without normals (the sensor at the origin). When :class:`GraspRequest` has ``viewpoint`` and
``support_plane`` fields, the view's viewpoint (the origin) and table plane are passed (the
full-surface row passes the plane only); otherwise the run says so in its notes.

Scoring: every grasp is mapped back to the object frame and measured by
:class:`.quality.Evaluator` against the full closed mesh (Pen, F-Con, r-Dist to the true
surface samples, Angle to the requested direction). The best grasp is the pipeline's
``best_index``. Table clearance: the lowest signed height above the table of the hand and of a
forearm capsule behind the wrist (:func:`table_clearance_m`, measured by the protocol against the
true table, whatever the pipeline reports about itself; its own ``table_clearance`` is kept in
the records beside it); below the table means lower than ``below_table_m``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import json
from pathlib import Path
import time
import traceback
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from dcgrasp_ros.core.geometry.camera import DepthView, Intrinsics, orbit_pose, plane_in_camera, render_view
from dcgrasp_ros.core.evaluation.clouds import EvalCloud, eval_cloud
from dcgrasp_ros.core.evaluation.eval_objects import EVAL_OBJECTS, TRAINING_LIKE, UNSEEN
from dcgrasp_ros.core.evaluation.plan import BenchmarkConfig, ControlSampling, Controls, Job, rng_for, \
    sample_controls, stream_seed
from dcgrasp_ros.core.evaluation.quality import Evaluator, job_record
from dcgrasp_ros.core.evaluation.records import jsonable, select, summarize_records

SCHEMA = 'dcgrasp-single-view/1'
TABLE_WORLD = (0.0, 0.0, 1.0, 0.0)
"""The table in the world frame: z = 0, normal up."""
FULL_SURFACE = 'full surface'
DIRECTIONS = ('camera side', 'far side', 'side', 'top')
SIDE_OF = {'camera side': 'camera', 'far side': 'hidden', 'side': 'side', 'top': 'top'}
SUMMARY_KEYS = ('pen_pct', 'pen_5mm_pct', 'fcon_pct', 'r_dist_mm', 'angle_deg', 'max_pen_mm')
"""The benchmark metric columns the protocol reports (records.METRICS keys)."""


@dataclass(frozen=True)
class ViewSpec:
    """One camera setting: elevation above the table (0: face-on), depth noise, leftovers."""

    elevation_deg: float
    noise_m: float = 0.0015
    table_fraction: float = 0.0

    def __post_init__(self):
        for name, high, unit in (('elevation_deg', 85.0, ' degrees'), ('noise_m', 0.02, ' m'),
                                 ('table_fraction', 0.5, '')):
            if not 0.0 <= float(getattr(self, name)) <= high:
                raise ValueError(f'ViewSpec.{name}={getattr(self, name)}: expected in [0, {high}]{unit}')

    @property
    def face_on(self) -> bool:
        return float(self.elevation_deg) == 0.0

    @property
    def label(self) -> str:
        return 'face-on' if self.face_on else f'{self.elevation_deg:g} deg'

    @property
    def key(self) -> str:
        return f'e{self.elevation_deg:g}/s{self.noise_m * 1000:g}mm/t{self.table_fraction * 100:g}%'


@dataclass(frozen=True)
class Condition:
    """A row of the comparison: a name and the views it pools."""

    name: str
    views: Tuple[ViewSpec, ...]


def _views(elevations, noise_m: float, table_fraction: float) -> Tuple[ViewSpec, ...]:
    return tuple(ViewSpec(float(e), noise_m, table_fraction) for e in elevations)


def default_conditions(elevations=(25.0, 40.0, 55.0, 0.0), others=(40.0,)) -> Tuple[Condition, ...]:
    """single view (sigma 1.5 mm) at every elevation; + 5 % table and sigma 3 mm at ``others``."""
    return (Condition('single view', _views(elevations, 0.0015, 0.0)),
            Condition('single view + 5 % table', _views(others, 0.0015, 0.05)),
            Condition('single view, sigma = 3 mm', _views(others, 0.003, 0.0)))


@dataclass(frozen=True)
class SingleViewConfig:
    preset: str = 'default'
    objects: Tuple[str, ...] = EVAL_OBJECTS
    scale: float = 1.0
    conditions: Tuple[Condition, ...] = field(default_factory=default_conditions)
    directions: Tuple[str, ...] = ('camera side', 'far side', 'top')
    tilt_deg: float = 30.0
    distance_range_m: Tuple[float, float] = (0.4, 0.6)
    intrinsics: Intrinsics = Intrinsics()
    table_margin_m: float = 0.03
    samples_per_request: int = 8
    num_points: int = 2048                 # the full-surface cloud; max_points of the pipeline
    controls: ControlSampling = ControlSampling()
    refinement_iterations: Optional[int] = None
    below_table_m: float = 0.005
    forearm_length_m: float = 0.25         # the forearm capsule of the below-table share
    forearm_radius_m: float = 0.035        # (RefinementConfig's defaults)
    rows: Tuple[str, ...] = ('GE-opt',)    # add 'Init' to measure the candidates too (slower)
    pass_viewpoint: bool = True            # give requests the viewpoint / the table plane when
    pass_plane: bool = True                # GraspRequest has the field (False: an ablation)
    pipeline_overrides: Tuple[Tuple[str, object], ...] = ()   # (PipelineConfig field, value), --set
    seed: int = 0

    def __post_init__(self):
        unknown = [o for o in self.objects if o not in EVAL_OBJECTS]
        if not self.objects or unknown:
            raise ValueError(f'SingleViewConfig.objects={self.objects!r}: expected names from {EVAL_OBJECTS}')
        bad = [d for d in self.directions if d not in DIRECTIONS]
        if not self.directions or bad:
            raise ValueError(f'SingleViewConfig.directions={self.directions!r}: expected names from {DIRECTIONS}')
        lo, hi = self.distance_range_m
        if not 0.1 <= lo <= hi <= 3.0:
            raise ValueError(f'SingleViewConfig.distance_range_m={self.distance_range_m}: expected 0.1 <= lo <= hi <= 3 m')
        if isinstance(self.samples_per_request, bool) or not 1 <= int(self.samples_per_request) <= 64:
            raise ValueError(f'SingleViewConfig.samples_per_request={self.samples_per_request}: expected 1..64')
        if not set(self.rows) <= {'Init', 'GE-opt'} or 'GE-opt' not in self.rows:
            raise ValueError(f"SingleViewConfig.rows={self.rows!r}: expected 'GE-opt' and optionally 'Init'")

    def bench_config(self) -> BenchmarkConfig:
        """The benchmark configuration the shared machinery (pipelines, Evaluator) reads."""
        return BenchmarkConfig(
            preset=f'single-view/{self.preset}',
            training_like=tuple(o for o in self.objects if o in TRAINING_LIKE),
            unseen=tuple(o for o in self.objects if o in UNSEEN),
            samples_per_request=int(self.samples_per_request), num_points=int(self.num_points),
            controls=self.controls, refinement_iterations=self.refinement_iterations,
            expensive_per_request=0, simulation=False, intersection_volume=False,
            time_budget_s=None, pipeline_overrides=tuple(self.pipeline_overrides), seed=int(self.seed))


def quick_single_view_config(seed: int = 0) -> SingleViewConfig:
    """Seconds to a minute: the mug, two directions (camera and far side), two views of the
    main condition and one of each other, 4 samples, 40 refinement iterations."""
    return SingleViewConfig(preset='quick', objects=('mug',), directions=('camera side', 'far side'),
                            conditions=default_conditions(elevations=(40.0, 0.0), others=(40.0,)),
                            samples_per_request=4, refinement_iterations=40, seed=seed)


# --------------------------------------------------------------------------------------
# the scene
# --------------------------------------------------------------------------------------
def rigid(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def apply(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The rigid transform ``T (4, 4)`` applied to points ``x (..., 3)``."""
    return np.asarray(x, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def resting_pose(mesh, stand: bool) -> Tuple[np.ndarray, Optional[float]]:
    """(T_world_object, face azimuth): the object on the table z = 0, lowest point on it.
    ``stand`` and a slab (smallest extent, along z, under a quarter of the middle one): stood
    on its long edge; the azimuth (deg) of its large face's outward normal, else None."""
    ext = np.asarray(mesh.extents, dtype=np.float64)
    R = np.eye(3)
    face_azimuth = None
    order = np.argsort(ext)                     # smallest, middle, largest
    if stand and order[0] == 2 and ext[2] < 0.25 * ext[order[1]]:
        a = np.eye(3)[int(order[2])]            # 90 deg about the long horizontal axis
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        R = np.eye(3) + K + K @ K                 # Rodrigues: sin = 1, 1 - cos = 1
        normal = R @ np.array([0.0, 0.0, 1.0])  # the large face now faces horizontally
        face_azimuth = float(np.degrees(np.arctan2(normal[1], normal[0])))
    lowest = float((np.asarray(mesh.vertices) @ R.T)[:, 2].min())
    return rigid(R, [0.0, 0.0, -lowest]), face_azimuth


def world_directions(azimuth_deg: float, tilt_deg: float) -> Dict[str, np.ndarray]:
    """The named request directions in the world frame (module docstring)."""
    az, tilt = np.radians(azimuth_deg), np.radians(tilt_deg)
    h = -np.array([np.cos(az), np.sin(az), 0.0])            # camera -> object, horizontal
    side = np.array([-h[1], h[0], 0.0])
    down = np.array([0.0, 0.0, -1.0])

    def tilted(v):
        return np.cos(tilt) * v + np.sin(tilt) * down
    return {'camera side': tilted(h), 'far side': tilted(-h), 'side': tilted(side), 'top': down}


@dataclass
class Scene:
    """One object of the protocol: its clouds and poses, built once per object."""

    name: str
    cloud: EvalCloud                      # full-surface cloud and the true mesh (object frame)
    azimuth_deg: float
    controls: Dict[str, Controls]         # direction name -> controls (object frame, rest pose)
    seeds: Dict[str, int]


def make_scene(cfg: SingleViewConfig, name: str) -> Scene:
    cloud = eval_cloud(name, cfg.scale, cfg.num_points, cfg.seed)
    az = float(rng_for(cfg.seed, 'single-view', 'azimuth', name).uniform(0.0, 360.0))
    T_wo, _ = resting_pose(cloud.mesh, stand=False)
    ctrl = sample_controls(len(cfg.directions), cfg.controls, rng_for(cfg.seed, 'single-view', 'controls', name))
    dirs = world_directions(az, cfg.tilt_deg)
    controls, seeds = {}, {}
    for d_name, c in zip(cfg.directions, ctrl):
        controls[d_name] = replace(c, direction=T_wo[:3, :3].T @ dirs[d_name])
        seeds[d_name] = stream_seed(cfg.seed, 'single-view', 'request', name, d_name)
    return Scene(name=name, cloud=cloud, azimuth_deg=az, controls=controls, seeds=seeds)


@dataclass
class ViewInput:
    """A view of a scene: the cloud the pipeline is given and the frames around it."""

    points: np.ndarray                    # (M, 3) the pipeline's input, its own frame
    normals: Optional[np.ndarray]
    to_object: np.ndarray                 # (4, 4) input frame -> object frame
    to_world: np.ndarray                  # (4, 4) input frame -> world (table z = 0)
    viewpoint: Optional[np.ndarray]       # (3,) input frame, None: a complete cloud
    plane: np.ndarray                     # (4,) the table in the input frame
    depth: Optional[DepthView] = None


def full_surface_input(scene: Scene) -> ViewInput:
    T_wo, _ = resting_pose(scene.cloud.mesh, stand=False)
    return ViewInput(points=scene.cloud.points, normals=scene.cloud.normals, to_object=np.eye(4),
                     to_world=T_wo, viewpoint=None, plane=plane_in_camera(TABLE_WORLD, T_wo))


def view_input(cfg: SingleViewConfig, scene: Scene, view: ViewSpec) -> ViewInput:
    """Render ``view`` of the scene's object on the table (seeded per object and view)."""
    mesh = scene.cloud.mesh
    T_wo, face_az = resting_pose(mesh, stand=view.face_on)
    world_mesh = mesh.copy()
    world_mesh.apply_transform(T_wo)
    rng = rng_for(cfg.seed, 'single-view', 'view', scene.name, view.key)
    dist = float(rng.uniform(*cfg.distance_range_m))
    az = face_az if face_az is not None else scene.azimuth_deg
    pose = orbit_pose(world_mesh.bounds.mean(0), dist, view.elevation_deg, az)
    dv = render_view(world_mesh, pose, rng, intrinsics=cfg.intrinsics, noise_m=view.noise_m,
                     table_plane_world=TABLE_WORLD, table_fraction=view.table_fraction,
                     table_margin_m=cfg.table_margin_m)
    return ViewInput(points=dv.points, normals=None, to_object=np.linalg.inv(T_wo) @ pose, to_world=pose,
                     viewpoint=dv.viewpoint, plane=dv.table_plane, depth=dv)


# --------------------------------------------------------------------------------------
# scoring
# --------------------------------------------------------------------------------------
@dataclass
class FramedResult:
    """A pipeline result read in the object frame by :class:`FrameEvaluator`: the stage
    arrays are mapped by ``to_object``; the global orientations are rotated with it."""

    result: Any
    to_object: np.ndarray

    @property
    def hand_faces(self):
        return self.result.hand_faces

    def _rotated(self, pose) -> np.ndarray:
        import torch
        from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix, matrix_to_axis_angle
        p = np.array(pose, dtype=np.float64)                                # (N, 16, 3)
        R = axis_angle_to_matrix(torch.from_numpy(p[:, 0]))                 # (N, 3, 3)
        p[:, 0] = matrix_to_axis_angle(torch.from_numpy(self.to_object[:3, :3]) @ R).numpy()
        return p

    @property
    def pose(self) -> np.ndarray:
        return self._rotated(self.result.pose)

    @property
    def init_pose(self) -> np.ndarray:
        return self._rotated(self.result.init_pose)


class FrameEvaluator(Evaluator):
    """The benchmark's Evaluator for results given in another frame (:class:`FramedResult`)."""

    def stage_arrays(self, result, stage: str) -> Dict[str, np.ndarray]:
        if not isinstance(result, FramedResult):
            return super().stage_arrays(result, stage)
        a = super().stage_arrays(result.result, stage)
        T = result.to_object
        return {'vertices': apply(T, a['vertices']), 'root': apply(T, a['root']),
                'direction': a['direction'] @ T[:3, :3].T}


def table_clearance_m(vertices: np.ndarray, joints: np.ndarray, plane: np.ndarray,
                      length_m: float, radius_m: float) -> np.ndarray:
    """Lowest signed height above ``plane (4,)`` of the hands ``vertices (N, S, 3)`` and of the
    forearm capsule behind the wrist (``geometry.plane.hand_forearm_clearance`` with the
    wrist -> middle-knuckle axis of ``joints (N, 16, 3)``) -> (N,) metres."""
    import torch
    from dcgrasp_ros.core.geometry.plane import forearm_axis, hand_forearm_clearance
    v = torch.as_tensor(np.asarray(vertices, dtype=np.float64))
    j = torch.as_tensor(np.asarray(joints, dtype=np.float64))
    return hand_forearm_clearance(v, j[:, 0], forearm_axis(j), np.asarray(plane, dtype=np.float64),
                                  float(length_m), float(radius_m)).numpy()


DEEP_MM = 10.0
"""A grasp is deep when its true maximum depth exceeds this (the benchmark's Pen 1 cm)."""


def self_report(quality, true_max_pen_mm) -> dict:
    """What the pipeline said about one grasp (its ``GraspQuality``) beside the truth: its
    plausible depth, whether it flagged the depth uncertain, its share of contacts on
    unobserved surface, whether it reported the grasp clean (neither ``failed`` nor
    ``penetration_uncertain``) and, as a share, whether a truly deep grasp was reported clean
    (``deep_reported_clean_pct``: the dishonest self-reports)."""
    get = lambda name, default: getattr(quality, name, default)  # noqa: E731
    clean = not bool(get('failed', False)) and not bool(get('penetration_uncertain', False))
    deep = true_max_pen_mm is not None and float(true_max_pen_mm) > DEEP_MM
    return {'reported_max_pen_mm': float(get('max_penetration_m', float('nan'))) * 1000.0,
            'reported_uncertain': bool(get('penetration_uncertain', False)),
            'reported_unobserved_share': float(get('unobserved_contact_share', 0.0)),
            'reported_clean': clean,
            'deep_reported_clean_pct': 100.0 if deep and clean else 0.0}


def request_fields() -> Tuple[bool, bool]:
    """Whether GraspRequest has (viewpoint, support_plane)."""
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    names = {f.name for f in fields(GraspRequest)}
    return 'viewpoint' in names, 'support_plane' in names


def make_request(controls_in: Controls, num_samples: int, seed: int, vi: ViewInput,
                 supports: Tuple[bool, bool]):
    """The GraspRequest of one view: the controls in the input frame, and the viewpoint and
    plane where GraspRequest has them."""
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    extra = {}
    if supports[0] and vi.viewpoint is not None:
        extra['viewpoint'] = np.asarray(vi.viewpoint, dtype=np.float64)
    if supports[1]:
        extra['support_plane'] = np.asarray(vi.plane, dtype=np.float64)
    return GraspRequest(direction=np.asarray(controls_in.direction, dtype=np.float64),
                        root_distance=float(controls_in.root_distance),
                        shape=np.asarray(controls_in.shape, dtype=np.float64),
                        num_samples=int(num_samples), seed=int(seed), **extra)


# --------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------
STAGE_OF = {'Init': 'init', 'GE-opt': 'final'}


@dataclass
class Unit:
    """One request of the protocol: a condition's view (None: full surface) and a direction."""

    condition: str
    view: Optional[ViewSpec]
    object: str
    direction: str


def plan_units(cfg: SingleViewConfig) -> List[Unit]:
    """Every request, object by object (each object's views rendered once)."""
    out = []
    for obj in cfg.objects:
        out.extend(Unit(FULL_SURFACE, None, obj, d) for d in cfg.directions)
        for cond in cfg.conditions:
            for view in cond.views:
                out.extend(Unit(cond.name, view, obj, d) for d in cfg.directions)
    return out


class SingleViewRun:
    """Runs the protocol with one warm pipeline; ``run()`` returns the result dict."""

    def __init__(self, cfg: SingleViewConfig, pipelines, *, log: Callable[[str], None] = print,
                 records_path: Optional[Path] = None):
        self.cfg = cfg
        self.records_path = records_path            # records appended as each request finishes
        self.bench = cfg.bench_config()
        self.pipelines = pipelines                  # evaluation.pipelines.PipelineSet
        self.evaluator = FrameEvaluator(self.bench)
        has = request_fields()
        self.supports = (has[0] and cfg.pass_viewpoint, has[1] and cfg.pass_plane)
        self.log = log
        self.errors: List[dict] = []
        self.notes: List[str] = []
        for ok, name, what in ((has[0], 'viewpoint', 'single views were run without the viewpoint'),
                               (has[1], 'support_plane', 'every request was run without the table plane')):
            self.notes.append(f'GraspRequest has no {name} field: {what}' if not ok else
                              f'{name} not passed (configuration): {what}' if not self.supports[name == 'support_plane']
                              else f'requests carried the {name}')

    def _clearance(self, result, vi: ViewInput) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """(N,) metres above the true table of the refined hands and forearms, measured by the
        protocol, and the pipeline's own ``table_clearance`` (None when it reports none)."""
        own = getattr(result, 'table_clearance', None)
        own = None if own is None else np.asarray(own, dtype=np.float64)
        joints = np.asarray(result.keypoints, dtype=np.float64)[:, :16]
        return table_clearance_m(np.asarray(result.hand_vertices, dtype=np.float64), joints, vi.plane,
                                 self.cfg.forearm_length_m, self.cfg.forearm_radius_m), own

    def run_unit(self, unit: Unit, scene: Scene, vi: ViewInput, index: int) -> List[dict]:
        """One request through the pipeline; its grasps measured in the object frame."""
        cfg = self.cfg
        pipe, _cfg, _ = self.pipelines.pipeline('ours')
        c_obj = scene.controls[unit.direction]
        c_in = replace(c_obj, direction=vi.to_object[:3, :3].T @ c_obj.direction)   # object -> input
        seed = scene.seeds[unit.direction]
        result = pipe.generate(vi.points, vi.normals,
                               make_request(c_in, cfg.samples_per_request, seed, vi, self.supports))
        if getattr(pipe, 'hand', None) is not None:
            self.evaluator.hand = pipe.hand
        job = Job(study='single_view', model='ours', object=unit.object, scale=float(cfg.scale), request=index,
                  controls=c_obj, num_samples=cfg.samples_per_request, seed=seed, variant=unit.condition)
        clearance, reported = self._clearance(result, vi)
        best = int(result.best_index)
        framed = FramedResult(result, vi.to_object)
        view = unit.view
        common = {'condition': unit.condition, 'direction_name': unit.direction, 'side': SIDE_OF[unit.direction],
                  'view': None if view is None else view.label,
                  'elevation_deg': None if view is None else view.elevation_deg,
                  'noise_mm': None if view is None else view.noise_m * 1000.0,
                  'table_fraction': None if view is None else view.table_fraction,
                  'cloud_points': int(vi.points.shape[0]),
                  'table_points': None if vi.depth is None else int(vi.depth.is_table.sum()),
                  'total_s': float(result.timings.get('total_s', float('nan')))}
        out = []
        for row in cfg.rows:
            mets, _ = self.evaluator.evaluate(framed, scene.cloud, c_obj, STAGE_OF[row], 0)
            for j, m in enumerate(mets):
                rec = job_record(job, row, j, m, self.bench)
                rec.update(common, best=j == best)
                if row == 'GE-opt':
                    rec.update(self_report(result.metrics[j], rec.get('max_pen_mm')))
                    rec.update(table_clearance_mm=float(clearance[j]) * 1000.0,
                               below_table_pct=100.0 if clearance[j] < -cfg.below_table_m else 0.0,
                               reported_clearance_mm=None if reported is None or not np.isfinite(reported[j])
                               else float(reported[j]) * 1000.0)
                out.append(rec)
        return out

    def _fail(self, unit: Unit, exc: Exception) -> None:
        self.errors.append({'condition': unit.condition, 'view': None if unit.view is None else unit.view.key,
                            'object': unit.object, 'direction': unit.direction,
                            'error': f'{type(exc).__name__}: {exc}', 'traceback': traceback.format_exc(limit=6)})
        self.log(f'[single-view] request failed ({unit.condition} {unit.object} {unit.direction}): '
                 f'{type(exc).__name__}: {exc}')

    def run_records(self) -> List[dict]:
        if self.records_path is not None:
            Path(self.records_path).write_text('')
        records: List[dict] = []
        scene: Optional[Scene] = None
        views: Dict[str, ViewInput] = {}
        units = plan_units(self.cfg)
        for i, unit in enumerate(units):
            if scene is None or scene.name != unit.object:
                scene, views = make_scene(self.cfg, unit.object), {}
                self.log(f'[single-view] {unit.object} ({i}/{len(units)} requests done)')
            key = FULL_SURFACE if unit.view is None else unit.view.key
            try:
                if key not in views:
                    views[key] = (full_surface_input(scene) if unit.view is None
                                  else view_input(self.cfg, scene, unit.view))
                recs = self.run_unit(unit, scene, views[key], self.cfg.directions.index(unit.direction))
                records.extend(recs)
                if self.records_path is not None:
                    with open(self.records_path, 'a') as f:
                        f.writelines(json.dumps(jsonable(r)) + '\n' for r in recs)
            except Exception as exc:  # one failing request must not lose the run
                self._fail(unit, exc)
        return records

    def run(self) -> Dict[str, Any]:
        t0 = time.perf_counter()
        records = self.run_records()
        for n in self.evaluator.notes:
            if n not in self.notes:
                self.notes.append(n)
        return {'schema': SCHEMA, 'records': records, 'summary': summarize_single_view(records, self.cfg),
                'errors': self.errors, 'notes': self.notes,
                'requests': {'viewpoint': self.supports[0], 'support_plane': self.supports[1]},
                'num_requests': len(plan_units(self.cfg)), 'quality_s': time.perf_counter() - t0}


# --------------------------------------------------------------------------------------
# summaries
# --------------------------------------------------------------------------------------
def _share(values) -> Optional[float]:
    a = np.array([v for v in values if v is not None], dtype=np.float64)
    return float(a.mean()) if a.size else None


def summarize_group(records: List[dict], below_table_m: float = 0.005) -> dict:
    """The protocol's numbers over a set of records: the metric summaries of the GE-opt (and
    Init) rows, the best grasps' true max depth, and the shares below the table."""
    ge = select(records, row='GE-opt')
    best = [r for r in ge if r.get('best')]
    depth = np.array([r['max_pen_mm'] for r in best if r.get('max_pen_mm') is not None], dtype=np.float64)
    out = {'grasps': len(ge), 'requests': len(best),
           'GE-opt': summarize_records(ge, SUMMARY_KEYS),
           'Init': summarize_records(select(records, row='Init'), SUMMARY_KEYS),
           'best_max_pen_mm': {'mean': float(depth.mean()) if depth.size else None,
                               'max': float(depth.max()) if depth.size else None,
                               'deeper_than_5mm_pct': float((depth > 5.0).mean() * 100) if depth.size else None},
           'samples_below_table_pct': _share(r.get('below_table_pct') for r in ge),
           'deep_reported_clean_pct': _share(r.get('deep_reported_clean_pct') for r in ge),
           'best_below_table_pct': _share(r.get('below_table_pct') for r in best),
           'below_table_m': below_table_m}
    return out


def summarize_single_view(records: List[dict], cfg: SingleViewConfig) -> dict:
    """Per condition; per condition and view; per condition and direction side."""
    conds = [FULL_SURFACE] + [c.name for c in cfg.conditions]
    out: Dict[str, Any] = {'conditions': {}, 'views': {}, 'sides': {}}
    for name in conds:
        rs = select(records, condition=name)
        out['conditions'][name] = summarize_group(rs, cfg.below_table_m)
        labels = sorted({r['view'] for r in rs if r.get('view')}, key=lambda v: (v == 'face-on', v))
        out['views'][name] = {v: summarize_group(select(rs, view=v), cfg.below_table_m) for v in labels}
        out['sides'][name] = {s: summarize_group(select(rs, side=s), cfg.below_table_m)
                              for s in dict.fromkeys(SIDE_OF[d] for d in cfg.directions)}
    return out
