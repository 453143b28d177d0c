"""What the single-view completion and the candidate pool cost (issue 13), in one run.

Four warm pipelines alternate over ``--rounds`` rounds in one process: no completion and pool 1
(before), the completion alone, the defaults with a single view refined like a complete cloud
(``single_view_iterations`` 30, ``single_view_w_root`` 6: before 2026-12-17), and the defaults
(completion + pool 2; requests with a table draw ``candidate_pool_table`` in all four). Each round sends each
of them a single-view request with a table, built by the single-view protocol itself
(``evaluation.single_view``: the evaluation can standing on the table, rendered by the virtual
depth camera at 40 deg, sigma 1.5 mm; its camera-side request, 8 grasps) and, as the control, a
complete 2,048-point cloud without a table (the evaluation mug; nothing new runs on it).
Medians over the rounds after the first (warm-up).

    python scripts/bench_single_view_cost.py [--rounds 6] [--json docs/benchmark/single_view_cost.json]
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path

import numpy as np

VARIANTS = {'before (no completion, pool 1)': dict(view_completion='none', candidate_pool=1),
            'completion only': dict(view_completion='mirror', candidate_pool=1),
            'completion + pool 2, single view refined as a complete cloud (30 steps, w_root 6)':
                dict(view_completion='mirror', candidate_pool=2,
                     refinement=dict(single_view_iterations=30, single_view_w_root=6.0)),
            'completion + pool 2 (default)': dict(view_completion='mirror', candidate_pool=2)}


def can_view():
    """(points, request factory) of the protocol's 40-deg view of the can, camera side."""
    from dcgrasp_ros.core.evaluation import single_view as sv
    cfg = sv.SingleViewConfig(objects=('can',))
    scene = sv.make_scene(cfg, 'can')
    view = sv.view_input(cfg, scene, sv.ViewSpec(40.0))
    ctrl = scene.controls['camera side']                         # object frame
    to_input = np.linalg.inv(view.to_object)[:3, :3]
    ctrl = replace(ctrl, direction=to_input @ np.asarray(ctrl.direction))
    return view.points, lambda seed: sv.make_request(ctrl, 8, seed, view, (True, True))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rounds', type=int, default=6)
    ap.add_argument('--json', default=None)
    args = ap.parse_args(argv)
    from dcgrasp_ros.core.evaluation.clouds import eval_cloud
    from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline
    (view, view_request), mug = can_view(), eval_cloud('mug', 1.0, 2048, 0)
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    pipes = {k: GraspPipeline(PipelineConfig(**{**v, 'refinement': RefinementConfig(**v.get('refinement', {}))}))
             for k, v in VARIANTS.items()}
    single = {k: [] for k in VARIANTS}
    control = {k: [] for k in VARIANTS}
    for rnd in range(args.rounds):
        for k, pipe in pipes.items():
            single[k].append(pipe.generate(view, None, view_request(rnd)).timings)
            req = GraspRequest(direction=(1.0, 0.0, 0.0), root_distance=0.06, num_samples=8,
                               seed=rnd)
            control[k].append(pipe.generate(mug.points, mug.normals, req).timings['total_s'])
    out = {}
    for k in VARIANTS:
        warm = single[k][1:]
        out[k] = {stage: float(np.median([t[stage] for t in warm])) for stage in warm[0]}
        out[k]['complete_cloud_no_plane_total_s'] = float(np.median(control[k][1:]))
        print(k, {s: round(v, 3) for s, v in out[k].items()})
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + '\n')
    return out


if __name__ == '__main__':
    main()
