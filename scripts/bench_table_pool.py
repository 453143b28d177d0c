#!/usr/bin/env python3
"""Latency of requests with a support plane against the table pool (issue 13,
``PipelineConfig.candidate_pool_table``): the single-view protocol's mug seen from 40 deg and
its full surface, both with the table plane, 8 samples, one pipeline per pool size, the pools
alternated round by round (the first round is a warm-up). Run it alone on the machine.

    python scripts/bench_table_pool.py [--pools 2 3 4] [--rounds 6] [--json PATH]"""
import argparse
import json
import sys
from dataclasses import replace

import numpy as np

from dcgrasp_ros.core.evaluation import single_view as sv
from dcgrasp_ros.core.pipeline.config import PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--pools', type=int, nargs='+', default=[2, 3, 4])
    p.add_argument('--rounds', type=int, default=6)
    p.add_argument('--json', default=None)
    args = p.parse_args(argv)
    cfg = sv.SingleViewConfig()
    scene = sv.make_scene(cfg, 'mug')
    inputs = {'single view 40 deg': sv.view_input(cfg, scene, sv.ViewSpec(40.0, 0.0015, 0.0)),
              'full surface + table': sv.full_surface_input(scene)}
    pipes = {n: GraspPipeline(PipelineConfig(candidate_pool_table=n)) for n in args.pools}
    times = {(k, n): [] for k in inputs for n in args.pools}
    for rnd in range(args.rounds):
        for k, vi in inputs.items():
            c = scene.controls['camera side']
            c_in = replace(c, direction=vi.to_object[:3, :3].T @ c.direction)
            for n in (args.pools if rnd % 2 == 0 else args.pools[::-1]):
                res = pipes[n].generate(vi.points, vi.normals, sv.make_request(c_in, 8, 100 + rnd, vi, (True, True)))
                if rnd > 0:
                    times[(k, n)].append(res.timings)
    rows = []
    for (k, n), t in times.items():
        med = {name: float(np.median([x[name] for x in t]) * 1000) for name in
               ('total_s', 'preprocess_s', 'sampling_s', 'refinement_s')}
        rows.append({'input': k, 'pool': n, 'repeats': len(t), **{a.replace('_s', '_ms'): v for a, v in med.items()}})
        print(f"{k:22s} pool {n}: total {med['total_s']:6.0f} ms, preprocess {med['preprocess_s']:5.0f}, "
              f"sampling {med['sampling_s']:5.0f}, refinement {med['refinement_s']:5.0f} (median of {len(t)})")
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'rows': rows}, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
