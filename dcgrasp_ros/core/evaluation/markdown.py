"""Markdown of a benchmark result: the quality section (provenance, protocol, comparison with
the paper, Tables 1-4, stricter metrics, ablation, figures), the speed section, and the
marker-delimited regions (``<!-- BEGIN GENERATED: name -->`` ... ``<!-- END GENERATED: name -->``)
that BENCHMARKS.md, MODEL_CARD.md and README.md keep: only those regions are rewritten."""
from __future__ import annotations

import os
from pathlib import Path
import re
from typing import Dict, List, Optional, Sequence

from dcgrasp_ros.core.evaluation.paper import (GROUP_TITLE, PAPER_GROUP, ROW_TITLE, ahead_behind_text, claims,
                                               paper_object_name, paper_row)
from dcgrasp_ros.core.evaluation.records import (ARROW, EXTRA_METRIC_KEYS, MAIN_METRIC_KEYS, METRIC_BY_KEY, ROWS,
                                                 STUDY_ROWS)

MARKER_BEGIN = '<!-- BEGIN GENERATED: {name} -->'
MARKER_END = '<!-- END GENERATED: {name} -->'


# --------------------------------------------------------------------------------------
# formatting
# --------------------------------------------------------------------------------------
def fmt(cell: Optional[dict], digits: int = 2) -> str:
    """'mean (std)' of a summary cell, 'mean' without a std, 'n/a' without a mean."""
    if not cell or cell.get('mean') is None:
        return 'n/a'
    m = float(cell['mean'])
    s = cell.get('std')
    if s is None:
        return f'{m:.{digits}f}'
    return f'{m:.{digits}f} ({float(s):.{digits}f})'


def table_header(first_cols: Sequence[str], keys: Sequence[str]) -> List[str]:
    head = list(first_cols) + [f'{METRIC_BY_KEY[k].label} {ARROW[METRIC_BY_KEY[k].better]}' for k in keys]
    return ['| ' + ' | '.join(head) + ' |', '|' + '|'.join(['---'] * len(first_cols) + ['---:'] * len(keys)) + '|']


def table_row(first: Sequence[str], summary: Optional[dict], keys: Sequence[str]) -> str:
    vals = [fmt((summary or {}).get(k)) for k in keys]
    return '| ' + ' | '.join(list(first) + vals) + ' |'


# --------------------------------------------------------------------------------------
# quality section
# --------------------------------------------------------------------------------------
def _intro(result: dict, paper: dict) -> List[str]:
    """Provenance, protocol, notes, the comparison with the paper and its claims."""
    L = ['## Grasp quality: the paper\'s evaluation protocol', '', _provenance(result), '',
         'Protocol (paper Sec. 4): ' + _protocol_text(result.get('config', {}), result)]
    notes = list(result.get('notes') or [])
    if notes:
        L += ['', 'Notes on this run:'] + [f'- {n}' for n in notes]
    L += ['', '### Where we are ahead of the paper and where behind', '']
    L.extend(ahead_behind_text(result, paper))
    cl = claims(result)
    if cl:
        L += ['', 'The paper\'s qualitative claims, checked on our numbers:', '']
        for text, holds, ev in cl:
            mark = 'holds' if holds else ('does not hold' if holds is not None else 'not measured')
            L.append(f'- {text}: **{mark}** ({ev}).')
    return L


def _table1(tables: dict, cfg: dict, paper: dict) -> List[str]:
    L = ['', '### Table 1: scaled objects, sampled directions, root distances and shapes']
    for group, scales in tables.get('table1', {}).items():
        objs = cfg.get('training_like' if group == 'training_like' else 'unseen', [])
        L += ['', f'**{GROUP_TITLE[group]}** ({", ".join(objs)}; paper: {PAPER_GROUP[group]} objects)', '']
        L.extend(table_header(['Scale', 'Method', 'Source'], MAIN_METRIC_KEYS))
        for scale, rows in scales.items():
            for row in ROWS:
                L.append(table_row([scale, ROW_TITLE[row], 'ours'], rows.get(row), MAIN_METRIC_KEYS))
                pr = paper_row(paper, 'table1', PAPER_GROUP[group], scale, row)
                if pr:
                    L.append(table_row([scale, ROW_TITLE[row], 'paper'], pr, MAIN_METRIC_KEYS))
    return L


def _table2(tables: dict, paper: dict) -> List[str]:
    if not tables.get('table2'):
        return []
    L = ['', '### Table 2: per object, all scales', '']
    L.extend(table_header(['Object', 'Method', 'Source'], MAIN_METRIC_KEYS))
    for obj, rows in tables['table2'].items():
        for row in ROWS:
            L.append(table_row([obj, ROW_TITLE[row], 'ours'], rows.get(row), MAIN_METRIC_KEYS))
            pr = paper_row(paper, 'table2', paper_object_name(obj), row)
            if pr:
                L.append(table_row([obj, ROW_TITLE[row], 'paper'], pr, MAIN_METRIC_KEYS))
    return L


def _study_table(title: str, first_col: str, table: Optional[dict], paper: dict, paper_table: str) -> List[str]:
    """Table 3 or 4: Init and GE-opt per label, the paper's GE-opt row below them."""
    if not table:
        return []
    L = ['', title, '']
    L.extend(table_header([first_col, 'Method', 'Source'], MAIN_METRIC_KEYS))
    for label, rows in table.items():
        for row in STUDY_ROWS:
            L.append(table_row([label, ROW_TITLE[row], 'ours'], rows.get(row), MAIN_METRIC_KEYS))
        pr = paper_row(paper, paper_table, label)
        if pr:
            L.append(table_row([label, ROW_TITLE['GE-opt'], 'paper'], pr, MAIN_METRIC_KEYS))
    return L


def _stricter(tables: dict, cfg: dict) -> List[str]:
    if not tables.get('table1'):
        return []
    extra = list(EXTRA_METRIC_KEYS)
    L = ['', '### Stricter metrics, intersection volume and simulation (ours; all scales)', '',
         _extra_explanation(cfg), '']
    L.extend(table_header(['Objects', 'Method'], extra))
    for group, scales in tables['table1'].items():
        for row in ROWS:
            L.append(table_row([GROUP_TITLE[group], ROW_TITLE[row]], scales.get('All', {}).get(row), extra))
    return L


def _ablation(q: dict, cfg: dict) -> List[str]:
    tables = q.get('tables') or {}
    if not tables.get('ablation'):
        return []
    keys = list(MAIN_METRIC_KEYS) + ['pen_2mm_pct', 'max_pen_mm']
    L = ['', f'### Ablation ({", ".join(cfg.get("ablation_objects", []))} at '
             f'{_pct(cfg.get("ablation_scale", 1.0))}, {cfg.get("ablation_samples")} samples per object)', '']
    L.extend(table_header(['Variant', 'Method'], keys))
    for name, rows in tables['ablation'].items():
        for row in STUDY_ROWS:
            L.append(table_row([name, ROW_TITLE[row]], rows.get(row), keys))
    skipped = q.get('ablation_skipped') or []
    if skipped:
        L += ['', 'Not run: ' + '; '.join(f'{s["name"]} ({s["reason"]})' for s in skipped) + '.']
    return L


def _errors_and_figures(result: dict, q: dict, figures_rel: Optional[str]) -> List[str]:
    L: List[str] = []
    errs = q.get('errors') or []
    if errs:
        L += ['', f'{len(errs)} request(s) failed and are left out of the tables; first: '
                  f'`{errs[0].get("error", "")[:200]}`.']
    figs = (q.get('figures') or result.get('_figures') or {}) if figures_rel is not None else {}
    if figs:
        L += ['', '### Figures']
        for title, fname in figs.items():
            L += ['', f'{title}:', '', f'![{title}]({figures_rel}/{fname})']
    return L


def quality_markdown(result: dict, paper: dict, figures_rel: Optional[str]) -> str:
    """The quality section of BENCHMARKS.md."""
    q = result.get('quality') or {}
    tables = q.get('tables') or {}
    cfg = result.get('config', {})
    study = _pct(cfg.get('study_scale', 1.0))
    L = _intro(result, paper) + _table1(tables, cfg, paper) + _table2(tables, paper)
    L += _study_table(f'### Table 3: requested root distance (scale {study}, objects '
                      f'{", ".join(_study_objects(cfg))})', 'Root distance', tables.get('table3'), paper, 'table3')
    L += _study_table(f'### Table 4: hand shapes from N(0, I) vs U[-3, 3] (scale {study})', 'Shapes',
                      tables.get('table4'), paper, 'table4')
    L += _stricter(tables, cfg) + _ablation(q, cfg) + _errors_and_figures(result, q, figures_rel)
    return '\n'.join(L).rstrip() + '\n'


def _pct(s) -> str:
    return f'{int(round(float(s) * 100))} %'


def _study_objects(cfg: dict) -> List[str]:
    return cfg.get('study_objects') or (list(cfg.get('training_like', [])) + list(cfg.get('unseen', [])))


def _provenance(result: dict) -> str:
    git = result.get('git') or {}
    ck = (result.get('checkpoints') or {})
    ours = ck.get('ours') or {}
    base = ck.get('baseline') or {}
    mach = result.get('machine') or {}
    rev = (git.get('revision') or 'unknown')[:12] + ('-dirty' if git.get('dirty') else '')
    sha = (ours.get('sha256') or 'none')[:12]
    bsha = (base.get('sha256') or 'none')[:12]
    dur = (result.get('timing') or {}).get('total_s')
    dur_s = f', {dur / 60:.1f} min' if dur else ''
    return (f'Generated from `{result.get("_json_path", "benchmark.json")}` (preset `{result.get("config", {}).get("preset")}`, '
            f'command `{result.get("command_line", "dcgrasp benchmark")}`) on {result.get("created", "?")}{dur_s}; '
            f'git {rev}; checkpoint `{ours.get("path")}` sha256 {sha}…; baseline `{base.get("path")}` sha256 {bsha}…; '
            f'{mach.get("cpu_model", "?")}, {mach.get("usable_cpus", "?")} usable cores, device {mach.get("device", "cpu")}.')


def _protocol_text(cfg: dict, result: dict) -> str:
    c = cfg.get('controls', {})
    sc_t = ', '.join(_pct(s) for s in cfg.get('scales_training_like', []))
    sc_u = ', '.join(_pct(s) for s in cfg.get('scales_unseen', []))
    used = (result.get('sizing') or {}).get('samples_per_cell', cfg.get('samples_per_cell'))
    return (f'training-like objects {", ".join(cfg.get("training_like", []))} at {sc_t}; unseen objects '
            f'{", ".join(cfg.get("unseen", []))} at {sc_u}; {used} samples per object and scale, '
            f'{cfg.get("samples_per_request")} per request (one control set each); object cloud '
            f'{cfg.get("num_points")} surface points; direction uniform on the sphere; root distance '
            f'N({c.get("root_distance_mean_m", 0) * 100:.1f} cm, {c.get("root_distance_std_m", 0) * 100:.1f} cm) '
            f'clipped to [{c.get("root_distance_min_m", 0) * 100:.0f}, {c.get("root_distance_max_m", 0) * 100:.0f}] cm; '
            f'shape N(0, I) (Table 4 also U[-{c.get("shape_bound", 3)}, {c.get("shape_bound", 3)}]); seed {cfg.get("seed")}. '
            'Share metrics (Pen, F-Con) are % of grasps with the std over the pooled object/scale cells; '
            'other stds are over grasps. Baseline: the pose-only model\'s candidates, no refinement. '
            'The paper samples its controls "from a normal distribution" without giving it (Table 1\'s caption '
            'prints "root distance 7 mm"), so the distributions above are ours; Table 3 fixes r instead.')


def _extra_explanation(cfg: dict) -> str:
    k = cfg.get('expensive_per_request')
    return ('Pen@5mm / Pen@2mm: share of grasps penetrating deeper than 5 / 2 mm (the paper uses 1 cm); '
            'F-Con@5mm / @2mm: share of grasps within 5 / 2 mm of the surface; max pen. depth: mean over '
            f'grasps of the deepest hand-vertex penetration; IV (intersection volume) and simulation '
            f'displacement on the first {k} grasp(s) of every request.')


# --------------------------------------------------------------------------------------
# peers section
# --------------------------------------------------------------------------------------
PEER_COLUMNS = ('IV GraspTTA 5 mm surface voxels [cm3] ↓', 'IV HALO 1 mm grid [cm3] ↓',
                'contact GraspTTA 5 mm [%] ↑', 'sim. displ. mean (std) [cm] ↓', 'sim. displ. median [cm] ↓',
                'sim. drop > 5 cm [%] ↓', 'grasps')


def _peer_cells(summary: dict) -> List[str]:
    """The peers table's cells of one of our rows (a summary of records)."""
    sim = summary.get('sim_displacement_cm') or {}
    med = sim.get('median')
    return [fmt(summary.get('iv_grasptta_cm3')), fmt(summary.get('iv_halo_cm3')),
            fmt(summary.get('contact_grasptta_pct')),
            fmt(sim), 'n/a' if med is None else f'{med:.2f}', fmt(summary.get('sim_drop_5cm_pct')),
            str(sim.get('n') or (summary.get('iv_grasptta_cm3') or {}).get('n') or 0)]


def _published_cells(row: dict) -> List[str]:
    def num(key):
        cell = row.get(key) or {}
        return 'n/a' if cell.get('mean') is None else f'{float(cell["mean"]):.2f}'
    return [num('iv_grasptta_cm3'), num('iv_halo_cm3'), num('contact_grasptta_pct'),
            num('sim_displacement_cm'), 'n/a', 'n/a', 'n/a']


def peers_markdown(result: dict, paper: dict) -> str:
    """The peers' metrics (GraspTTA's simulation, volume and contact, HALO's volume) of our
    rows, pooled over the objects and scales of the scale study, beside the published figures
    of GrabNet, GraspTTA and ContactGen (``paper_tables.json`` key ``peers``)."""
    q = result.get('quality') or {}
    rows = (q.get('tables') or {}).get('peers') or {}
    cfg = result.get('config') or {}
    L = ["## The peers' metrics: GraspTTA's simulation, intersection volume and contact, HALO's volume", '',
         _provenance(result), '',
         'Objects ' + ', '.join(list(cfg.get('training_like', [])) + list(cfg.get('unseen', [])))
         + f' at scales {", ".join(_pct(x) for x in sorted(set(cfg.get("scales_training_like", []) + cfg.get("scales_unseen", []))))}'
         + f'; full clouds of {cfg.get("num_points")} points; the metrics on the first '
         f'{cfg.get("expensive_per_request")} grasp(s) of every request of '
         f'{cfg.get("samples_per_request")}. ' + _peer_protocol_text(), '',
         '| Method | Source | ' + ' | '.join(PEER_COLUMNS) + ' |',
         '|---|---|' + '---:|' * len(PEER_COLUMNS)]
    for row in ROWS:
        if rows.get(row):
            L.append('| ' + ' | '.join([ROW_TITLE[row], 'ours, this run'] + _peer_cells(rows[row])) + ' |')
    peers = (paper.get('peers') or {}) if paper else {}
    for name, row in (peers.get('rows') or {}).items():
        L.append('| ' + ' | '.join([name, 'published'] + _published_cells(row)) + ' |')
    if peers:
        L += ['', f'Published figures: {peers.get("source")}. Papers: '
              + '; '.join(f'{n}: {r.get("paper")}' for n, r in (peers.get('rows') or {}).items()) + '.']
    return '\n'.join(L).rstrip() + '\n'


def _peer_protocol_text() -> str:
    return ("Simulation (GraspTTA's metric/simulate.py): PyBullet DIRECT, 35 steps of 1/240 s, 150 solver "
            'iterations, gravity 9.8 m/s² along -z of the object frame, the hand static (mass 0, concave '
            'triangle mesh, restitution 0), the object of mass 1 kg as its V-HACD parts (resolution 1000, '
            'concavity 0.001, alpha 0.05, beta 0, plane/hull downsampling 4, ≤ 64 vertices per hull, minimum '
            'volume 1e-4), vertices centred at their mean, restitution 0.5, lateral friction 3 on both; the '
            'displacement of the vertex-mean centre, a failed simulation counted as 10 cm; std over grasps, '
            'drop share with the std over cells. IV GraspTTA: 5 mm voxels of the object surface whose centres '
            'are inside the hand. IV HALO: 1 mm samples over the overlap of the bounding boxes inside both '
            '(0 when no hand vertex is inside the object). Contact GraspTTA: some hand vertex inside the '
            'object or within 5 mm of its surface.')


# --------------------------------------------------------------------------------------
# speed section
# --------------------------------------------------------------------------------------
SPEED_COLUMNS = ('total_s', 'preprocess_s', 'sampling_s', 'refinement_s')


def _speed_table(title: str, key: str, entries: Optional[List[dict]], label: str) -> List[str]:
    """One latency table: medians in ms, peak RSS, repeats (and CUDA max allocated on CUDA)."""
    if not entries:
        return []
    cuda = any('cuda_max_allocated_mib' in (e.get('memory') or {}) for e in entries)
    extra = ' | CUDA max alloc [MiB]' if cuda else ''
    L = ['', f'**{title}**', '',
         f'| {label} | total [ms] | preprocess [ms] | sampling [ms] | refinement [ms] | peak RSS [MiB] | repeats{extra} |',
         '|---:|---:|---:|---:|---:|---:|---:|' + ('---:|' if cuda else '')]
    for e in entries:
        if e.get('error'):
            L.append(f'| {e.get(key)} | failed: {e["error"][:80]} | | | | | |' + (' |' if cuda else ''))
            continue
        vals = []
        for c in SPEED_COLUMNS:
            med = (e.get(c) or {}).get('median')
            vals.append('n/a' if med is None else f'{med * 1000:.0f}')
        mem = e.get('memory') or {}
        row = f'| {e.get(key)} | ' + ' | '.join(vals) + f' | {mem.get("peak_rss_mib", "n/a")} | {e.get("repeats")} |'
        if cuda:
            row += f' {mem.get("cuda_max_allocated_mib", "n/a")} |'
        L.append(row)
    return L


def _speed_intro(result: dict) -> List[str]:
    sp = result.get('speed') or {}
    mach = sp.get('machine') or result.get('machine') or {}
    dev = sp.get('device', mach.get('device', 'cpu'))
    gpu = f', GPU {mach.get("cuda_device")} ({mach.get("cuda_memory_gib")} GiB)' if mach.get('cuda_device') else ''
    L = ['## Speed: pipeline latency, scaling and memory', '',
         f'Measured by `{sp.get("command_line") or result.get("command_line", "dcgrasp benchmark")}` on '
         f'{sp.get("created") or result.get("created", "?")}: '
         f'{mach.get("cpu_model", "?")}, {mach.get("logical_cpus", "?")} logical CPUs '
         f'({mach.get("usable_cpus", "?")} usable, torch {mach.get("torch", "?")} with '
         f'{mach.get("torch_threads", "?")} threads), device **{dev}**{gpu}, load average at start '
         f'{mach.get("load_average")}. Warm pipeline (model loaded, one warm-up request); medians over '
         'repeats; object: the evaluation mug at 100 %. Peak RSS is the resident-set high-water mark '
         'of the process during the measurement.']
    if sp.get('model_load_s') is not None:
        L += ['', f'Pipeline construction (model load): {sp["model_load_s"]:.2f} s.']
    return L


def speed_markdown(result: dict) -> str:
    """The speed section of BENCHMARKS.md."""
    sp = result.get('speed') or {}
    cfg = result.get('config') or {}
    n_ref = (cfg.get('speed') or {}).get('reference_samples', 8)
    pts = cfg.get('num_points', 2048)
    L = _speed_intro(result)
    L += _speed_table(f'Latency vs number of samples ({pts:,}-point cloud, default settings)', 'num_samples',
                      sp.get('num_samples'), 'samples N')
    L += _speed_table(f'Latency vs cloud size ({n_ref} samples; cloud given with normals, downsampled by the '
                      'pipeline to its max_points)', 'points', sp.get('cloud_size'), 'points')
    L += _speed_table(f'Latency vs DDIM steps ({n_ref} samples, {pts:,} points)', 'ddim_steps',
                      sp.get('ddim_steps'), 'DDIM steps')
    if sp.get('ddim_skipped'):
        L += ['', f'DDIM steps: not measured ({sp["ddim_skipped"]}).']
    return '\n'.join(L).rstrip() + '\n'


# --------------------------------------------------------------------------------------
# single-view section (core.evaluation.single_view)
# --------------------------------------------------------------------------------------
SINGLE_VIEW_HEADER = ('| {first} | Pen 1 cm [%] ↓ | Pen 5 mm [%] ↓ | F-Con 1 cm [%] ↑ | r-Dist [mm] ↓ | Angle [deg] ↓ '
                      '| best: max depth mean / max [mm] | best > 5 mm deep [%] '
                      '| below table: samples / best [%] | > 1 cm deep, reported clean [%] ↓ | grasps '
                      '| r-Dist Init [mm] |')
SINGLE_VIEW_TARGET = ('| issue 13 target (single view) | ≤ 8 | ≤ 15 | ≥ 98 | ≤ 10 | | max ≤ 5 | 0 | ≤ 2 / 0 | 0 | | |')


def _num(x, digits: int = 1) -> str:
    return 'n/a' if x is None else f'{float(x):.{digits}f}'


def single_view_row(label: str, g: dict) -> str:
    """One row of the single-view tables from a ``single_view.summarize_group`` summary."""
    ge, init, best = g.get('GE-opt') or {}, g.get('Init') or {}, g.get('best_max_pen_mm') or {}
    cells = [fmt(ge.get(k), 1) for k in ('pen_pct', 'pen_5mm_pct', 'fcon_pct', 'r_dist_mm', 'angle_deg')]
    cells += [f'{_num(best.get("mean"))} / {_num(best.get("max"))}', _num(best.get('deeper_than_5mm_pct')),
              f'{_num(g.get("samples_below_table_pct"))} / {_num(g.get("best_below_table_pct"))}',
              _num(g.get('deep_reported_clean_pct')), str(g.get('grasps')),
              _num((init.get('r_dist_mm') or {}).get('mean'))]
    return '| ' + ' | '.join([label] + cells) + ' |'


def _single_view_protocol(cfg: dict, result: dict) -> str:
    intr = cfg.get('intrinsics') or {}
    conds = '; '.join(f'{c["name"]}: ' + ', '.join(
        ('face-on' if v['elevation_deg'] == 0 else f'{v["elevation_deg"]:g}°') for v in c['views'])
        + f' (σ {c["views"][0]["noise_m"] * 1000:g} mm, table leftovers {c["views"][0]["table_fraction"] * 100:g} %)'
        for c in cfg.get('conditions', []) if c.get('views'))
    req = result.get('requests') or {}
    passed = [k for k in ('viewpoint', 'support_plane') if req.get(k)]
    lo, hi = cfg.get('distance_range_m', (0.4, 0.6))
    return (f'objects {", ".join(cfg.get("objects", []))} at {_pct(cfg.get("scale", 1.0))}, standing on a table '
            f'(the smartphone stood on its long edge for the face-on view); a virtual depth camera '
            f'({intr.get("width")}×{intr.get("height")}, {intr.get("hfov_deg")}° horizontal field of view, '
            f'{lo:g}–{hi:g} m away, ray-cast, Gaussian noise along the ray) per view: {conds}. Directions '
            f'{", ".join(cfg.get("directions", []))} (tilted {cfg.get("tilt_deg")}° down, "far side" is the hidden '
            f'side), {cfg.get("samples_per_request")} samples per request, seed {cfg.get("seed")}; the full-surface '
            f'row: the same objects, directions, controls and seeds with the benchmark\'s {cfg.get("num_points")}-point '
            'surface cloud and normals. Every grasp is scored against the full true mesh in the object frame. '
            'Requests carried ' + (' and '.join(passed) if passed else 'neither a viewpoint nor a support plane')
            + '. r-Dist Init: the candidates before refinement (n/a: not measured). Below table: hand or a '
            f'forearm capsule ({cfg.get("forearm_length_m")} m, radius '
            f'{cfg.get("forearm_radius_m")} m, behind the wrist) more than {cfg.get("below_table_m", 0.005) * 1000:g} mm '
            'below the table plane. "> 1 cm deep, reported clean": grasps truly more than 1 cm deep whose own '
            'metrics called them clean (neither failed nor penetration_uncertain; n/a: not recorded). Shares are % '
            'of grasps, std over objects; other stds over grasps.')


def single_view_markdown(result: dict) -> str:
    """The single-view section of BENCHMARKS.md: full surface and single views side by side."""
    s = result.get('summary') or {}
    cfg = result.get('config') or {}
    dur = (result.get('timing') or {}).get('total_s')
    git, mach = result.get('git') or {}, result.get('machine') or {}
    ours = (result.get('checkpoints') or {}).get('ours') or {}
    req = result.get('requests') or {}
    without = '' if req.get('viewpoint') or req.get('support_plane') else ': requests without viewpoint and table plane'
    L = [f'## Single view: what a depth camera sees (issue 13){without}', '',
         f'Generated by `{result.get("command_line")}` (preset `{cfg.get("preset")}`) on {result.get("created")}: '
         f'git {(git.get("revision") or "unknown")[:12]}{"-dirty" if git.get("dirty") else ""}, checkpoint '
         f'`{ours.get("path")}` sha256 {(ours.get("sha256") or "none")[:12]}…, {mach.get("cpu_model", "?")}, '
         f'{mach.get("usable_cpus", "?")} usable cores (shared), device {mach.get("device", "cpu")}; '
         f'{result.get("num_requests")} requests in {(dur or 0) / 60:.1f} min.', '',
         'Protocol: ' + _single_view_protocol(cfg, result)]
    notes = result.get('notes') or []
    if notes:
        L += ['', 'Notes on this run:'] + [f'- {n}' for n in notes]
    L += ['', SINGLE_VIEW_HEADER.format(first='Input'), '|---' + '|---:' * 11 + '|']
    L += [single_view_row(name, g) for name, g in (s.get('conditions') or {}).items()]
    L.append(SINGLE_VIEW_TARGET)
    for title, key in (('By camera elevation', 'views'), ('By direction (camera side, hidden far side, ...)', 'sides')):
        L += ['', f'**{title}**', '', SINGLE_VIEW_HEADER.format(first='Input | ' + key[:-1]),
              '|---|---' + '|---:' * 11 + '|']
        for name, groups in (s.get(key) or {}).items():
            L += [single_view_row(f'{name} | {label}', g) for label, g in groups.items()]
    if result.get('errors'):
        L += ['', f'{len(result["errors"])} request(s) failed; see `errors` in the JSON.']
    return '\n'.join(L).rstrip() + '\n'


# --------------------------------------------------------------------------------------
# generated regions
# --------------------------------------------------------------------------------------
def replace_region(text: str, name: str, body: str) -> str:
    """Replace (or append) the region between the BEGIN/END markers called `name`."""
    begin, end = MARKER_BEGIN.format(name=name), MARKER_END.format(name=name)
    block = f'{begin}\n{body.rstrip()}\n{end}'
    pattern = re.compile(re.escape(begin) + r'.*?' + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _m: block, text, count=1)
    if text and not text.endswith('\n'):
        text += '\n'
    return text + ('\n' if text else '') + block + '\n'


def update_benchmarks_md(path: Path, sections: Dict[str, str]) -> Path:
    path = Path(path)
    text = path.read_text() if path.exists() else '# Benchmarks\n'
    for name, body in sections.items():
        text = replace_region(text, name, body)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


