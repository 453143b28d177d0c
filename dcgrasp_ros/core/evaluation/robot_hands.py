"""The robot-hand benchmark (issue 15): human grasps retargeted to robot hands, plain retargeting
against retargeting + refinement against the object, scored against the TRUE object mesh.

Protocol
--------
* Objects: the six evaluation objects (``eval_objects``) at ``scale`` (100 %), each as the
  benchmark feeds it (``clouds.eval_cloud``: ``num_points`` surface samples with normals).
* Requests: the benchmark's scale-study control streams and request seeds of that object and
  scale (``plan.sample_controls`` / ``plan.stream_seed`` with the keys of ``plan.plan_jobs``),
  ``requests_per_object`` requests of ``samples_per_request`` grasps, the default pipeline
  (shipped weights, ``robot_hand='none'``), so every hand of a side sees the same human
  grasps. A left robot hand (``RobotHandSpec.side``, e.g. ``allegro_left``) is measured on
  LEFT requests: the same control streams and seeds with ``hand_side='left'`` and the direction
  mirrored across x = 0 (:func:`left_request`; on a mirror-symmetric object the left grasps
  are exactly the mirror images of the right ones).
* Per robot hand and grasp, twice: plain retargeting (``RobotStage(..., refine=False)``) and
  retargeting + refinement (the pipeline's robot stage). Measured:
  - **depth**: the deepest point of the posed robot collision mesh inside the true mesh (its
    vertices and evenly spread surface samples ``EVAL_SPACING_M`` apart, signed distance of
    ``metrics.ObjectContext`` to the closed mesh); **Pen 1 cm**: share of grasps deeper than
    1 cm; **mean max depth**: its mean;
  - **fingertips within 5 mm**: fingertips whose pad (the dense samples of the link carrying the
    fingertip within ``FINGERTIP_PAD_RADIUS_M`` of the fingertip frame) comes within 5 mm of the
    true surface or penetrates it; count per grasp, mean over grasps;
  - **simulation displacement**: the project's GraspTTA-protocol simulation
    (``metrics.simulation.simulate_grasp``) with the posed robot collision mesh as the static
    hand (a failed simulation counts 10 cm, as there);
  - **fingertip error**: mean distance of the robot fingertip frames to the human fingertips;
  - **time per 8 grasps**: wall-clock seconds of retargeting (+ refinement) in the robot stage
    per request, scaled to 8 grasps; the load average of the machine is recorded beside it.

Runs of different hands on the same protocol merge into one record (:func:`merge_records`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
import json
import os
import time
from typing import Callable, Optional

import numpy as np
import torch

from dcgrasp_ros.core.evaluation.clouds import eval_cloud
from dcgrasp_ros.core.evaluation.eval_objects import EVAL_OBJECTS
from dcgrasp_ros.core.evaluation.pipelines import grasp_request
from dcgrasp_ros.core.evaluation.plan import ControlSampling, sample_controls, rng_for, stream_seed
from dcgrasp_ros.core.evaluation.render import HAND_RGB, OBJECT_RGB, render_grid
from dcgrasp_ros.core.metrics.context import ObjectContext
from dcgrasp_ros.core.metrics.simulation import simulate_grasp
from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, PipelineConfig
from dcgrasp_ros.core.pipeline.handedness import mirror_points
from dcgrasp_ros.core.pipeline.robot_stage import CONTACT_THRESHOLD_M, RobotStage
from dcgrasp_ros.core.robot.refine import fingertip_pads
from dcgrasp_ros.core.robot.surface import RobotSurface

__all__ = ['RobotHandsConfig', 'run_robot_hands', 'summarise', 'robot_hands_markdown',
           'render_robot_gallery', 'DONE_WHEN', 'EVAL_SPACING_M', 'MODES', 'left_request',
           'merge_records', 'PROTOCOL_KEYS']

EVAL_SPACING_M = 0.003
"""Spacing of the evaluation's surface samples of the robot mesh, metres."""
MODES = ('plain', 'refined')
DONE_WHEN = {'hand': 'allegro_right', 'mode': 'refined', 'pen_1cm_pct': 10.0,
             'mean_max_depth_mm': 3.0, 'fingertips_within_5mm': 3.0, 'sim_displacement_cm': 3.0,
             'time_per_8_ms': 300.0}
"""Issue 15's Done-when for the Allegro refined grasps (limits; fingertips: at least)."""
ROBOT_RGB = (0.62, 0.62, 0.66)
PROTOCOL_KEYS = ('objects', 'scale', 'requests_per_object', 'samples_per_request', 'num_points',
                 'seed', 'simulate')
"""Config fields two records must share to be merged (:func:`merge_records`)."""


@dataclass(frozen=True)
class RobotHandsConfig:
    """What :func:`run_robot_hands` measures (module docstring)."""
    hands: tuple = ('allegro_right', 'fourier_right', 'allegro_left')
    objects: tuple = EVAL_OBJECTS
    scale: float = 1.0
    requests_per_object: int = 1
    samples_per_request: int = 8
    num_points: int = 2048
    seed: int = 0
    simulate: bool = True
    gallery_objects: tuple = ('mug', 'apple', 'torus')

    def __post_init__(self):
        unknown = [o for o in self.objects if o not in EVAL_OBJECTS]
        if unknown or not self.objects:
            raise ValueError(f'RobotHandsConfig.objects={self.objects!r}: accepted a non-empty '
                             f'subset of {EVAL_OBJECTS}')
        for name in ('requests_per_object', 'samples_per_request', 'num_points'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'RobotHandsConfig.{name}={getattr(self, name)!r}: expected >= 1')


class _Scorer:
    """The dense evaluation surface and fingertip pads of one robot hand."""

    def __init__(self, stage: RobotStage):
        self.stage = stage
        self.fk = stage.retargeter.fk
        self.dense = RobotSurface(self.fk, spacing_m=EVAL_SPACING_M)
        self.pads = fingertip_pads(stage.retargeter, self.dense)

    def score(self, robot, ctx: ObjectContext, simulate: bool) -> list[dict]:
        q = torch.as_tensor(robot.joint_positions)
        base = torch.as_tensor(robot.base_pose)
        with torch.no_grad():
            samples = self.dense.posed_samples(self.fk(q, base))[0].numpy()       # (N, Q, 3)
        rows = []
        for i in range(len(q)):
            pts = np.concatenate([samples[i], robot.vertices[i]])
            sd = ctx.signed_distance(pts)
            pad_sd = [float(sd[ids.numpy()].min()) for ids in self.pads]
            sim = simulate_grasp(robot.vertices[i], robot.faces, ctx) if simulate else None
            rows.append({'depth_m': float(max(0.0, -sd.min())),
                         'fingertips_within_5mm': int(sum(d < CONTACT_THRESHOLD_M for d in pad_sd)),
                         'fingertips': len(pad_sd),
                         'fingertip_error_m': float(robot.metrics[i]['fingertip_error_m']),
                         'sim_displacement_cm': None if sim is None else float(sim.displacement_cm),
                         'sim_failed': None if sim is None else bool(sim.failed)})
        return rows


def _requests(cfg: RobotHandsConfig, name: str):
    key = ('scales', name, f'{cfg.scale:.3f}')
    ctrl = sample_controls(cfg.requests_per_object, ControlSampling(),
                           rng_for(cfg.seed, 'controls', *key))
    return [grasp_request(c, cfg.samples_per_request, stream_seed(cfg.seed, 'request', *key, i))
            for i, c in enumerate(ctrl)]


def left_request(request):
    """The left request of a benchmark request: ``hand_side='left'``, the direction mirrored
    across x = 0 (None stays None); every other control and the seed kept."""
    direction = None if request.direction is None else \
        tuple(float(v) for v in mirror_points(request.direction))
    return replace(request, hand_side='left', direction=direction)


def run_robot_hands(cfg: RobotHandsConfig, log: Callable[[str], None] = print,
                    gallery: Optional[str] = None) -> dict:
    """Run the protocol; returns a JSON-able record (``grasps``: one row per hand, mode and
    grasp; ``summary``: :func:`summarise`); renders the gallery to ``gallery`` when given."""
    t_start = time.perf_counter()
    pipe = GraspPipeline(PipelineConfig())
    stages = {h: RobotStage(h, pipe.hand) for h in cfg.hands}
    scorers = {h: _Scorer(s) for h, s in stages.items()}
    sides = tuple(dict.fromkeys(s.side for s in stages.values()))
    rows, timing, scenes = [], [], []
    for name in cfg.objects:
        cloud = eval_cloud(name, cfg.scale, cfg.num_points, cfg.seed)
        ctx = ObjectContext(cloud.points, cloud.normals, cloud.mesh)
        for r, request in enumerate(_requests(cfg, name)):
            human = {side: pipe.generate(cloud.points, cloud.normals,
                                         request if side == 'right' else left_request(request))
                     for side in sides}
            shown = {}
            for hand, stage in stages.items():
                res = human[stage.side]
                for mode in MODES:
                    t0 = time.perf_counter()
                    robot = stage(res, cloud.points, cloud.normals, refine=mode == 'refined')
                    wall = time.perf_counter() - t0
                    per8 = 8.0 / len(res.translation)
                    timing.append({'hand': hand, 'mode': mode, 'object': name, 'request': r,
                                   'stage_s': wall * per8, 'load_average': os.getloadavg()[0],
                                   'solve_s': per8 * (robot.timings['retarget_s']
                                                      + robot.timings['refine_s'] * (mode == 'refined'))})
                    for g, row in enumerate(scorers[hand].score(robot, ctx, cfg.simulate)):
                        rows.append({'hand': hand, 'side': stage.side, 'mode': mode,
                                     'object': name, 'request': r, 'grasp': g, **row})
                    shown[(hand, mode)] = robot
            done = [x for x in rows if x['object'] == name and x['request'] == r]
            log(f'[robot-hands] {name} request {r}: mean max depth ' + ', '.join(
                f'{h} {m} {1000 * np.mean([x["depth_m"] for x in done if (x["hand"], x["mode"]) == (h, m)]):.1f} mm'
                for h in cfg.hands for m in MODES))
            if r == 0 and name in cfg.gallery_objects:
                scenes.append((cloud, human, shown))
    out = {'schema': 'dcgrasp-robot-hands/1', 'config': asdict(cfg), 'grasps': rows,
           'timing': timing, 'summary': summarise(rows, timing),
           'total_s': time.perf_counter() - t_start}
    if gallery and scenes:
        render_robot_gallery(gallery, scenes, cfg.hands, {h: s.side for h, s in stages.items()})
        out['gallery'] = str(gallery)
    return out


def merge_records(old: dict, new: dict) -> dict:
    """One record of two runs of the same protocol (:data:`PROTOCOL_KEYS`; ValueError naming
    the fields that differ): ``new``'s hands replace theirs in ``old``, the summary is
    recomputed, ``runs`` lists each run (command, git, date, minutes, hands, gallery)."""
    old, new = json.loads(json.dumps(old)), json.loads(json.dumps(new))   # tuples -> lists
    diff = [k for k in PROTOCOL_KEYS if old['config'].get(k) != new['config'].get(k)]
    if diff:
        raise ValueError(f'cannot merge robot-hands records with different {diff}: '
                         f'{[old["config"].get(k) for k in diff]} vs {[new["config"].get(k) for k in diff]}')
    hands = [h for h in old['config']['hands'] if h not in new['config']['hands']]

    def runs(rec):
        return rec.get('runs') or [{k: rec.get(k) for k in ('command_line', 'git', 'created',
                                                            'total_s', 'gallery')}
                                   | {'hands': list(rec['config']['hands'])}]
    kept = [dict(run, hands=[h for h in run['hands'] if h in hands]) for run in runs(old)]
    rows = [r for r in old['grasps'] if r['hand'] in hands] + new['grasps']
    timing = [t for t in old['timing'] if t['hand'] in hands] + new['timing']
    out = {**new, 'config': {**new['config'], 'hands': hands + list(new['config']['hands'])},
           'grasps': rows, 'timing': timing, 'summary': summarise(rows, timing),
           'runs': [run for run in kept if run['hands']] + runs(new)}
    out['total_s'] = float(sum(run['total_s'] or 0.0 for run in out['runs']))
    return out


def _mean(vals) -> Optional[float]:
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def summarise(rows: list, timing: list) -> dict:
    """Per ``hand`` and ``mode``: grasps, ``pen_1cm_pct``, ``mean_max_depth_mm``,
    ``fingertips_within_5mm`` (mean count) of ``fingertips``, ``sim_displacement_cm`` (mean),
    ``sim_failed``, ``fingertip_error_mm`` (mean), ``time_per_8_ms`` (median of the requests'
    retarget (+ refine) time per 8 grasps), ``stage_per_8_ms`` (the whole stage call) and the
    median load average during the run."""
    out = {}
    for hand in dict.fromkeys(r['hand'] for r in rows):
        for mode in MODES:
            sel = [r for r in rows if r['hand'] == hand and r['mode'] == mode]
            t = [x for x in timing if x['hand'] == hand and x['mode'] == mode]
            if not sel:
                continue
            depth = np.array([r['depth_m'] for r in sel])
            out[f'{hand}/{mode}'] = {
                'hand': hand, 'mode': mode, 'grasps': len(sel),
                'pen_1cm_pct': float((depth > 0.01).mean() * 100),
                'mean_max_depth_mm': float(depth.mean() * 1000),
                'fingertips_within_5mm': _mean(r['fingertips_within_5mm'] for r in sel),
                'fingertips': int(sel[0]['fingertips']),
                'sim_displacement_cm': _mean(r['sim_displacement_cm'] for r in sel),
                'sim_failed': int(sum(bool(r['sim_failed']) for r in sel)),
                'fingertip_error_mm': _mean(r['fingertip_error_m'] * 1000 for r in sel),
                'time_per_8_ms': float(np.median([x['solve_s'] for x in t]) * 1000),
                'stage_per_8_ms': float(np.median([x['stage_s'] for x in t]) * 1000),
                'load_average': float(np.median([x['load_average'] for x in t]))}
    return out


def _verdicts(summary: dict) -> list[str]:
    row = summary.get(f'{DONE_WHEN["hand"]}/{DONE_WHEN["mode"]}')
    if not row:
        return []
    checks = [('Pen 1 cm', 'pen_1cm_pct', '<=', '%'), ('mean max depth', 'mean_max_depth_mm', '<=', 'mm'),
              ('fingertips within 5 mm', 'fingertips_within_5mm', '>=', 'of 4'),
              ('simulation displacement', 'sim_displacement_cm', '<=', 'cm'),
              ('retargeting + refinement per 8 grasps', 'time_per_8_ms', '<=', 'ms')]
    out = []
    for label, key, op, unit in checks:
        v, lim = row.get(key), DONE_WHEN[key]
        ok = v is not None and (v <= lim if op == '<=' else v >= lim)
        shown = 'n/a' if v is None else f'{v:.2f}'
        out.append(f'- {label}: {shown} {unit} (target {op} {lim:g}): **{"met" if ok else "not met"}**')
    return out


def robot_hands_markdown(result: dict, command: str, gallery_rel) -> str:
    """The BENCHMARKS.md region ``robot-hands`` of a :func:`run_robot_hands` record;
    ``gallery_rel``: the gallery's path relative to BENCHMARKS.md, a list of them (merged
    runs), or None."""
    cfg, s = result['config'], result['summary']
    if result.get('runs'):
        made = 'Merged from ' + '; '.join(
            f'`{run["command_line"]}` on {run.get("created", "?")} (git {run.get("git", "?")}, '
            f'{(run.get("total_s") or 0.0) / 60:.1f} min: {", ".join(run["hands"])})'
            for run in result['runs']) + '.'
    else:
        made = (f'Generated by `{command}` on {result.get("created", "?")} (git '
                f'{result.get("git", "?")}, {result["total_s"] / 60:.1f} min).')
    L = ['## Robot hands: plain retargeting vs refinement against the object', '',
         f'{made} Objects {", ".join(cfg["objects"])} at '
         f'{cfg["scale"] * 100:.0f} %, {cfg["requests_per_object"]} request(s) of '
         f'{cfg["samples_per_request"]} grasps each (the benchmark\'s control streams and seeds), '
         'the default pipeline\'s human grasps (left robot hands: left grasps of the same '
         'streams, direction mirrored across x = 0); every number is measured against the true '
         'object mesh (protocol: `dcgrasp_ros/core/evaluation/robot_hands.py`).', '',
         '| Hand | Grasps | Pen 1 cm % ↓ | Mean max depth mm ↓ | Fingertips within 5 mm ↑ | '
         'Sim. displacement cm ↓ | Fingertip error to human mm | Time per 8 grasps ms ↓ | '
         'Stage per 8 ms | Load avg |',
         '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|']

    def num(v, d=1):
        return 'n/a' if v is None else f'{v:.{d}f}'
    for key, row in s.items():
        L.append(f'| {row["hand"]} {row["mode"]} | {row["grasps"]} | {num(row["pen_1cm_pct"])} | '
                 f'{num(row["mean_max_depth_mm"], 2)} | {num(row["fingertips_within_5mm"], 2)} of '
                 f'{row["fingertips"]} | {num(row["sim_displacement_cm"], 2)} '
                 f'({row["sim_failed"]} failed) | {num(row["fingertip_error_mm"])} | '
                 f'{num(row["time_per_8_ms"], 0)} | {num(row["stage_per_8_ms"], 0)} | '
                 f'{num(row["load_average"], 1)} |')
    verdicts = _verdicts(s)
    if verdicts:
        L += ['', "Issue 15's Done-when (Allegro, refined):", ''] + verdicts
    L += ['', 'Time: wall clock of retargeting (plain) or retargeting + refinement (refined) in '
          'the robot stage, median over requests, scaled to 8 grasps; "Stage" adds the posed '
          'mesh and the per-grasp metrics. The machine is shared; its load average (1 min) '
          'during the run is in the last column.']
    galleries = [gallery_rel] if isinstance(gallery_rel, str) else list(gallery_rel or [])
    for rel in dict.fromkeys(galleries):
        L += ['', f'![robot-hand gallery]({rel})']
    if galleries:
        L += ['', 'Rows: objects; columns: the human grasp (of each side), plain retargeting and '
              'the refined grasp of each robot hand.']
    return '\n'.join(L) + '\n'


def render_robot_gallery(path: str, scenes: list, hands: tuple, sides: dict | None = None) -> None:
    """One row per object: the human grasp of each side (``scenes``: (cloud, {side: result},
    {(hand, mode): robot grasps})), then plain and refined grasps of every hand (the request's
    best grasp); ``sides``: hand -> side (default right)."""
    sides = sides or {}
    cells, titles, cols = [], [], 0
    for cloud, human, shown in scenes:
        obj = (np.asarray(cloud.mesh.vertices), np.asarray(cloud.mesh.faces), OBJECT_RGB)
        for side, res in human.items():
            b = res.best_index
            cells.append([obj, (res.hand_vertices[b], res.hand_faces, HAND_RGB)])
            titles.append(f'{cloud.name}: human' + ('' if side == 'right' else ' (left)'))
        for hand in hands:
            b = human[sides.get(hand, 'right')].best_index
            for mode in MODES:
                robot = shown[(hand, mode)]
                cells.append([obj, (robot.vertices[b], robot.faces, ROBOT_RGB)])
                titles.append(f'{hand.rsplit("_", 1)[0]}{" L" if hand.endswith("_left") else ""} {mode}')
        cols = len(human) + 2 * len(hands)
    render_grid(path, cells, titles, cols=cols, size=2.4)
