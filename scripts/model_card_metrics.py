#!/usr/bin/env python3
"""Write every measured number of MODEL_CARD.md and README.md from one benchmark summary,
so that no number there is typed by hand.

    python scripts/model_card_metrics.py docs/benchmark/summary.json \
        --model-card MODEL_CARD.md --readme README.md
    python scripts/model_card_metrics.py out/benchmark/benchmark.json \
        --node-latency out/latency.json --summary docs/benchmark/summary.json \
        --model-card MODEL_CARD.md --readme README.md          # after a new benchmark run
    python scripts/model_card_metrics.py docs/benchmark/summary.json --check \
        --model-card MODEL_CARD.md --readme README.md          # exit 1 if a region was edited

The input is a full `dcgrasp benchmark` result or the committed summary
(docs/benchmark/summary.json: the subset these texts need, plus the node latency of
scripts/bench_node_latency.py and the earlier runs the prose compares with). Each file gets
its generated regions replaced (``<!-- BEGIN GENERATED: name -->``, the same markers as
BENCHMARKS.md): MODEL_CARD.md ``model-checkpoints``, ``model-training-data``,
``model-training-run``, ``model-metrics``, ``model-reading`` and ``model-limits-corpus``; README.md
``corpus-summary``, ``model-card-summary``, ``benchmark-source``, ``benchmark-summary``,
``benchmark-speed``, ``corpus-limits``, ``benchmark-limits`` and ``torus-limits``.
Without a file argument the text is printed.

Sources besides the summary: the corpus numbers come from docs/corpus/manifest_summary.json
(written by `dcgrasp corpus --report docs/corpus`), the training numbers from the shipped
checkpoints (``training_summary`` of dcgrasp_ros/weights/{dcgrasp,baseline}/config.json and the
size of model.safetensors, MB = 10^6 bytes), the torus figures from the per-scale cells of the
summary (``cells``: from a full benchmark result, or re-measured with

    python scripts/bench_object_cells.py --objects torus --samples 16 --json out/torus_cells.json
    python scripts/model_card_metrics.py docs/benchmark/summary.json --cells out/torus_cells.json \
        --summary docs/benchmark/summary.json --model-card MODEL_CARD.md --readme README.md ).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Dict, List, Optional

from dcgrasp_ros.core.evaluation.markdown import MARKER_BEGIN, MARKER_END, fmt, update_benchmarks_md
from dcgrasp_ros.core.evaluation.paper import PAPER_GROUP, load_paper_tables, paper_row, verdict

SUMMARY_SCHEMA = 'dcgrasp-benchmark-summary/1'
REPO = Path(__file__).resolve().parents[1]
SUMMARY = REPO / 'docs' / 'benchmark' / 'summary.json'

GROUPS = {'training_like': 'mug, can, smartphone', 'unseen': 'apple, doorknob, torus'}
STAGES = {'Init': 'Init (diffusion)', 'GE-opt': 'GE-opt (refined)'}
COLUMNS = (('pen_pct', 'Pen 1 cm [%]', False), ('pen_5mm_pct', 'Pen 5 mm [%]', False),
           ('max_pen_mm', 'max pen. [mm]', False), ('fcon_pct', 'F-Con 1 cm [%]', False),
           ('fcon_5mm_pct', 'F-Con 5 mm [%]', False), ('r_dist_mm', 'r-Dist [mm]', True),
           ('angle_deg', 'Angle [deg]', True))


def _all_rows(result: dict) -> dict:
    return {g: v.get('All', {}) for g, v in result['quality']['tables']['table1'].items()}


def model_card_text(result: dict) -> str:
    git = result.get('git', {})
    rev = (git.get('revision') or 'unknown')[:7] + (' (dirty)' if git.get('dirty') else '')
    sizing = result.get('sizing', {})
    cmd = result.get('command_line') or 'dcgrasp benchmark'
    cmd = ' '.join(cmd) if isinstance(cmd, list) else str(cmd)
    cmd = re.sub(r'^\S*dcgrasp\S*', 'dcgrasp', cmd)
    machine = result.get('machine', {})
    lines = [f'Measured by `{cmd}` (git {rev}, {str(result.get("created", ""))[:10]}, '
             f'{machine.get("logical_cpus", "?")}-core CPU, device {machine.get("device", "?")}) '
             'on the six evaluation objects the model never saw, 70-120 % scale, '
             f'**{sizing.get("samples_per_cell", "?")} samples per object and scale** (the '
             'paper uses 64), controls: direction uniform on the sphere, r ~ N(8, 1.5) cm '
             'clipped to [4, 12] cm, β ~ N(0, I). Mean (std) over samples; every table is in '
             'BENCHMARKS.md beside the paper\'s numbers.', '',
             '| objects | stage | ' + ' | '.join(c[1] for c in COLUMNS) + ' |',
             '|---|---|' + '---:|' * len(COLUMNS)]
    for group, rows in _all_rows(result).items():
        for stage, title in STAGES.items():
            cells = []
            for key, _, with_std in COLUMNS:
                cell = rows.get(stage, {}).get(key)
                cells.append(fmt(cell if with_std or not cell else {'mean': cell.get('mean')}))
            lines.append(f'| {GROUPS.get(group, group)} | {title} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def readme_text(result: dict, paper: dict) -> str:
    rows = _all_rows(result)

    def ours(group, stage, key):
        return (rows.get(group, {}).get(stage, {}).get(key) or {}).get('mean')

    def theirs(group, stage, key):
        row = paper_row(paper, 'table1', PAPER_GROUP[group], 'All', stage) or {}
        return (row.get(key) or {}).get('mean')

    def num(x, unit, nd=1):
        return '–' if x is None else f'{x:.{nd}f}{unit}'

    def pair(g, stage, key, unit, nd=1):
        return num(ours(g, stage, key), unit, nd), num(theirs(g, stage, key), unit, nd)
    lines = [f'| | training-like objects ({GROUPS["training_like"]}) | unseen objects '
             f'({GROUPS["unseen"]}) |', '|---|---|---|']
    pen, fcon, dist = ['Pen (1 cm), Init → GE-opt'], ['F-Con (1 cm), GE-opt'], \
        ['r-Dist / Angle, GE-opt']
    for g in ('training_like', 'unseen'):
        (oi, pi), (og, pg) = pair(g, 'Init', 'pen_pct', ' %'), pair(g, 'GE-opt', 'pen_pct', ' %')
        pen.append(f'{oi} → {og} (paper {pi} → {pg})')
        of, pf = pair(g, 'GE-opt', 'fcon_pct', ' %', 0)
        fcon.append(f'{of} (paper {pf})')
        (orr, prr), (oa, pa) = pair(g, 'GE-opt', 'r_dist_mm', ' mm'), \
            pair(g, 'GE-opt', 'angle_deg', '°')
        dist.append(f'{orr} / {oa} (paper {prr} / {pa})')
    return '\n'.join(lines + ['| ' + ' | '.join(r) + ' |' for r in (pen, fcon, dist)])


# --------------------------------------------------------------------------------------
# prose: every number below comes from the summary
# --------------------------------------------------------------------------------------
def _mean(rows: dict, group: str, stage: str, key: str) -> Optional[float]:
    return ((rows.get(group, {}).get(stage, {}) or {}).get(key) or {}).get('mean')


def _span(values, nd: int = 0, unit: str = '') -> str:
    """'lo-hi' of the values at nd decimals ('x' when both print the same)."""
    lo, hi = (f'{v:.{nd}f}' for v in sorted(values))
    return (lo if lo == hi else f'{lo}-{hi}') + unit


def _both(rows: dict, stage: str, key: str) -> List[float]:
    return [_mean(rows, g, stage, key) for g in ('training_like', 'unseen')]


def _paper_both(paper: dict, stage: str, key: str) -> List[float]:
    return [((paper_row(paper, 'table1', PAPER_GROUP[g], 'All', stage) or {}).get(key) or {}).get('mean')
            for g in ('training_like', 'unseen')]


def _command(cmd: str) -> str:
    """The benchmark command without its output and checkpoint paths."""
    cmd = re.sub(r'^\S*dcgrasp\S*', 'dcgrasp', str(cmd))
    cmd = re.sub(r' --(out|checkpoint|baseline-checkpoint) \S+', '', cmd)
    return cmd.replace(' --no-progress', '')


VERDICT_METRICS = (('pen_pct', 'Pen', ' %', 1), ('fcon_pct', 'F-Con', ' %', 0), ('r_dist_mm', 'r-Dist', ' mm', 1),
                   ('angle_deg', 'Angle', '°', 1))
GROUP_WORDS = {'training_like': 'the training-like objects', 'unseen': 'the unseen objects'}


def _verdict_phrases(rows: dict, paper: dict) -> Dict[str, List[str]]:
    """{'ahead' | 'on par' | 'behind': ['Pen for the unseen objects (2.1 vs 0.0 %)', ...]}."""
    out: Dict[str, List[str]] = {}
    for key, label, unit, nd in VERDICT_METRICS:
        per = {}
        for g in ('training_like', 'unseen'):
            ours = rows.get(g, {}).get('GE-opt', {}).get(key)
            theirs = (paper_row(paper, 'table1', PAPER_GROUP[g], 'All', 'GE-opt') or {}).get(key)
            v = verdict(key, ours, theirs)
            if v in ('ahead', 'on par', 'behind'):
                per[g] = (v, f'{ours["mean"]:.{nd}f}', f'{theirs["mean"]:.{nd}f}')
        if len(per) == 2 and per['training_like'][0] == per['unseen'][0]:
            (v, o1, p1), (_, o2, p2) = per['training_like'], per['unseen']
            out.setdefault(v, []).append(f'on {label} for both groups ({o1} / {o2} vs {p1} / {p2}{unit})')
            continue
        for g, (v, o, p) in per.items():
            out.setdefault(v, []).append(f'on {label} for {GROUP_WORDS[g]} ({o} vs {p}{unit})')
    return out


def _join(items: List[str]) -> str:
    return items[0] if len(items) == 1 else ', '.join(items[:-1]) + ' and ' + items[-1]


GRABNET_SIM_CM = 2.34
"""GrabNet's published simulation displacement (issue 14's table), cm."""


def _versus(values: List[float], reference: float) -> str:
    """'better than' / 'worse than' / 'on both sides of' a lower-is-better reference."""
    if max(values) < reference:
        return 'better than'
    if min(values) > reference:
        return 'worse than'
    return 'on both sides of'


def model_card_reading(summary: dict, paper: dict) -> str:
    """The 'Reading' paragraph and the latency paragraph of the model card."""
    b = summary['benchmark']
    rows = _all_rows(b)
    fcon = _both(rows, 'GE-opt', 'fcon_pct')
    contact = ('every grasp is in contact within 1 cm' if min(fcon) >= 100.0 - 1e-9
               else f'{_span(fcon, 0, " %")} of the grasps are in contact within 1 cm')
    phrases = _verdict_phrases(rows, paper)
    compared = '; '.join(f'{v} {_join(phrases[v])}' for v in ('ahead', 'on par', 'behind') if v in phrases)
    vcon, vcon_p = _both(rows, 'GE-opt', 'vcon_pct'), _paper_both(paper, 'GE-opt', 'vcon_pct')
    div, div_p = _both(rows, 'GE-opt', 'div_mm'), _paper_both(paper, 'GE-opt', 'div_mm')
    fewer = ': our grasps touch with fewer vertices' if max(vcon) < min(vcon_p) else ''
    sim = _both(rows, 'GE-opt', 'sim_displacement_cm')
    earlier = summary['earlier']['corpus3k']
    old = earlier['table1_all']
    old_m = {k: ' / '.join(f'{_mean(old, g, "GE-opt", k):.1f}' for g in ('training_like', 'unseen'))
             for k in ('pen_pct', 'r_dist_mm', 'angle_deg')}
    sp = next(e for e in b['speed']['num_samples'] if e['num_samples'] == 8)
    nl = summary['node_latency']
    ms = lambda e, k, s='median': f'{e[k][s] * 1000:.0f}'  # noqa: E731
    return '\n'.join([
        'Reading: the initial candidates follow the controls (hand direction within about '
        f'{_span(_both(rows, "Init", "angle_deg"), 0, "°")}, root distance within about '
        f'{_span(_both(rows, "Init", "r_dist_mm"), 0, " mm")} of the request); after refinement {contact} and '
        f'the mean deepest penetration is {_span(_both(rows, "GE-opt", "max_pen_mm"), 1, " mm")}. Compared with '
        f'the paper (captured human data), Ours (GE-opt) over all scales is {compared}. V-Con is '
        f'{_span(vcon, 0, " %")} vs {_span(vcon_p, 0, " %")}{fewer}; diversity {_span(div, 0)} vs '
        f'{_span(div_p, 0, " mm")}. Simulation displacement (PyBullet, first grasp per request): '
        f'{_span(sim, 1, " cm")}, {_versus(sim, GRABNET_SIM_CM)} GrabNet\'s {GRABNET_SIM_CM} cm quoted '
        'in the field. The weights trained on the earlier 3k-grasp corpus gave, in a '
        f'{earlier["samples_per_cell"]}-sample run of the same protocol, Pen {old_m["pen_pct"]} %, r-Dist '
        f'{old_m["r_dist_mm"]} mm and Angle {old_m["angle_deg"]}° after refinement.',
        '',
        f'End-to-end latency ({sp["num_samples"]} grasps, {b["config"]["num_points"]:,} points, 3-branch guidance, '
        f'{b["config"].get("ddim_steps") or 10} DDIM steps, refinement): {ms(sp, "total_s")} ms in the pipeline (sampling {ms(sp, "sampling_s")} ms + '
        f'refinement {ms(sp, "refinement_s")} ms, this benchmark run); {ms(nl, "latency_s")} ms median (p90 '
        f'{ms(nl, "latency_s", "p90")} ms) from a separate ROS client over DDS (`scripts/bench_node_latency.py`, '
        'BENCHMARKS.md).'])


def readme_source(summary: dict) -> str:
    b = summary['benchmark']
    return (f'Measured here ({b["machine"].get("logical_cpus", "?")}-core CPU), generated into '
            '[BENCHMARKS.md](BENCHMARKS.md) by\n`dcgrasp benchmark` (paper protocol, '
            f'{b["sizing"]["samples_per_cell"]} samples per object and scale in the committed run) and\n'
            '`scripts/bench_node_latency.py`:')


def readme_speed(summary: dict) -> str:
    b, nl = summary['benchmark'], summary['node_latency']
    sp = next(e for e in b['speed']['num_samples'] if e['num_samples'] == nl['samples'])
    ms = lambda e, k, s='median': f'{e[k][s] * 1000:.0f}'  # noqa: E731
    return '\n'.join([
        f'| speed ({nl["samples"]} grasps, {b["config"]["num_points"]:,}-point cloud) | measured |', '|---|---|',
        f'| pipeline end to end (sampling {ms(sp, "sampling_s")} ms + refinement {ms(sp, "refinement_s")} ms) '
        f'| {ms(sp, "total_s")} ms |',
        '| node, request to result from another process over DDS (median / p90) | '
        f'{ms(nl, "latency_s")} / {ms(nl, "latency_s", "p90")} ms |'])


def readme_limits(summary: dict, paper: dict) -> str:
    b, nl = summary['benchmark'], summary['node_latency']
    rows = _all_rows(b)
    full = summary['earlier']['full64']
    return '\n'.join([
        '- In the committed benchmark the grasps touch the object with fewer vertices than the paper\'s (V-Con '
        f'{_span(_both(rows, "GE-opt", "vcon_pct"), 0, " %")} vs {_span(_paper_both(paper, "GE-opt", "vcon_pct"), 0, " %")}'
        '), are less diverse, and follow the root distance within about '
        f'{_span(_both(rows, "Init", "r_dist_mm"), 0, " mm")}.',
        f'- The committed benchmark uses {b["sizing"]["samples_per_cell"]} samples per object and scale '
        f'({b["timing"]["total_s"] / 60:.0f} minutes here with `{_command(b["command_line"])}`); the full '
        f'{full["samples_per_cell"]}-sample protocol took {full["timing"]["total_s"] / 60:.0f} minutes with the '
        'earlier weights. The paper\'s numbers come from captured human grasps on real objects; ours are measured '
        'on procedural stand-ins of its evaluation objects, so comparisons are indicative.',
        f'- The node\'s request-to-result latency (about {nl["latency_s"]["median"]:.2f} s for {nl["samples"]} '
        'grasps) is dominated by the refinement on the CPU; `device: cuda` is supported in code but was not '
        'measured here.'])


# --------------------------------------------------------------------------------------
# corpus and training prose: docs/corpus/manifest_summary.json and the shipped checkpoints
# --------------------------------------------------------------------------------------
CORPUS_SUMMARIES = (REPO / 'docs' / 'corpus' / 'manifest_summary.json',
                    REPO / 'docs' / 'corpus' / 'v2' / 'manifest_summary.json')
"""The corpora in the order the shipped weights met them: v1 (preset ``default``, the first
training run) and v2 (preset ``v2``, the warm-started fine-tune). A checkpoint trained in one
stage reads the last one only."""
CORPUS_DIRS = {'default': 'data/corpus', 'v2': 'data/corpus_v2'}
CORPUS_READMES = {'default': 'docs/corpus/README.md', 'v2': 'docs/corpus/v2/README.md'}
RUN_NAMES = {'default': 'v2', 'v2': 'v4'}
"""The run directories (``runs/dcgrasp_<name>``, ``runs/baseline_<name>``) of a single-stage
training on a corpus preset."""
CORPUS_FILTERS = {
    'default': 'filtered (penetration ≤ 4 mm, contact within 5 mm, joint limits,\na stability energy)',
    'v2': 'filtered (penetration ≤ 4 mm, contact within 5 mm, joint limits, a\nstability energy) and kept '
          'only in force closure (Ferrari-Canny ε ≥ 0)'}
WEIGHTS_DIR = REPO / 'dcgrasp_ros' / 'weights'
CHECKPOINTS = ('dcgrasp', 'baseline')
WORDS = ('no', 'one', 'two', 'three', 'four', 'five', 'six', 'seven', 'eight', 'nine', 'ten', 'eleven', 'twelve')
FAMILY_WORDS = {'superquadric': 'superquadrics', 'ellipsoid': 'ellipsoids', 'rounded_box': 'rounded boxes',
                'slab': 'slabs', 'cylinder': 'cylinders', 'capsule': 'capsules', 'frustum': 'frusta',
                'bottle': 'bottles', 'vase': 'vases', 'torus': 'tori', 'bar': 'bars', 'handle': 'bent handles',
                'cup': 'cups with handles', 'convex_hull': 'convex hulls'}


def _signature(version: str) -> str:
    """The corpus build signature of a ``training_data_version`` ('corpus-v1-<signature>')."""
    return str(version).rsplit('-', 1)[-1]


def load_sources(corpus=None, weights: Path = WEIGHTS_DIR) -> dict:
    """The committed files the corpus and training prose reads: each shipped checkpoint's
    config.json and the size of its weights file, and the manifest summary of the corpus of
    each of its training stages, matched by build signature among :data:`CORPUS_SUMMARIES`
    (``corpus``: a manifest summary path that replaces the last stage's)."""
    ckpts = {}
    for name in CHECKPOINTS:
        d = Path(weights) / name
        ckpts[name] = {'config': json.loads((d / 'config.json').read_text()),
                       'weights_bytes': (d / 'model.safetensors').stat().st_size}
    config = ckpts['dcgrasp']['config']
    warm = config['training_summary'].get('warm_start') or {}
    versions = ([warm['training_data_version']] if warm else []) + [config['training_data_version']]
    known = {}
    for path in CORPUS_SUMMARIES:
        if path.is_file():
            data = json.loads(path.read_text())
            known[str(data.get('signature'))] = data
    corpora = []
    for v in versions:
        if _signature(v) not in known:
            raise SystemExit(f'[model_card_metrics] no manifest summary among {[str(p) for p in CORPUS_SUMMARIES]} '
                             f'has the signature of training data {v!r}')
        corpora.append(known[_signature(v)])
    if corpus is not None:
        corpora[-1] = json.loads(Path(corpus).read_text())
    return {'corpus': corpora[-1], 'corpora': corpora, 'checkpoints': ckpts}


def _word(n: int) -> str:
    return WORDS[n] if 0 <= n < len(WORDS) else f'{n:,}'


def _sci(x: float) -> str:
    """1.5e-3 for 0.0015."""
    mant, exp = f'{x:.1e}'.split('e')
    return f'{mant.rstrip("0").rstrip(".")}e{int(exp)}'


def _pct(x: float, nd: int = 0) -> str:
    return f'{x * 100:.{nd}f} %'


def _thousands(n: int) -> str:
    return f'{n / 1000:.0f}k'


def _summary_of(sources: dict, name: str) -> dict:
    return sources['checkpoints'][name]['config']['training_summary']


def _corpus_facts(sources: dict, corpus: Optional[dict] = None) -> dict:
    """The corpus numbers the prose quotes, formatted, from a manifest summary (default: the
    corpus of the last training stage)."""
    c = sources['corpus'] if corpus is None else corpus
    types = {t: v for t, v in c['acceptance_per_type'].items() if v['attempts'] > 0}
    rare = min(types, key=lambda t: types[t]['accepted'])
    families = c['preset']['families']
    preset = c['preset']['name']
    return {'grasps': f'{c["num_samples"]:,}', 'grasps_k': _thousands(c['num_samples']),
            'objects': f'{c["num_objects"]:,}', 'families': len(families),
            'family_words': ', '.join(FAMILY_WORDS.get(f, f) for f in families),
            'types': _word(len(types)), 'type_words': ', '.join(t.replace('_', ' ') for t in types),
            'minutes': f'{c["build_time_s"] / 60:.0f}', 'per_s': f'{c["accepted_per_s"]:.1f}',
            'acceptance': _pct(c['acceptance_rate']), 'preset': preset, 'seed': c['seed'],
            'dir': CORPUS_DIRS.get(preset, f'data/corpus_{preset}'),
            'readme': CORPUS_READMES.get(preset, 'docs/corpus/README.md'),
            'filters': CORPUS_FILTERS.get(preset, CORPUS_FILTERS['default']),
            'run': RUN_NAMES.get(preset, preset), 'views': _views_of(c),
            'rare_type': rare.replace('_', ' '), 'rare_share': _pct(types[rare]['accepted'] / c['num_samples'])}


def _minutes(summaries: List[dict]) -> str:
    """The span of the wall times of training runs, in minutes ('25' or '24-26')."""
    return _span([s['wall_s'] / 60 for s in summaries])


def _stages(summary: dict) -> List[dict]:
    """The training summaries of a checkpoint's stages, first to last (a warm-started run
    carries the summary of the run it started from)."""
    prior = (summary.get('warm_start') or {}).get('training_summary')
    return ([prior] if prior else []) + [summary]


def _training_facts(sources: dict) -> dict:
    """The training numbers the prose quotes, formatted, from the checkpoints' config.json."""
    ts = {n: _summary_of(sources, n) for n in CHECKPOINTS}
    stages = {n: _stages(t) for n, t in ts.items()}
    tc = ts['dcgrasp']['train_config']
    mb = [sources['checkpoints'][n]['weights_bytes'] / 1e6 for n in CHECKPOINTS]
    version = sources['checkpoints']['dcgrasp']['config']['training_data_version']
    total = [{'wall_s': sum(s['wall_s'] for s in st)} for st in stages.values()]
    return {'minutes': _minutes(list(ts.values())), 'mb_each': _span(mb, 0, ' MB'),
            'total_minutes': _minutes(total),
            'first_minutes': _minutes([st[0] for st in stages.values()]),
            'last_minutes': _minutes([st[-1] for st in stages.values()]),
            'mb': {n: f'{v:.1f} MB' for n, v in zip(CHECKPOINTS, mb)},
            'params': {n: f'{t["num_parameters"] / 1e6:.2f} M' for n, t in ts.items()},
            'threads': tc['num_threads'], 'seed': tc['seed'], 'budget': f'{tc["time_budget_s"]:g}',
            'version': version, 'signature': _signature(version), 'tc': tc, 'ts': ts,
            'stages': stages, 'warm': len(stages['dcgrasp']) > 1,
            'train_k': _thousands(ts['dcgrasp']['num_train_samples'])}


def _train_command(t: dict, stage: int = -1, corpus: Optional[dict] = None) -> str:
    """The command of a training stage of the DCGrasp checkpoint (default: the last)."""
    s = t['stages']['dcgrasp'][stage]
    tc = s['train_config']
    data = corpus['dir'] if corpus else 'data/corpus'
    last = stage in (-1, len(t['stages']['dcgrasp']) - 1)
    if t['warm']:
        out = 'runs/dcgrasp_v4' if last else 'runs/dcgrasp_v2'
    else:
        out = f'runs/dcgrasp_{corpus["run"]}' if corpus else 'runs/dcgrasp_v2'
    cmd = (f'dcgrasp train --data {data} --out {out} --config default --threads {tc["num_threads"]} '
           f'--seed {tc["seed"]} --time-budget {tc["time_budget_s"]:g}')
    if tc.get('view_share'):
        cmd += f' --view-share {tc["view_share"]:g}'
    if tc.get('init_from'):
        cmd += f' --init-from runs/dcgrasp_v2/final --lr {_sci(tc["lr"])}'
    return cmd


def _corpus_command(c: dict) -> str:
    return f'dcgrasp corpus --out {c["dir"]} --preset {c["preset"]} --seed {c["seed"]} --workers 2'


def readme_corpus(sources: dict) -> str:
    if _two_stage(sources):
        return _readme_corpora(sources)
    c = _corpus_facts(sources)
    return '\n'.join([
        f'No human grasp data set can be had here, so the corpus is synthesised by optimisation on {c["families"]}',
        f'families of procedural objects (never the evaluation objects), {c["types"]} grasp types, filtered for',
        'penetration, contact, joint limits and stability:',
        f'`{_corpus_command(c)}` (or `dcgrasp dataset`)',
        f'gave **{c["grasps"]} grasps on {c["objects"]} objects in {c["minutes"]} min** here ({c["per_s"]} '
        'accepted grasps/s with',
        f'two worker processes on the 2 cores, acceptance {c["acceptance"]}). The report has the acceptance per',
        'family and grasp type, the distributions, a simulated-stability check and the gallery:',
        f'[{c["readme"]}]({c["readme"]}). The corpus itself is not',
        'committed; the command and seed rebuild it.'])


def readme_model_card(sources: dict) -> str:
    if _two_stage(sources):
        return _readme_model_card_stages(sources)
    t = _training_facts(sources)
    return '\n'.join([
        'The shipped checkpoints (`dcgrasp_ros/weights/dcgrasp`, and the pose-only Baseline in',
        f'`dcgrasp_ros/weights/baseline`, {t["mb_each"]} each) were trained on that corpus on this 2-core CPU in',
        f'{t["minutes"]} minutes each, side by side',
        f'(`{_train_command(t, corpus=_corpus_facts(sources))}`).',
        'Full details, the reproduction commands and the limits are in [MODEL_CARD.md](MODEL_CARD.md).'])


def readme_corpus_limits(sources: dict) -> str:
    if _two_stage(sources):
        return _readme_corpus_limits_stages(sources)
    c, t = _corpus_facts(sources), _training_facts(sources)
    return '\n'.join([
        f'- The training corpus is synthetic ({c["grasps_k"]} grasps on {c["objects"]} procedural objects, '
        f'{c["rare_type"]} grasps only',
        f'  {c["rare_share"]} of it) and the model was trained for {t["minutes"]} minutes on a 2-core CPU. '
        'Some grasps look',
        '  contorted (see the galleries).'])


def _scale_list(scales: List[float]) -> str:
    """'80-120 %' for a run of consecutive protocol scales, else '80, 100 %'."""
    pcts = [round(s * 100) for s in scales]
    steps = {b - a for a, b in zip(pcts, pcts[1:])}
    if len(pcts) > 2 and steps == {10}:
        return f'{pcts[0]}-{pcts[-1]} %'
    return ', '.join(str(p) for p in pcts) + ' %'


def readme_torus_limits(summary: dict) -> str:
    """The torus bullet of README 'Limits', from the per-scale cells of docs/benchmark/summary.json."""
    cells = sorted((c for c in summary['cells']['cells'] if c['object'] == 'torus' and c['row'] == 'GE-opt'),
                   key=lambda c: c['scale'])
    pen = [(c['scale'], c['summary']['pen_pct']) for c in cells]
    hit = [f'{p["mean"]:.0f} % of {p["n"]} grasps at {round(s * 100)} %' for s, p in pen if p['mean'] > 0]
    clean = [s for s, p in pen if p['mean'] == 0]
    if not hit:
        figures = f'Pen 1 cm 0 % at every torus scale, {_scale_list(clean)}'
    else:
        figures = 'Pen 1 cm ' + ', '.join(hit) + ' torus scale' + (f', 0 % at {_scale_list(clean)}' if clean else '')
    return '\n'.join([
        '- Refinement reaches low penetration on thin and concave objects mostly, not always: a hand',
        '  placed through the hole of a small torus can stay there',
        f'  ({figures}).'])


def model_card_checkpoints(sources: dict) -> str:
    t = _training_facts(sources)
    model = sources['checkpoints']['dcgrasp']['config']['model']
    return '\n'.join([
        '| checkpoint | what it predicts | parameters | file |', '|---|---|---|---|',
        f'| `dcgrasp_ros/weights/dcgrasp/` | Distance Profile D (k = {model["profile_size"]}) + translation γ + '
        f'rotations θ_6D ({model["num_joints"]}×6) | {t["params"]["dcgrasp"]} | {t["mb"]["dcgrasp"]} safetensors + '
        'config.json |',
        "| `dcgrasp_ros/weights/baseline/` | the paper's Baseline: γ + θ_6D only (no profile) | "
        f'{t["params"]["baseline"]} | {t["mb"]["baseline"]} |'])


def model_card_training_data(sources: dict) -> str:
    if _two_stage(sources):
        return _model_card_training_data_stages(sources)
    c, t = _corpus_facts(sources), _training_facts(sources)
    ts = t['ts']['dcgrasp']
    return '\n'.join([
        'No captured human grasp data can be had here (the paper uses GraspShape and GRAB). The model',
        f'is trained on the project\'s synthetic corpus (`{c["readme"]}`): **{c["grasps"]} grasps on '
        f'{c["objects"]}',
        f'procedural objects** of {c["families"]} families',
        f'({c["family_words"]}),',
        f'{c["types"]} grasp types ({c["type_words"]}), found by',
        f'optimisation and {c["filters"]}.',
        *([f'Each object is also seen by {_word(c["views"])} virtual depth views; '
           f'{_pct(t["tc"].get("view_share") or 0.0)} of the training samples read a view',
           'instead of the full object (issue 13).'] if c['views'] and t['tc'].get('view_share') else []),
        'Shapes β: 80 % N(0, I), 20 % U[-3, 3]. None of the evaluation objects',
        '(mug, can, smartphone, apple, doorknob, torus) or their generator is used. '
        f'{_pct(t["tc"]["val_fraction"])} of the',
        f'objects ({ts["num_val_samples"]:,} grasps) are held out for validation; {ts["num_train_samples"]:,} '
        'grasps train.'])


def _lambdas(tc: dict) -> str:
    vals = {k: tc[f'lambda_{k}'] for k in ('dp', 'trans', 'rot')}
    if len(set(vals.values())) == 1:
        return ' = '.join(f'λ_{k}' for k in vals) + f' = {next(iter(vals.values())):g}'
    return ', '.join(f'λ_{k} = {v:g}' for k, v in vals.items())


def model_card_training_run(sources: dict) -> str:
    if _two_stage(sources):
        return _model_card_training_run_stages(sources)
    c, t = _corpus_facts(sources), _training_facts(sources)
    ts, tc = t['ts'], t['tc']
    hardware = 'no GPU' if ts['dcgrasp']['device'] == 'cpu' else f'device {ts["dcgrasp"]["device"]}'

    def wall(n):
        return f'{ts[n]["wall_s"]:.0f} s'
    return '\n'.join([
        '| | DCGrasp | Baseline |', '|---|---|---|',
        f'| command | `{_train_command(t, corpus=c)}` | same `--baseline`, `runs/baseline_{c["run"]}` |',
        f'| hardware | this project\'s 2-core CPU ({hardware}), both runs side by side, {_word(t["threads"])} '
        'thread each | same |',
        f'| wall time | {wall("dcgrasp")}'
        + (' (stopped by the time budget)' if ts['dcgrasp']['stopped_by_time_budget'] else '')
        + f' | {wall("baseline")} |',
        '| steps × batch | ' + ' | '.join(f'{ts[n]["steps"]} × {ts[n]["batch_size"]}' for n in CHECKPOINTS) + ' |',
        '| final train / val loss | '
        + ' | '.join(f'{ts[n]["train_loss"]:.3f} / {ts[n]["val_loss"]:.3f}' for n in CHECKPOINTS) + ' |',
        '',
        f'Corpus: `{_corpus_command(c)}` ({c["minutes"]} min',
        f'here; manifest signature `{t["signature"]}`, recorded in the checkpoints as',
        f'`training_data_version: {t["version"]}`). Optimiser AdamW, lr {_sci(tc["lr"])} with '
        f'{tc["warmup_steps"]} warm-up steps and cosine decay to {_pct(tc["min_lr_ratio"])}, weight',
        f'decay {tc["weight_decay"]:g}, EMA {tc["ema_decay"]:g} (the EMA weights ship), loss weights '
        f'{_lambdas(tc)} on',
        f'per-dimension normalised targets. With {t["train_k"]} training grasps the validation loss',
        f'was still falling when the {t["minutes"]}-minute budget stopped the run ({ts["dcgrasp"]["val_loss"]:.3f} '
        f'at step {ts["dcgrasp"]["steps"]}); on the',
        'earlier 3k-grasp corpus it bottomed out early and then rose (overfitting). A longer run is now',
        'the first lever for quality (see Limits).'])


def model_card_limits(sources: dict) -> str:
    if _two_stage(sources):
        return _model_card_limits_stages(sources)
    c, t = _corpus_facts(sources), _training_facts(sources)
    return '\n'.join([
        f'- A synthetic corpus ({c["grasps_k"]} grasps, {c["objects"]} procedural objects) and a short CPU '
        f'training run ({t["minutes"]} min): the model',
        '  follows the controls only approximately and its candidates often need the refinement to',
        '  remove penetration. A `large` preset for both corpus and model exists for a GPU machine but',
        '  has not been run.'])


# --------------------------------------------------------------------------------------
# two training stages: the v1 run, then a warm-started fine-tune on corpus v2
# --------------------------------------------------------------------------------------
def _two_stage(sources: dict) -> bool:
    """Whether the shipped DCGrasp checkpoint was fine-tuned from an earlier run (one corpus per stage)."""
    return len(sources['corpora']) > 1


def _stage_facts(sources: dict) -> List[dict]:
    return [_corpus_facts(sources, c) for c in sources['corpora']]


def _views_of(corpus: dict) -> int:
    return int(corpus['preset'].get('views_per_object') or 0)


def _readme_corpora(sources: dict) -> str:
    c1, c2 = _stage_facts(sources)
    views = _views_of(sources['corpora'][-1])
    return '\n'.join([
        'No human grasp data set can be had here, so the corpora are synthesised by optimisation on '
        f'{c2["families"]}',
        'families of procedural objects (never the evaluation objects), filtered for penetration, contact,',
        f'joint limits and stability. **Corpus v1** ({c1["types"]} grasp types): `{_corpus_command(c1)}`',
        f'gave **{c1["grasps"]} grasps on {c1["objects"]} objects in {c1["minutes"]} min** here ({c1["per_s"]} '
        f'accepted grasps/s, acceptance {c1["acceptance"]}).',
        f'**Corpus v2**, grasps that hold ({c2["types"]} holding types, force closure, {_word(views)} single depth',
        f'views per object): `{_corpus_command(c2)}` gave **{c2["grasps"]} grasps on {c2["objects"]} objects in',
        f'{c2["minutes"]} min** ({c2["per_s"]} accepted grasps/s, acceptance {c2["acceptance"]}); both with two '
        'worker processes',
        'on the 2 cores. The reports have the acceptance per family and grasp type, the distributions, a',
        'simulated-stability check and the gallery: [docs/corpus/README.md](docs/corpus/README.md),',
        '[docs/corpus/v2/README.md](docs/corpus/v2/README.md). The corpora are not committed; the commands',
        'and seeds rebuild them.'])


def _readme_model_card_stages(sources: dict) -> str:
    t = _training_facts(sources)
    _, c2 = _stage_facts(sources)
    return '\n'.join([
        'The shipped checkpoints (`dcgrasp_ros/weights/dcgrasp`, and the pose-only Baseline in',
        f'`dcgrasp_ros/weights/baseline`, {t["mb_each"]} each) were trained on this 2-core CPU in two stages, '
        'each run',
        f'side by side with the other: {t["first_minutes"]} minutes on corpus v1, then a warm-started fine-tune of',
        f'{t["last_minutes"]} minutes on corpus v2',
        f'(`{_train_command(t, -1, c2)}`).',
        'Full details, the reproduction commands and the limits are in [MODEL_CARD.md](MODEL_CARD.md).'])


def _readme_corpus_limits_stages(sources: dict) -> str:
    c1, c2 = _stage_facts(sources)
    t = _training_facts(sources)
    return '\n'.join([
        f'- The training corpora are synthetic ({c1["grasps_k"]} + {c2["grasps_k"]} grasps on {c1["objects"]} + '
        f'{c2["objects"]} procedural objects)',
        f'  and the model was trained for {t["total_minutes"]} minutes in all on a 2-core CPU. Some grasps look',
        '  contorted (see the galleries).'])


def _model_card_training_data_stages(sources: dict) -> str:
    c1, c2 = _stage_facts(sources)
    t = _training_facts(sources)
    ts = t['ts']['dcgrasp']
    views = _views_of(sources['corpora'][-1])
    share = t['tc'].get('view_share') or 0.0
    return '\n'.join([
        'No captured human grasp data can be had here (the paper uses GraspShape and GRAB). The model',
        'is trained in two stages on the project\'s synthetic corpora, procedural objects of',
        f'{c1["families"]} families ({c1["family_words"]}):',
        '',
        f'1. **corpus v1** (`docs/corpus/README.md`): **{c1["grasps"]} grasps on {c1["objects"]} objects**, '
        f'{c1["types"]} grasp types',
        f'   ({c1["type_words"]}), found by optimisation and filtered (penetration ≤ 4 mm, contact within',
        '   5 mm, joint limits, a stability energy);',
        f'2. **corpus v2** (`docs/corpus/v2/README.md`): **{c2["grasps"]} grasps on {c2["objects"]} other objects**, '
        f'{c2["types"]} holding',
        f'   types ({c2["type_words"]}), kept only in force closure (Ferrari-Canny ε ≥ 0), each object also',
        f'   seen by {_word(views)} virtual depth views; {_pct(share)} of the training samples read a view '
        'instead of the',
        '   full object (issue 13).',
        '',
        'Shapes β: 80 % N(0, I), 20 % U[-3, 3]. None of the evaluation objects (mug, can, smartphone,',
        f'apple, doorknob, torus) or their generator is used. {_pct(t["tc"]["val_fraction"])} of the objects of '
        'each corpus',
        f'are held out for validation (v2: {ts["num_val_samples"]:,} grasps; {ts["num_train_samples"]:,} grasps '
        'train).'])


def _model_card_training_run_stages(sources: dict) -> str:
    c1, c2 = _stage_facts(sources)
    t = _training_facts(sources)
    st = t['stages']
    hardware = 'no GPU' if t['ts']['dcgrasp']['device'] == 'cpu' else f'device {t["ts"]["dcgrasp"]["device"]}'

    def cells(i, fmt_one):
        return ' | '.join(fmt_one(st[n][i]) if i < len(st[n]) else 'n/a' for n in CHECKPOINTS)

    def wall(s):
        return f'{s["wall_s"]:.0f} s' + (' (time budget)' if s.get('stopped_by_time_budget') else '')

    def steps(s):
        return f'{s["steps"]} × {s["batch_size"]}'

    def losses(s):
        return f'{s["train_loss"]:.3f} / {s["val_loss"]:.3f}'
    rows = ['| | DCGrasp | Baseline |', '|---|---|---|']
    for i, (name, c) in enumerate((('1 (corpus v1)', c1), ('2 (corpus v2, warm start)', c2))):
        rows += [f'| stage {name} command | `{_train_command(t, i, c)}` | same `--baseline` |',
                 f'| wall time | {cells(i, wall)} |',
                 f'| steps × batch | {cells(i, steps)} |',
                 f'| final train / val loss | {cells(i, losses)} |']
    tc2 = st['dcgrasp'][-1]['train_config']
    lr1 = _sci(st['dcgrasp'][0]['train_config']['lr'])
    budget = ('; both stages were stopped by their time budget'
              if all(s.get('stopped_by_time_budget') for s in st['dcgrasp']) else '')
    rows += [f'| hardware | this project\'s 2-core CPU ({hardware}), the two checkpoints side by side, '
             f'{_word(t["threads"])} thread each | same |', '',
             f'Corpora: `{_corpus_command(c1)}` ({c1["minutes"]} min here) and `{_corpus_command(c2)}` '
             f'({c2["minutes"]} min);',
             f'the checkpoints record the last as `training_data_version: {t["version"]}` and the first in',
             '`training_summary.warm_start`. The fine-tune starts from the stage-1 EMA weights and keeps their',
             f'normalisation (`--init-from`); AdamW, lr {_sci(tc2["lr"])} with {tc2["warmup_steps"]} warm-up steps '
             f'and cosine decay to {_pct(tc2["min_lr_ratio"])},',
             f'weight decay {tc2["weight_decay"]:g}, EMA {tc2["ema_decay"]:g} (the EMA weights ship), loss weights '
             f'{_lambdas(tc2)} on per-dimension',
             f'normalised targets. Stage 1 used lr {lr1}{budget}.']
    return '\n'.join(rows)


def _model_card_limits_stages(sources: dict) -> str:
    c1, c2 = _stage_facts(sources)
    t = _training_facts(sources)
    return '\n'.join([
        f'- Synthetic corpora ({c1["grasps_k"]} + {c2["grasps_k"]} grasps, {c1["objects"]} + {c2["objects"]} '
        f'procedural objects) and short CPU training runs ({t["first_minutes"]} + {t["last_minutes"]} min): the model',
        '  follows the controls only approximately and its candidates often need the refinement to',
        '  remove penetration. A `large` preset for both corpus and model exists for a GPU machine but',
        '  has not been run.'])


# --------------------------------------------------------------------------------------
# summary, regions, command line
# --------------------------------------------------------------------------------------
def summarize(result: dict, previous: Optional[dict] = None, node_latency: Optional[dict] = None) -> dict:
    """The summary of a full benchmark result: what the texts above read, nothing else.
    The node latency and the earlier runs are carried over from `previous` unless given."""
    previous = previous or {}
    t1 = result['quality']['tables']['table1']
    bench = {'source': 'dcgrasp benchmark result', 'command_line': result.get('command_line'),
             'created': result.get('created'), 'git': result.get('git', {}),
             'machine': {k: result.get('machine', {}).get(k) for k in ('logical_cpus', 'device')},
             'sizing': {'samples_per_cell': (result.get('sizing') or {}).get('samples_per_cell')},
             'timing': {'total_s': (result.get('timing') or {}).get('total_s')},
             'config': {'num_points': result['config']['num_points'],
                        'ddim_steps': ((result.get('pipeline_config') or {}).get('ours') or {}).get('ddim_steps')},
             'quality': {'tables': {'table1': {g: {'All': v['All']} for g, v in t1.items()}}},
             'speed': {'num_samples': result['speed']['num_samples']}}
    nl = node_latency if node_latency is not None else previous.get('node_latency')
    if node_latency is not None:
        nl = {k: node_latency.get(k) for k in ('created', 'samples', 'ok', 'requests', 'latency_s')}
    measured = _object_cells(result['quality'].get('cells') or [])
    cells = cells_section(result, 'dcgrasp benchmark result') if measured else previous.get('cells')
    return {'schema': SUMMARY_SCHEMA, 'about': previous.get('about', ''), 'benchmark': bench,
            'node_latency': nl, 'cells': cells, 'earlier': previous.get('earlier', {})}


CELL_OBJECTS = ('torus',)
CELL_ROWS = ('Init', 'GE-opt')


def _object_cells(cells: List[dict]) -> List[dict]:
    """The scale-study cells of CELL_OBJECTS in rows CELL_ROWS, as the summary keeps them."""
    return [{'object': c['object'], 'scale': c['scale'], 'row': c['row'], 'summary': c['summary']}
            for c in cells if c['study'] == 'scales' and c['object'] in CELL_OBJECTS and c['row'] in CELL_ROWS]


def cells_section(result: dict, source: str) -> dict:
    """The per-scale cells of CELL_OBJECTS (rows Init and GE-opt) of a full benchmark result or of
    a scripts/bench_object_cells.py result, with the provenance of the run that measured them."""
    keep = _object_cells(result['quality']['cells'] if 'quality' in result else result.get('cells', []))
    if not keep:
        raise ValueError(f'{source}: no scale-study cells of {", ".join(CELL_OBJECTS)}; expected rows '
                         f'{", ".join(CELL_ROWS)} of the objects {", ".join(CELL_OBJECTS)}')
    ours = (result.get('checkpoints') or {}).get('ours') or {}
    machine = result.get('machine', {})
    return {'source': source, 'command_line': result.get('command_line'), 'created': result.get('created'),
            'git': result.get('git', {}), 'machine': {k: machine.get(k) for k in ('logical_cpus', 'device')},
            'checkpoint_sha256': ours.get('sha256'),
            'samples_per_cell': (result.get('protocol') or result.get('sizing') or {}).get('samples_per_cell'),
            'cells': keep}


def expected_regions(summary: dict, paper: dict, sources: Optional[dict] = None) -> Dict[str, Dict[str, str]]:
    """{'model_card' | 'readme': {region name: body}} generated from a summary and the corpus and
    checkpoint files (`sources`, default: the committed ones, see load_sources)."""
    b = summary['benchmark']
    src = sources if sources is not None else load_sources()
    return {'model_card': {'model-checkpoints': model_card_checkpoints(src),
                           'model-training-data': model_card_training_data(src),
                           'model-training-run': model_card_training_run(src),
                           'model-metrics': model_card_text(b), 'model-reading': model_card_reading(summary, paper),
                           'model-limits-corpus': model_card_limits(src)},
            'readme': {'corpus-summary': readme_corpus(src), 'model-card-summary': readme_model_card(src),
                       'benchmark-source': readme_source(summary), 'benchmark-summary': readme_text(b, paper),
                       'benchmark-speed': readme_speed(summary), 'corpus-limits': readme_corpus_limits(src),
                       'benchmark-limits': readme_limits(summary, paper),
                       'torus-limits': readme_torus_limits(summary)}}


def region_body(text: str, name: str) -> Optional[str]:
    """The text between a region's markers, or None when the file has no such region."""
    begin, end = MARKER_BEGIN.format(name=name), MARKER_END.format(name=name)
    m = re.search(re.escape(begin) + r'\n(.*?)\n' + re.escape(end), text, re.S)
    return m.group(1) if m else None


def stale_regions(path: Path, expected: Dict[str, str]) -> List[str]:
    """The names of the regions of `path` that differ from what the generator writes."""
    text = Path(path).read_text()
    return [name for name, body in expected.items() if region_body(text, name) != body.rstrip()]


def load_summary(path: Path, node_latency: Optional[Path], summary_out: Optional[Path]) -> dict:
    data = json.loads(Path(path).read_text())
    if data.get('schema') == SUMMARY_SCHEMA:
        if node_latency:            # a new node-latency run replaces the summary's
            nl = json.loads(Path(node_latency).read_text())
            data['node_latency'] = {k: nl.get(k) for k in ('created', 'samples', 'ok', 'requests',
                                                          'latency_s')}
        return data
    prev = json.loads(summary_out.read_text()) if summary_out and summary_out.is_file() else \
        json.loads(SUMMARY.read_text()) if SUMMARY.is_file() else None
    nl = json.loads(Path(node_latency).read_text()) if node_latency else None
    return summarize(data, prev, nl)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument('benchmark_json', help='benchmark.json of `dcgrasp benchmark`, or docs/benchmark/summary.json')
    p.add_argument('--node-latency', default=None, metavar='JSON', help='scripts/bench_node_latency.py --json output')
    p.add_argument('--summary', default=None, metavar='summary.json', help='write the summary here')
    p.add_argument('--model-card', default=None, metavar='MODEL_CARD.md')
    p.add_argument('--readme', default=None, metavar='README.md')
    p.add_argument('--cells', default=None, metavar='JSON',
                   help='scripts/bench_object_cells.py output: replaces the per-scale cells of the summary')
    p.add_argument('--corpus', default=None, metavar='manifest_summary.json',
                   help="the last training stage's corpus numbers (default: the summary among "
                        'docs/corpus/manifest_summary.json and docs/corpus/v2/manifest_summary.json '
                        "whose signature the checkpoint's training_data_version names)")
    p.add_argument('--weights', default=str(WEIGHTS_DIR), metavar='DIR',
                   help='the checkpoints dcgrasp/ and baseline/ the training numbers come from '
                        '(default: dcgrasp_ros/weights)')
    p.add_argument('--check', action='store_true', help='change nothing; exit 1 if a region differs')
    args = p.parse_args(argv)
    summary_out = Path(args.summary) if args.summary else None
    summary = load_summary(Path(args.benchmark_json), args.node_latency, summary_out)
    if args.cells:
        summary['cells'] = cells_section(json.loads(Path(args.cells).read_text()),
                                         'scripts/bench_object_cells.py result')
    regions = expected_regions(summary, load_paper_tables(), load_sources(args.corpus, Path(args.weights)))
    targets = [(f, regions[k]) for f, k in ((args.model_card, 'model_card'), (args.readme, 'readme')) if f]
    if args.check:
        stale = [f'{f}: {name}' for f, exp in targets for name in stale_regions(Path(f), exp)]
        for s in stale:
            print(f'[model_card_metrics] stale generated region {s}', file=sys.stderr)
        return 1 if stale else 0
    if summary_out:
        summary_out.write_text(json.dumps(summary, indent=1) + '\n')
    for f, exp in targets:
        update_benchmarks_md(Path(f), exp)
    if not targets:
        print('\n\n'.join(body for r in regions.values() for body in r.values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
