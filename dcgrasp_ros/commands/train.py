"""`dcgrasp train`: train the diffusion model (or the paper's Baseline) on a corpus.

    dcgrasp train --data data/corpus --out runs/NAME [--config small|default|large] [--steps N]
                  [--resume] [--seed K] [--device cpu|cuda] [--baseline] [--time-budget SECONDS]
                  [--view-share P] [--min-vcon PCT] [--table-codes] [--init-from CHECKPOINT]

Several processes: `torchrun --nproc_per_node=P -m dcgrasp_ros.cli train ...` (DDP).
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys

CONFIGS = ('tiny', 'small', 'default', 'large')


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser('train', help='Train the diffusion model on a corpus.',
                              description=__doc__.splitlines()[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('--data', required=True, help='corpus directory (shard_XXXX.npz + manifest.json)')
    p.add_argument('--out', required=True, help='run directory (log.jsonl, checkpoints, final/)')
    p.add_argument('--config', choices=CONFIGS, default='default', help='size preset')
    p.add_argument('--steps', type=int, default=None, help='training steps (default: the preset\'s)')
    p.add_argument('--batch-size', type=int, default=None, help='global batch size (default: the preset\'s)')
    p.add_argument('--lr', type=float, default=None, help='peak learning rate (default: the preset\'s)')
    p.add_argument('--time-budget', type=float, default=None, metavar='SECONDS',
                   help="stop after this much training wall time, 0 = no limit (default: the preset's; "
                        'default preset 2280 s)')
    p.add_argument('--resume', action='store_true', help='continue the run in --out')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--device', choices=('auto', 'cpu', 'cuda'), default='auto',
                   help='auto: CUDA when present, else CPU')
    p.add_argument('--threads', type=int, default=0,
                   help='torch CPU threads per process (0: auto; 1 when the machine is busy)')
    p.add_argument('--hand-model', default='builtin', help='"builtin" or a MANO_RIGHT.pkl/.npz path')
    p.add_argument('--baseline', action='store_true',
                   help="train the paper's Baseline: translation + rotations, no Distance Profile")
    p.add_argument('--view-share', type=float, default=None, metavar='P',
                   help='share of samples read through a single-view code of their object (corpus v2 '
                        'views, issue 13); 0 = full clouds only (default: 0)')
    p.add_argument('--min-vcon', type=float, default=None, metavar='PCT',
                   help='train only on grasps with at least this V-Con (percent of hand vertices '
                        'within 1 cm, from the corpus quality; issue 14); validation keeps all '
                        '(default: 0, every grasp)')
    p.add_argument('--table-codes', action='store_true',
                   help='encode the objects that stand on a support plane (corpus v3) with a patch of '
                        'the table in their BPS, as the pipeline then does for requests with a plane '
                        '(issue 13)')
    p.add_argument('--scene-views', default=None, metavar='DIR',
                   help='single views as the pipeline preprocesses them (`dcgrasp corpus --scene-views '
                        'DIR`) in place of the corpus\' raw ones; needs --view-share > 0')
    p.add_argument('--init-from', default=None, metavar='CHECKPOINT',
                   help='start from this checkpoint\'s weights and normalisation (a warm start, e.g. '
                        'the shipped weights fine-tuned on a new corpus); same model config and hand')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def run(args) -> int:
    from dcgrasp_ros.core.training import STATE_FILE, preset_config, train

    out = Path(args.out)
    if not Path(args.data).exists():
        print(f'dcgrasp train: --data {args.data}: no such corpus directory '
              f'(build one with `dcgrasp corpus --out {args.data}`)', file=sys.stderr)
        return 2
    if (out / STATE_FILE).exists() and not args.resume:
        print(f'dcgrasp train: {out} already holds a run; pass --resume to continue it or choose another --out',
              file=sys.stderr)
        return 2
    overrides = {'seed': args.seed, 'device': args.device, 'num_threads': args.threads,
                 'hand_model': args.hand_model}
    for name in ('steps', 'batch_size', 'lr'):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    if args.view_share is not None:
        overrides['view_share'] = float(args.view_share)
    if args.min_vcon is not None:
        overrides['min_vcon_pct'] = float(args.min_vcon)
    if args.table_codes:
        overrides['table_codes'] = True
    if args.scene_views:
        overrides['scene_views'] = str(args.scene_views)
    if args.init_from:
        overrides['init_from'] = str(Path(args.init_from).resolve())
    if args.time_budget is not None:
        overrides['time_budget_s'] = float(args.time_budget)
    try:
        config = preset_config(args.config, baseline=args.baseline, **overrides)
        result = train(config, args.data, out, resume=args.resume, progress=not args.no_progress)
    except ValueError as e:
        print(f'dcgrasp train: {e}', file=sys.stderr)
        return 2
    if result.world_size == 1 or int(__import__('os').environ.get('RANK', '0')) == 0:
        val = result.val.get('val_loss')
        print(f'trained {result.steps} steps in {result.wall_s:.0f} s ({result.steps_per_s:.2f} steps/s); '
              f'train loss {result.train_loss:.4f}' + (f', val loss {val:.4f}' if val is not None else '')
              + f'; checkpoint {result.checkpoint}')
    return 0
