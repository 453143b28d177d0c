#!/usr/bin/env python3
"""What smoothing a single view along its rays costs (issue 13), in one run.

Step 1 of a request (``grasp_pipeline.request_cloud``: the scene, the normals, the completion,
``prepare_cloud``) is timed with ``view_denoise_iterations`` 0 and the default, alternating
over ``--rounds`` rounds in one process, on two single views that carry the viewpoint (the
camera at the frame origin):

* the speed protocol's organised 480 x 640 camera frame (``evaluation.speed.camera_frame_cloud``,
  307k pixels, 77 % with a return), no table;
* the single-view protocol's 40 deg view of the evaluation mug on the table, with the table
  plane (``evaluation.single_view``);
* 1M points of the evaluation mug's surface 0.5 m in front of the camera (a cost case: a
  complete surface sent as a view, so its far side gets normals facing the camera too).

Medians of ``--repeats`` calls per round, then the median over the rounds after the first.

    python scripts/bench_view_denoise_cost.py [--rounds 5] [--repeats 5] [--json docs/benchmark/view_denoise_cost.json]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from dcgrasp_ros.core.evaluation import single_view as sv
from dcgrasp_ros.core.evaluation.clouds import eval_cloud
from dcgrasp_ros.core.evaluation.speed import camera_frame_cloud
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import request_cloud


def inputs():
    """{label: (points, request)} of the two views."""
    cfg = sv.SingleViewConfig(objects=('mug',))
    scene = sv.make_scene(cfg, 'mug')
    view = sv.view_input(cfg, scene, sv.ViewSpec(40.0))
    big = eval_cloud('mug', 1.0, 1_000_000, 0).points + np.array([0.0, 0.0, 0.5])
    return {'camera frame 480x640 (307k pixels), viewpoint': (camera_frame_cloud(), GraspRequest(viewpoint=[0.0, 0.0, 0.0])),
            '1M surface points, viewpoint': (big, GraspRequest(viewpoint=[0.0, 0.0, 0.0])),
            f'mug at 40 deg on the table ({view.points.shape[0]} points), viewpoint + plane':
                (view.points, GraspRequest(viewpoint=[0.0, 0.0, 0.0], support_plane=view.plane))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rounds', type=int, default=5)
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--json', type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    default = PipelineConfig().view_denoise_iterations
    variants = {f'view_denoise_iterations {n}': PipelineConfig(view_denoise_iterations=n) for n in (0, default)}
    views = inputs()
    times = {v: {k: [] for k in variants} for v in views}
    for _ in range(args.rounds):
        for label, (points, request) in views.items():
            for name, config in variants.items():
                ts = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    request_cloud(points, None, request, config, 0, torch.float32, torch.device('cpu'))
                    ts.append(time.perf_counter() - t0)
                times[label][name].append(float(np.median(ts)))
    result = {'rounds': args.rounds, 'repeats': args.repeats,
              'median_ms': {v: {k: 1000.0 * float(np.median(t[1:] if len(t) > 1 else t)) for k, t in d.items()}
                            for v, d in times.items()},
              'per_round_ms': {v: {k: [1000.0 * x for x in t] for k, t in d.items()} for v, d in times.items()}}
    for v, d in result['median_ms'].items():
        print(v + ': ' + ', '.join(f'{k} {ms:.1f} ms' for k, ms in d.items()))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
