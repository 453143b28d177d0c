#!/usr/bin/env python3
"""Compare candidate checkpoints on the two protocols a retrain is judged by (issues 13/14):
the peers' protocol of ``scripts/bench_peer_metrics.py`` (full clouds, every grasp simulated)
and the single-view protocol of ``dcgrasp benchmark --single-view``, from runs made with the
same code, one pair of output directories per checkpoint:

    python scripts/bench_peer_metrics.py --out out/cmp/peers_NAME --no-baseline --checkpoint CKPT
    dcgrasp benchmark --single-view --checkpoint CKPT --out out/cmp/sv_NAME --no-progress
    python scripts/compare_checkpoints.py --runs out/cmp --names shipped ft scratch \\
        --json docs/benchmark/retrain_v2.json --markdown

Prints a Markdown table (one row per checkpoint and stage) and writes the figures as JSON.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

PEER_KEYS = ('pen_pct', 'pen_5mm_pct', 'max_pen_mm', 'vcon_pct', 'r_dist_mm', 'angle_deg', 'iv_grasptta_cm3')
VIEW_CONDITIONS = ('full surface', 'single view')


def peers_figures(run: Path) -> dict:
    """Per stage (Init, GE-opt): the means of PEER_KEYS, the simulation displacement (mean,
    median, share of drops over 5 cm) and Div (mean over cells) of a peers run's records."""
    recs = [json.loads(line) for line in (run / 'records.jsonl').read_text().splitlines() if line.strip()]
    out = {}
    for row in ('Init', 'GE-opt'):
        rs = [r for r in recs if r['row'] == row]
        if not rs:
            continue
        d = {'grasps': len(rs)}
        for k in PEER_KEYS:
            v = [r[k] for r in rs if r.get(k) is not None]
            d[k] = float(np.mean(v)) if v else None
        sim = np.array([r['sim_displacement_cm'] for r in rs if r.get('sim_displacement_cm') is not None])
        d.update(sim_mean_cm=float(sim.mean()), sim_median_cm=float(np.median(sim)),
                 sim_drop_5cm_pct=float((sim > 5.0).mean() * 100.0))
        divs = {tuple(r['cell']): r['div_mm'] for r in rs if r.get('div_mm') is not None}
        d['div_mm'] = float(np.mean(list(divs.values()))) if divs else None
        out[row] = d
    return out


def view_figures(run: Path) -> dict:
    """Per condition of VIEW_CONDITIONS: GE-opt Pen 1 cm / 5 mm, F-Con, r-Dist and the best
    grasp's depth of a single-view run."""
    summary = json.loads((run / 'single_view.json').read_text())['summary']['conditions']
    out = {}
    for cond in VIEW_CONDITIONS:
        if cond not in summary:
            continue
        c, g = summary[cond], summary[cond]['GE-opt']
        out[cond] = {k: g[k]['mean'] for k in ('pen_pct', 'pen_5mm_pct', 'fcon_pct', 'r_dist_mm')}
        out[cond].update(best_max_pen_mm=c['best_max_pen_mm']['max'],
                         best_deeper_than_5mm_pct=c['best_max_pen_mm']['deeper_than_5mm_pct'])
    return out


def markdown(figures: dict) -> str:
    def f(x, nd=2):
        return 'n/a' if x is None else f'{x:.{nd}f}'
    lines = ['| checkpoint | stage | Pen 1 cm [%] | Pen 5 mm [%] | V-Con [%] | r-Dist [mm] | Angle [deg] | '
             'IV GraspTTA [cm3] | sim. mean / median [cm] | drop > 5 cm [%] | Div [mm] | single view: Pen 1 cm / '
             '5 mm [%], F-Con [%], r-Dist [mm], deepest best [mm] |', '|' + '---|' * 12]
    for name, fig in figures.items():
        sv = fig['single_view'].get('single view', {})
        for row, d in fig['peers'].items():
            view = (f'{f(sv.get("pen_pct"), 1)} / {f(sv.get("pen_5mm_pct"), 1)}, {f(sv.get("fcon_pct"), 1)}, '
                    f'{f(sv.get("r_dist_mm"), 1)}, {f(sv.get("best_max_pen_mm"), 1)}') if row == 'GE-opt' and sv else ''
            lines.append(f'| {name} | {row} | {f(d["pen_pct"], 1)} | {f(d["pen_5mm_pct"], 1)} | {f(d["vcon_pct"], 1)} | '
                         f'{f(d["r_dist_mm"])} | {f(d["angle_deg"])} | {f(d["iv_grasptta_cm3"])} | '
                         f'{f(d["sim_mean_cm"])} / {f(d["sim_median_cm"])} | {f(d["sim_drop_5cm_pct"], 1)} | '
                         f'{f(d["div_mm"], 1)} | {view} |')
    return '\n'.join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--runs', required=True, help='directory holding peers_NAME/ and sv_NAME/ per checkpoint')
    p.add_argument('--names', nargs='+', required=True, help='checkpoint names, in table order')
    p.add_argument('--json', default=None, help='write the figures here')
    p.add_argument('--markdown', action='store_true', help='print the Markdown table')
    args = p.parse_args(argv)
    runs = Path(args.runs)
    figures = {}
    for name in args.names:
        peers, sv = runs / f'peers_{name}', runs / f'sv_{name}'
        missing = [str(d) for d in (peers, sv) if not d.is_dir()]
        if missing:
            print(f'compare_checkpoints: {name}: missing {", ".join(missing)}')
            return 2
        meta = json.loads((sv / 'single_view.json').read_text())
        figures[name] = {'checkpoint': (meta.get('checkpoints') or {}).get('ours', {}).get('path'),
                         'peers': peers_figures(peers), 'single_view': view_figures(sv)}
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1) + '\n')
    if args.markdown or not args.json:
        print(markdown(figures))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
