#!/usr/bin/env python3
"""The peers' metrics (GraspTTA's simulation displacement, intersection volume and contact,
HALO's intersection volume) on every grasp of the benchmark's scale study, with the shipped
weights, and the BENCHMARKS.md region ``peers`` generated from the run's JSON.

The full benchmark measures the slow metrics on ``expensive_per_request`` grasps of each
request; this script runs the quality protocol of ``dcgrasp benchmark`` (same clouds, controls
and seeds: its planning and runner) restricted to the scale study at the scales given, with the
metrics on every grasp, and no speed protocol:

    python scripts/bench_peer_metrics.py --out out/peers --scales 1.0 --samples 16 \\
        --summary docs/benchmark/peers_summary.json --benchmarks-md BENCHMARKS.md
    python scripts/bench_peer_metrics.py --report-only out/peers/benchmark.json --benchmarks-md BENCHMARKS.md
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path
import shlex
import sys

from dcgrasp_ros.core.evaluation.benchmark import BenchmarkRunner
from dcgrasp_ros.core.evaluation.markdown import peers_markdown, update_benchmarks_md
from dcgrasp_ros.core.evaluation.paper import load_paper_tables
from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides
from dcgrasp_ros.core.evaluation.plan import full_config
from dcgrasp_ros.core.evaluation.records import PEER_METRIC_KEYS, write_json

SUMMARY_KEYS = PEER_METRIC_KEYS + ('sim_displacement_cm', 'intersection_volume_cm3', 'pen_pct', 'fcon_pct')


def peer_config(scales, samples: int, with_baseline: bool):
    """The full preset reduced to the scale study at ``scales``, slow metrics on every grasp."""
    cfg = full_config()
    return replace(cfg, scales_training_like=tuple(scales), scales_unseen=tuple(scales),
                   samples_per_cell=samples, root_distances_m=(), study_objects=(), ablation=(),
                   expensive_per_request=cfg.samples_per_request, time_budget_s=None), with_baseline


def summary(result: dict) -> dict:
    """The small JSON kept under docs/benchmark: provenance and the peers table's numbers."""
    q = result.get('quality') or {}
    rows = (q.get('tables') or {}).get('peers') or {}
    return {'schema': 'dcgrasp-peer-metrics/1', 'command_line': result.get('command_line'),
            'created': result.get('created'), 'git': result.get('git'),
            'checkpoints': result.get('checkpoints'), 'machine': result.get('machine'),
            'config': {k: result['config'].get(k) for k in ('training_like', 'unseen', 'scales_training_like',
                                                            'scales_unseen', 'samples_per_cell',
                                                            'samples_per_request', 'expensive_per_request',
                                                            'num_points', 'seed')},
            'timing': result.get('timing'), 'errors': len(result.get('errors') or []),
            'rows': {row: {k: s.get(k) for k in SUMMARY_KEYS} for row, s in rows.items()},
            'cells': [{k: c[k] for k in ('object', 'scale', 'row')}
                      | {'summary': {k: c['summary'].get(k) for k in SUMMARY_KEYS}}
                      for c in q.get('cells') or []]}


def report(json_path: Path, md, summary_path) -> None:
    result = json.loads(Path(json_path).read_text())
    result['_json_path'] = str(json_path)
    if summary_path:
        write_json(Path(summary_path), summary(result))
        print(f'[peers] wrote {summary_path}')
    text = peers_markdown(result, load_paper_tables())
    if md:
        update_benchmarks_md(Path(md), {'peers': text})
        print(f'[peers] updated {md}')
    else:
        print(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', default='out/peers')
    p.add_argument('--scales', type=float, nargs='+', default=[1.0])
    p.add_argument('--samples', type=int, default=16, help='samples per object and scale')
    p.add_argument('--no-baseline', action='store_true', help='leave out the Baseline rows')
    p.add_argument('--checkpoint', default=None,
                   help='diffusion checkpoint directory (default: the shipped weights)')
    p.add_argument('--baseline-checkpoint', default=None,
                   help='pose-only baseline checkpoint (default: the shipped weights)')
    p.add_argument('--summary', default=None, help='small JSON of the results (docs/benchmark/...)')
    p.add_argument('--benchmarks-md', default=None, help='BENCHMARKS.md: rewrite its region "peers"')
    p.add_argument('--report-only', default=None, metavar='JSON', help='only regenerate from this JSON')
    p.add_argument('--seed', type=int, default=0,
                   help='the benchmark seed (controls, clouds and request seeds; 0 = the recorded runs): '
                        'a second seed shows how much of a difference between two checkpoints is sampling')
    p.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE',
                   help='a PipelineConfig field for this run, e.g. candidate_pool_scope=all, or '
                        'refinement.FIELD=VALUE (repeatable; numbers and true/false are parsed, the rest is text)')
    args = p.parse_args(argv)
    if args.report_only:
        report(Path(args.report_only), args.benchmarks_md, args.summary)
        return 0
    cfg, with_baseline = peer_config(args.scales, args.samples, not args.no_baseline)
    try:
        sets = parse_pipeline_overrides(args.set)
    except ValueError as e:
        raise SystemExit(f'bench_peer_metrics: {e}')
    cfg = replace(cfg, pipeline_overrides=tuple(cfg.pipeline_overrides) + sets, seed=args.seed)
    runner = BenchmarkRunner(cfg, checkpoint=args.checkpoint,
                             baseline_checkpoint=args.baseline_checkpoint, out_dir=args.out,
                             progress=False,
                             command_line='python scripts/bench_peer_metrics.py '
                             + ' '.join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])),
                             samples_explicit=True)
    if not with_baseline:
        runner.pipelines.checkpoints['baseline'] = None
    runner.run(skip_speed=True)
    report(Path(args.out) / 'benchmark.json', args.benchmarks_md, args.summary)
    return 0


if __name__ == '__main__':
    sys.exit(main())
