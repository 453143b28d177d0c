#!/usr/bin/env python3
"""A shorter single-view protocol for sweeping settings (issue 13): the four elevations of the
'single view' condition (25, 40, 55 deg and face-on, sigma 1.5 mm; no table-leftover or
sigma-3-mm rows) and the full-surface row, every request with the table plane, 8 samples each,
scored against the full mesh by the protocol's own code (:mod:`dcgrasp_ros.core.evaluation.single_view`).

    python scripts/single_view_sweep.py LABEL [FIELD=VALUE ...]      # PipelineConfig / refinement.FIELD

Prints Pen 1 cm / 5 mm, F-Con, r-Dist (and per direction side), the published best grasps
deeper than 5 mm and the deepest of them, the share of samples below the table, and writes the
records to out/sweep/LABEL. About 3 minutes on one core."""
import json
import sys
import time
from pathlib import Path

import numpy as np

from dcgrasp_ros.core.evaluation import single_view as sv
from dcgrasp_ros.core.evaluation.benchmark import run_single_view
from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides

ELEVATIONS = (25.0, 40.0, 55.0, 0.0)


def summary(records, condition):
    rs = [r for r in records if r['condition'] == condition and r['row'] == 'GE-opt']
    best = np.array([r['max_pen_mm'] for r in rs if r['best']])
    mean = lambda k, sub=rs: float(np.mean([r[k] for r in sub]))  # noqa: E731
    return {'pen_1cm_pct': mean('pen_pct'), 'pen_5mm_pct': mean('pen_5mm_pct'), 'fcon_pct': mean('fcon_pct'),
            'r_dist_mm': mean('r_dist_mm'), 'angle_deg': mean('angle_deg'),
            'r_dist_mm_by_side': {s: mean('r_dist_mm', [r for r in rs if r['side'] == s])
                                  for s in ('camera', 'hidden', 'top')},
            'best_deeper_than_5mm': f'{int((best > 5).sum())} / {best.size}', 'deepest_best_mm': float(best.max()),
            'samples_below_table_pct': mean('below_table_pct')}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(__doc__)
        return 2
    label, sets = argv[0], argv[1:]
    cfg = sv.SingleViewConfig(conditions=(sv.Condition('single view', sv._views(ELEVATIONS, 0.0015, 0.0)),),
                              pipeline_overrides=parse_pipeline_overrides(sets) if sets else ())
    out = Path('out/sweep') / label
    t0 = time.time()
    run_single_view(cfg, out_dir=out, log=lambda s: None)
    records = [json.loads(line) for line in open(out / 'records.jsonl')]
    result = {'label': label, 'set': sets, 'minutes': (time.time() - t0) / 60,
              'single view': summary(records, 'single view'), 'full surface': summary(records, sv.FULL_SURFACE)}
    (out / 'sweep.json').write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
