"""`dcgrasp benchmark`: the paper's evaluation protocol (Tables 1-4, ablation) and the speed
protocol, written to one JSON and, optionally, into BENCHMARKS.md beside the paper's numbers.

    dcgrasp benchmark --quick                       # minutes: CI-sized check of everything
    dcgrasp benchmark --update-benchmarks-md BENCHMARKS.md   # full protocol (about 2 h, 2-core CPU)
    dcgrasp benchmark --report-only out/benchmark/benchmark.json --update-benchmarks-md BENCHMARKS.md
    dcgrasp benchmark --single-view --update-benchmarks-md BENCHMARKS.md   # depth-camera views (minutes)
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
import shlex
import sys
from typing import Optional


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser('benchmark', help="Run the paper's evaluation protocol and the speed protocol.",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--quick', action='store_true',
                   help='small preset (1 object per group, 2 scales, 4 samples): minutes, for CI and tests')
    p.add_argument('--out', default='out/benchmark', help='output directory (benchmark.json, records, gallery)')
    p.add_argument('--checkpoint', default=None,
                   help='diffusion checkpoint directory (default: the shipped dcgrasp_ros/weights/dcgrasp)')
    p.add_argument('--baseline-checkpoint', default=None,
                   help='pose-only baseline checkpoint (default: the shipped dcgrasp_ros/weights/baseline)')
    p.add_argument('--samples', type=int, default=None,
                   help='samples per object and scale (and per study cell); default 64 (paper), 4 with --quick')
    p.add_argument('--samples-per-request', type=int, default=None,
                   help='grasps per control set / pipeline request (default 8; 4 with --quick)')
    p.add_argument('--time-budget-min', type=float, default=None,
                   help='full preset: reduce samples to fit this many minutes (default 120; 0 = never reduce)')
    p.add_argument('--skip-speed', action='store_true', help='skip the speed protocol')
    p.add_argument('--skip-quality', action='store_true', help='skip the quality protocol (tables)')
    p.add_argument('--device', default='cpu', help='cpu or cuda[:N]')
    p.add_argument('--seed', type=int, default=0, help='base seed of every stream (default 0)')
    p.add_argument('--update-benchmarks-md', default=None, metavar='BENCHMARKS.md',
                   help='rewrite the generated regions of this file (other sections are kept)')
    p.add_argument('--figures', default=None,
                   help='directory for the PNGs (default docs/benchmark next to BENCHMARKS.md, '
                        'else OUT/figures)')
    p.add_argument('--paper-tables', default=None, help="the paper's tables as JSON (default: search)")
    p.add_argument('--report-only', default=None, metavar='JSON',
                   help='do not run anything: regenerate the report from this benchmark.json')
    p.add_argument('--estimate-only', action='store_true',
                   help='time a few warm requests and print the estimated run time and sample sizing, then stop')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    p.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE',
                   help='a PipelineConfig field for every pipeline of the run, e.g. '
                        'candidate_pool_scope=all, or refinement.FIELD=VALUE (repeatable; also with --single-view)')
    p.add_argument('--single-view', action='store_true',
                   help='run the single-view protocol instead (a virtual depth camera, grasps scored against '
                        'the full mesh; out/benchmark-single-view; with --quick: the mug, 2 directions)')
    p.add_argument('--region', default='single-view',
                   help='with --single-view: the BENCHMARKS.md region it writes (default single-view)')
    return p


def _run_single_view(args, md: Optional[Path]) -> int:
    """`--single-view`: run (or, with --report-only, re-read) the protocol; update the region."""
    import json
    from dcgrasp_ros.core.evaluation.markdown import single_view_markdown, update_benchmarks_md
    if args.report_only:
        result = json.loads(Path(args.report_only).read_text())
    else:
        from dcgrasp_ros.core.evaluation.benchmark import run_single_view
        try:
            device = _device(args.device)
            cfg = _single_view_config(args)
            out = args.out if args.out != 'out/benchmark' else 'out/benchmark-single-view'
            result = run_single_view(cfg, checkpoint=args.checkpoint, device=device, out_dir=out,
                                     command_line='dcgrasp benchmark ' + ' '.join(
                                         shlex.quote(a) for a in _argv_after('benchmark')))
        except ValueError as e:
            print(f'dcgrasp benchmark: {e}', file=sys.stderr)
            return 2
    text = single_view_markdown(result)
    if md is not None:
        update_benchmarks_md(md, {args.region: text})
        print(f'[benchmark] updated region {args.region} of {md}')
    else:
        print(text)
    return 0


def _single_view_config(args):
    """The single-view protocol's configuration with the command line's changes (ValueError
    names a bad option)."""
    from dcgrasp_ros.core.evaluation.single_view import SingleViewConfig, quick_single_view_config
    cfg = quick_single_view_config(args.seed) if args.quick else SingleViewConfig(seed=int(args.seed))
    if args.samples_per_request is not None:
        cfg = replace(cfg, samples_per_request=int(args.samples_per_request))
    if args.set:
        from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides
        cfg = replace(cfg, pipeline_overrides=parse_pipeline_overrides(args.set))
    return cfg


def _device(name: str) -> str:
    if name != 'cpu' and not name.startswith('cuda'):
        raise ValueError(f'--device {name!r}: expected cpu or cuda[:N]')
    if name.startswith('cuda'):
        import torch
        if not torch.cuda.is_available():
            raise ValueError(f'--device {name}: CUDA is not available on this machine; use --device cpu')
    return name


def _argv_after(name: str):
    argv = sys.argv[1:]
    return argv[argv.index(name) + 1:] if name in argv else argv


def _figures_dir(args, md: Optional[Path]) -> Path:
    if args.figures:
        return Path(args.figures)
    if md is not None:
        return md.resolve().parent / 'docs' / 'benchmark'
    return Path(args.out) / 'figures'


def _config(args):
    """The preset with the command line's changes (ValueError names a bad option)."""
    from dcgrasp_ros.core.evaluation.plan import full_config, quick_config
    cfg = quick_config() if args.quick else full_config()
    changes = {'seed': int(args.seed)}
    if args.samples is not None:
        if args.samples < 1:
            raise ValueError(f'--samples {args.samples}: expected >= 1')
        changes.update(samples_per_cell=args.samples, study_samples=args.samples,
                       ablation_samples=min(cfg.ablation_samples, args.samples))
    if args.samples_per_request is not None:
        if args.samples_per_request < 1:
            raise ValueError(f'--samples-per-request {args.samples_per_request}: expected >= 1')
        changes['samples_per_request'] = args.samples_per_request
    if args.time_budget_min is not None:
        changes['time_budget_s'] = args.time_budget_min * 60.0 if args.time_budget_min > 0 else None
    if args.set:
        from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides
        changes['pipeline_overrides'] = tuple(cfg.pipeline_overrides) + parse_pipeline_overrides(args.set)
    if args.estimate_only and changes.get('time_budget_s', cfg.time_budget_s) is None:
        changes['time_budget_s'] = float('inf')       # size the run without reducing it
    return replace(cfg, **changes)


def _print_estimate(cfg, sizing: dict) -> None:
    print(f'[benchmark] preset {cfg.preset}: per request '
          + ', '.join(f'{k} {v:.3f} s' for k, v in sizing['per_request_s'].items())
          + f'; {sizing["planned_requests"]} requests')
    print(f'[benchmark] estimate at full size ({sizing["requested_samples_per_cell"]} samples per cell): '
          f'{sizing["estimate_full_size_s"] / 60:.1f} min (quality {sizing["estimate_quality_s"] / 60:.1f}'
          f' min at the sizing below, speed {sizing["estimate_speed_s"] / 60:.1f} min)')
    print(f'[benchmark] sizing for the budget: {sizing["samples_per_cell"]} samples per cell, '
          f'{sizing["study_samples"]} per study cell, estimate {sizing["estimate_total_s"] / 60:.1f} min'
          + (' (reduced)' if sizing['reduced'] else ''))


def _report(json_path: Path, args, md: Optional[Path], figures: Path, *, print_sections: bool) -> None:
    from dcgrasp_ros.core.evaluation import report
    out = report.generate_report(json_path, benchmarks_md=md, figures_dir=figures,
                                 paper_tables=args.paper_tables)
    if md is not None:
        print(f'[benchmark] updated {md}' + ('' if print_sections else f'; figures in {figures}'))
    elif print_sections:
        for text in out['sections'].values():
            print(text)
    else:
        report_md = Path(args.out) / 'report.md'
        report_md.write_text('\n'.join(out['sections'].values()))
        print(f'[benchmark] report in {report_md}; figures in {figures}')


def run(args) -> int:
    from dcgrasp_ros.core.evaluation.benchmark import BenchmarkRunner

    md = Path(args.update_benchmarks_md) if args.update_benchmarks_md else None
    figures = _figures_dir(args, md)
    if args.single_view:
        return _run_single_view(args, md)
    if args.report_only:
        _report(Path(args.report_only), args, md, figures, print_sections=True)
        return 0
    if args.skip_quality and args.skip_speed:
        print('dcgrasp benchmark: --skip-quality and --skip-speed leave nothing to run', file=sys.stderr)
        return 2
    try:
        device = _device(args.device)
        cfg = _config(args)
        runner = BenchmarkRunner(
            cfg, checkpoint=args.checkpoint, baseline_checkpoint=args.baseline_checkpoint, device=device,
            out_dir=args.out, progress=not args.no_progress,
            command_line='dcgrasp benchmark ' + ' '.join(shlex.quote(a) for a in _argv_after('benchmark')),
            samples_explicit=args.samples is not None)
        if args.estimate_only:
            _print_estimate(cfg, runner.estimate(skip_speed=args.skip_speed))
            return 0
        runner.run(skip_quality=args.skip_quality, skip_speed=args.skip_speed)
    except ValueError as e:
        print(f'dcgrasp benchmark: {e}', file=sys.stderr)
        return 2
    _report(Path(args.out) / 'benchmark.json', args, md, figures, print_sections=False)
    return 0
