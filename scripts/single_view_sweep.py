#!/usr/bin/env python3
"""A shorter single-view protocol for sweeping settings (issue 13): the four elevations of the
'single view' condition (25, 40, 55 deg and face-on, sigma 1.5 mm; no table-leftover or
sigma-3-mm rows) and the full-surface row, every request with the table plane, 8 samples each,
scored against the full mesh by the protocol's own code (:mod:`dcgrasp_ros.core.evaluation.single_view`).

    python scripts/single_view_sweep.py LABEL [FIELD=VALUE ...]      # PipelineConfig / refinement.FIELD
    python scripts/single_view_sweep.py --noise-mm 3 LABEL ...         # the views at sigma 3 mm

Prints Pen 1 cm / 5 mm, F-Con, r-Dist (and per direction side), the published best grasps
deeper than 5 mm and the deepest of them, the share of samples below the table, and writes the
records to out/sweep/LABEL. About 3 minutes on one core."""
import json
import sys
import time
from pathlib import Path

from dcgrasp_ros.core.evaluation import single_view as sv
from dcgrasp_ros.core.evaluation.benchmark import run_single_view
from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides

ELEVATIONS = (25.0, 40.0, 55.0, 0.0)


def summary(result, condition):
    """The figures of one condition from the protocol's own summary (``summarize_single_view``)."""
    s = result['summary']
    group = s['conditions'][condition]
    mean = lambda g, k: g['GE-opt'][k]['mean']  # noqa: E731
    best = group['best_max_pen_mm']
    return {'pen_1cm_pct': mean(group, 'pen_pct'), 'pen_5mm_pct': mean(group, 'pen_5mm_pct'),
            'fcon_pct': mean(group, 'fcon_pct'), 'r_dist_mm': mean(group, 'r_dist_mm'),
            'angle_deg': mean(group, 'angle_deg'),
            'r_dist_mm_by_side': {side: mean(g, 'r_dist_mm') for side, g in s['sides'][condition].items()},
            'best_deeper_than_5mm': f"{round(best['deeper_than_5mm_pct'] * group['requests'] / 100)} / {group['requests']}",
            'deepest_best_mm': best['max'], 'samples_below_table_pct': group['samples_below_table_pct']}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(__doc__)
        return 2
    noise_m = 0.0015
    if argv[0] == '--noise-mm':
        noise_m, argv = float(argv[1]) / 1000.0, argv[2:]
    label, sets = argv[0], argv[1:]
    views = tuple(sv.ViewSpec(e, noise_m) for e in ELEVATIONS)
    cfg = sv.SingleViewConfig(conditions=(sv.Condition('single view', views),),
                              pipeline_overrides=parse_pipeline_overrides(sets) if sets else ())
    out = Path('out/sweep') / label
    t0 = time.time()
    run = run_single_view(cfg, out_dir=out, log=lambda s: None)
    result = {'label': label, 'set': sets, 'noise_mm': noise_m * 1000.0, 'minutes': (time.time() - t0) / 60,
              'single view': summary(run, 'single view'), 'full surface': summary(run, sv.FULL_SURFACE)}
    (out / 'sweep.json').write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
