#!/usr/bin/env python3
"""What a corpus itself scores on the benchmark's V-Con and Div (issue 14).

A model trained on a corpus rarely scores higher than the corpus on those two: the
benchmark's Div and V-Con targets are bounded by what the training data has. For every
object of the first ``--shards`` shards with at least 16 grasps, this script draws cells the
way the main benchmark forms them (``--cell-grasps`` grasps; Div over the cell, the metric's
own code ``metrics.grasp.diversity_mm``): each grasp with its own stored shape, with two
shapes (a benchmark cell holds two shapes, 8 grasps each) and all with the zero shape; and
it prints the corpus' stored per-grasp V-Con (``quality_vcon_pct``, 1 cm) by grasp type.

    python scripts/corpus_bounds.py data/corpus_v4 [--shards 10] [--cell-grasps 16] [--json OUT]
"""
import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np
import torch

from dcgrasp_ros.core.data.grasp_types import GRASP_TYPES
from dcgrasp_ros.core.evaluation.plan import ControlSampling
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.metrics.grasp import diversity_mm


def cell_div(hand, d, rows, shapes: int) -> float:
    """Div of the grasps ``rows``; ``shapes`` 0: each with its stored shape, else the stored
    shapes of the first ``shapes`` grasps, each given to an equal block of the cell (the
    benchmark's cells: 2 shapes, 8 grasps each); -1: all with the zero shape."""
    t = torch.as_tensor(d['translation'][rows], dtype=hand.dtype)
    p = torch.as_tensor(d['pose'][rows], dtype=hand.dtype)
    b = torch.as_tensor(d['beta'][rows], dtype=hand.dtype)
    if shapes < 0:
        b = torch.zeros_like(b)
    elif shapes > 0:
        b = b[:shapes].repeat_interleave(-(-len(rows) // shapes), 0)[:len(rows)]
    out = hand(t, p, b)
    return diversity_mm(out.vertices.numpy(), out.joints[:, 0].numpy(), d['pose'][rows][:, 0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('corpus', help='a corpus directory (shard_XXXX.npz)')
    ap.add_argument('--shards', type=int, default=10, help='shards read (default 10)')
    ap.add_argument('--cell-grasps', type=int, default=16, help='grasps per cell (default 16)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--json', help='write the figures here')
    args = ap.parse_args(argv)
    paths = sorted(glob.glob(str(Path(args.corpus) / 'shard_*.npz')))[:args.shards]
    if not paths:
        print(f'no shard_*.npz in {args.corpus}', file=sys.stderr)
        return 2
    hand = load_hand_model('builtin')
    rng = np.random.default_rng(args.seed)
    divs = {'own': [], 'two': [], 'zero': []}
    vcon, types, root = [], [], []
    for path in paths:
        d = np.load(path)
        vcon.append(d['quality_vcon_pct'])
        types.append(d['grasp_type'])
        root.append(d['root_distance'])
        for o in np.unique(d['object_index']):
            idx = np.nonzero(d['object_index'] == o)[0]
            if len(idx) < args.cell_grasps:
                continue
            rows = rng.choice(idx, args.cell_grasps, replace=False)
            for key, shapes in (('own', 0), ('two', 2), ('zero', -1)):
                divs[key].append(cell_div(hand, d, rows, shapes))
    vcon, types, root = np.concatenate(vcon), np.concatenate(types), np.concatenate(root)
    controls = ControlSampling()
    w = np.exp(-0.5 * ((root - controls.root_distance_mean_m) / controls.root_distance_std_m) ** 2)
    w[(root < controls.root_distance_min_m) | (root > controls.root_distance_max_m)] = 0.0
    by_r = {f'{lo * 100:.0f}-{lo * 100 + 1:.0f} cm': {'grasps': int(m.sum()), 'vcon_pct': float(vcon[m].mean())}
            for lo in np.arange(0.03, 0.13, 0.01) for m in [(root >= lo) & (root < lo + 0.01)] if m.any()}
    by_type = {GRASP_TYPES[int(k)] if int(k) < len(GRASP_TYPES) else str(int(k)):
               {'grasps': int((types == k).sum()), 'vcon_pct': float(vcon[types == k].mean())}
               for k in np.unique(types)}
    result = {'corpus': str(args.corpus), 'shards': len(paths), 'cells': len(divs['own']),
              'cell_grasps': args.cell_grasps,
              **{f'div_{key}_shapes_mm': {'mean': float(np.mean(v)), 'median': float(np.median(v))}
                 for key, v in divs.items()},
              'vcon_pct': {'mean': float(vcon.mean()), 'median': float(np.median(vcon)),
                           'p90': float(np.percentile(vcon, 90)), 'grasps': int(vcon.size)},
              'vcon_by_type': by_type, 'vcon_by_root_distance': by_r,
              'vcon_benchmark_r_pct': float((w * vcon).sum() / w.sum())}
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
