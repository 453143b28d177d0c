"""The training corpus report (docs/corpus/): markdown statistics, PNG histograms, a PNG gallery
of random accepted grasps, and the PyBullet displacement of a random subset (the benchmark's
protocol) as a stability check independent of the synthesis filter.

`write_report(corpus_dir, report_dir)` writes README.md, histograms.png, gallery.png and
manifest_summary.json into ``report_dir``.
"""
from __future__ import annotations

import json
from pathlib import Path
import time

import numpy as np
import torch

from dcgrasp_ros.core.data.corpus import CorpusArrays, corpus_object_mesh, load_corpus
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.metrics import grasp as metrics

__all__ = ['write_report', 'simulate_subset']

SUMMARY_KEYS = ('num_samples', 'num_objects', 'acceptance_rate', 'acceptance_per_type', 'acceptance_per_family',
                'rejections', 'build_time_s', 'accepted_per_s', 'seed', 'preset', 'signature')
"""Manifest entries copied into manifest_summary.json (with the simulation results; and the
per-type quality of a v2 build, ``quality_per_type``, when the manifest has it). The signature
is what a checkpoint's ``training_data_version`` names."""


def write_report(corpus_dir, report_dir, *, hand_source=None, seed: int = 0,
                 gallery_size: int = 24, sim_subset: int = 96) -> Path:
    """Markdown statistics + PNG histograms + a PNG gallery of random accepted grasps, and
    the PyBullet displacement (``metrics.simulation_displacement_cm``, the benchmark's
    protocol) of ``sim_subset`` random accepted grasps as an independent stability check.
    Returns the path of README.md."""
    c = load_corpus(corpus_dir)
    man = c.manifest
    rd = Path(report_dir)
    rd.mkdir(parents=True, exist_ok=True)
    n = len(c)
    _histograms(c, rd / 'histograms.png')
    object_mesh = _mesh_cache(c)
    hand = load_hand_model(hand_source)
    rng = np.random.default_rng(seed)
    picks = _gallery_rows(c, min(gallery_size, n), rng)
    if picks:
        _gallery(c, hand, object_mesh, picks, rd / 'gallery.png')
    # simulation: a random subset, the object free under gravity against the static hand
    sim = simulate_subset(c, hand, object_mesh, min(int(sim_subset), n), rng)
    lines = (_overview_lines(man, corpus_dir, report_dir) + _acceptance_lines(man) + _distribution_lines(c)
             + _simulation_lines(sim))
    lines += ['', '![histograms](histograms.png)', '',
              '## Gallery (random accepted grasps, round-robin over object families)', '',
              '![gallery](gallery.png)', '']
    md = rd / 'README.md'
    md.write_text('\n'.join(lines) + _kept_section(md))
    (rd / 'manifest_summary.json').write_text(json.dumps(
        {k: man.get(k) for k in SUMMARY_KEYS}
        | ({'quality_per_type': man['quality_per_type']} if 'quality_per_type' in man else {})
        | {'simulation': sim}, indent=1))
    return md


# ---------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------
def _histograms(c: CorpusArrays, path: Path) -> None:
    """2 x 4 histograms: penetration, contact distance, r, d error, d coverage, beta, types, families."""
    import matplotlib
    matplotlib.use('Agg', force=False)
    import matplotlib.pyplot as plt
    q = c.quality
    fig, ax = plt.subplots(2, 4, figsize=(15, 6.5))
    ax = ax.ravel()
    for a, values, colour, title in (
            (ax[0], q['max_penetration_m'] * 1000, 'tab:red', 'max penetration (metrics, mm)'),
            (ax[1], q['contact_dist_m'] * 1000, 'tab:green', 'contact distance of required groups (mm)'),
            (ax[2], c.root_distance * 100, 'tab:blue', 'achieved root distance r (cm)'),
            (ax[3], q['angle_error_deg'], 'tab:purple', 'achieved vs sampled d (deg)')):
        a.hist(values, bins=40, color=colour)
        a.set_title(title)
    ax[4].hist2d(np.degrees(np.arctan2(c.direction[:, 1], c.direction[:, 0])),
                 np.degrees(np.arcsin(np.clip(c.direction[:, 2], -1, 1))), bins=(24, 12))
    ax[4].set_title('d coverage (azimuth, elevation deg)')
    ax[5].hist(c.shape[:, :3], bins=30, label=['beta0', 'beta1', 'beta2'], histtype='step')
    ax[5].legend(fontsize=7)
    ax[5].set_title('beta (first 3 of 10)')
    counts = np.bincount(c.grasp_type, minlength=len(c.GRASP_TYPES))
    ax[6].bar(range(len(counts)), counts, color='tab:orange')
    ax[6].set_xticks(range(len(counts)), c.GRASP_TYPES, rotation=30, fontsize=7)
    ax[6].set_title('grasp types')
    fam_counts = np.bincount(c.object_family[c.object_index], minlength=len(c.FAMILIES))
    ax[7].bar(range(len(fam_counts)), fam_counts, color='tab:gray')
    ax[7].set_xticks(range(len(fam_counts)), c.FAMILIES, rotation=60, fontsize=6)
    ax[7].set_title('grasps per object family')
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _mesh_cache(c: CorpusArrays):
    """``object_mesh(row)``: the regenerated mesh of a corpus object (None when it differs), cached."""
    meshes: dict = {}

    def object_mesh(o: int):
        if o not in meshes:
            meshes[o] = corpus_object_mesh(c, o)
        return meshes[o]
    return object_mesh


def _gallery_rows(c: CorpusArrays, count: int, rng: np.random.Generator) -> list[int]:
    """``count`` random grasp rows, round-robin over the object families (random order)."""
    fam_of = c.object_family[c.object_index]
    picks: list[int] = []
    fams = [f for f in rng.permutation(len(c.FAMILIES)) if (fam_of == f).any()]
    while len(picks) < count and fams:
        for f in list(fams):
            rows = np.setdiff1d(np.nonzero(fam_of == f)[0], picks)
            if not len(rows):
                fams.remove(f)
                continue
            picks.append(int(rng.choice(rows)))
            if len(picks) >= count:
                break
    return picks


def _gallery(c: CorpusArrays, hand, object_mesh, picks: list[int], path: Path) -> None:
    from dcgrasp_ros.core.evaluation.render import HAND_RGB, OBJECT_RGB, render_grid
    idx = np.array(picks)
    with torch.no_grad():
        out = hand(torch.as_tensor(c.translation[idx]), torch.as_tensor(c.pose[idx]),
                   torch.as_tensor(c.shape[idx]))
    faces = hand.faces.numpy()
    scenes, titles = [], []
    for j, i in enumerate(idx):
        o = int(c.object_index[i])
        hand_mesh = (out.vertices[j].numpy(), faces, HAND_RGB)
        m = object_mesh(o)
        scenes.append([hand_mesh] if m is None else
                      [(np.asarray(m.vertices), np.asarray(m.faces), OBJECT_RGB), hand_mesh])
        titles.append(f'{c.FAMILIES[c.object_family[o]]} / '
                      f'{c.GRASP_TYPES[c.grasp_type[i]]}, r={c.root_distance[i] * 100:.1f} cm')
    render_grid(path, scenes, titles, cols=6, size=2.4, view=(25.0, -50.0), dpi=75)


# ---------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------
def _displacement_stats(v) -> dict:
    v = np.asarray(v, np.float64)
    return {'n': int(len(v)), 'median': float(np.median(v)),
            'lt2': float((v < 2).mean()), 'lt5': float((v < 5).mean())}


def simulate_subset(c: CorpusArrays, hand, object_mesh, count: int, rng) -> dict | None:
    """PyBullet displacement (cm) of ``count`` random grasps of corpus ``c``, per grasp type:
    ``{'n', 'seconds', 'per_type': {type: {'n', 'median', 'lt2', 'lt5'}}}``; None when
    pybullet is missing or ``count`` is 0."""
    if count < 1 or not metrics.pybullet_available():
        return None
    t0 = time.time()
    rows = np.sort(rng.choice(len(c), size=count, replace=False))
    faces = hand.faces.numpy()
    disp: dict[str, list] = {}
    for i in rows:
        o = int(c.object_index[i])
        mesh = object_mesh(o)
        if mesh is None:
            continue
        with torch.no_grad():
            out = hand(torch.as_tensor(c.translation[i:i + 1]), torch.as_tensor(c.pose[i:i + 1]),
                       torch.as_tensor(c.shape[i:i + 1]))
        ctx = metrics.ObjectContext(c.object_points[o], c.object_normals[o], mesh)
        d = metrics.simulation_displacement_cm(out.vertices[0].numpy(), faces, ctx)
        if d is not None:
            disp.setdefault(c.GRASP_TYPES[int(c.grasp_type[i])], []).append(d)
    per_type = {t: _displacement_stats(disp[t]) for t in c.GRASP_TYPES if disp.get(t)}
    alls = [d for t in c.GRASP_TYPES for d in disp.get(t, [])]
    if alls:
        per_type['all'] = _displacement_stats(alls)
    return {'n': len(alls), 'seconds': time.time() - t0, 'per_type': per_type}


# ---------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------
KEEP_MARKER = '<!-- hand-written below: kept when the report is regenerated -->'
"""A line in an existing report README; it and what follows survive :func:`write_report`."""


def _kept_section(md: Path) -> str:
    """The hand-written tail of an existing report (from :data:`KEEP_MARKER` on), or ''."""
    text = md.read_text() if md.exists() else ''
    i = text.find(KEEP_MARKER)
    return '' if i < 0 else '\n\n' + text[i:]


def _overview_lines(man: dict, corpus_dir, report_dir) -> list[str]:
    stable = ('weak_wrench' in man.get('rejections', {})) * (
        ', force closure (Ferrari-Canny epsilon >= 0 from the contacts; rejections `weak_wrench`)')
    return ['# Training corpus report', '',
            f'Corpus `{corpus_dir}`: format v{man["format_version"]}, preset '
            f'`{man["preset"]["name"]}`, seed {man["seed"]}, hand `{man["hand_id"]}`, '
            f'k = {man["k"]}.', '',
            f'- grasps: **{man["num_samples"]}** on **{man["num_objects"]}** objects '
            f'({man["shards_done"]}/{man["num_shards"]} shards, complete: {man["complete"]})',
            f'- grasp types: {", ".join(man["acceptance_per_type"])}',
            f'- candidates optimised: {man["attempts"]}, acceptance '
            f'**{man["acceptance_rate"]}**',
            f'- build time: {man["build_time_s"]} s, {man["accepted_per_s"]} accepted grasps/s',
            f'- rebuild (the corpus itself is not committed): `dcgrasp corpus --out {corpus_dir} '
            f'--preset {man["preset"]["name"]} --seed {man["seed"]} --workers 2 '
            f'--report {report_dir}`',
            '- filter: metrics max penetration <= 4 mm (object cloud + object points inside '
            'the hand), grid-SDF penetration <= 3 mm, enough contact groups within 5 mm, '
            'joint limits, mean contact normal |n|^2 <= 0.3 for wrap/pinch/tripod/lateral'
            + stable]


def _acceptance_lines(man: dict) -> list[str]:
    lines = ['', '## Acceptance per grasp type', '', '| type | attempts | accepted | rate |', '|---|---|---|---|']
    for t, r in man['acceptance_per_type'].items():
        lines.append(f'| {t} | {r["attempts"]} | {r["accepted"]} | {r["rate"]} |')
    lines += ['', '## Acceptance per object family', '',
              '| family | objects | attempts | accepted | rate |', '|---|---|---|---|---|']
    for f, r in man['acceptance_per_family'].items():
        lines.append(f'| {f} | {r["objects"]} | {r["attempts"]} | {r["accepted"]} | {r["rate"]} |')
    lines += ['', '## Rejections (a candidate may fail several checks)', '']
    return lines + [f'- {k}: {v}' for k, v in sorted(man['rejections'].items())]


def _percentile(x: np.ndarray, p: float) -> float:
    return float(np.percentile(x, p)) if len(x) else float('nan')


def _distribution_lines(c: CorpusArrays) -> list[str]:
    q = c.quality
    lines = ['', '## Distributions of accepted grasps', '',
             '| quantity | p5 | median | p95 | max |', '|---|---|---|---|---|']
    for name, vals, scale in (
            ('max penetration (metrics), mm', q['max_penetration_m'], 1000),
            ('grid penetration, mm', q['grid_penetration_m'], 1000),
            ('contact distance, mm', q['contact_dist_m'], 1000),
            ('contacts (groups)', q['num_contacts'], 1),
            ('V-Con 1 cm, %', q['vcon_pct'], 1),
            ('root distance r, cm', c.root_distance, 100),
            ('abs(r - r_sampled), mm', q['root_error_m'], 1000),
            ('angle(d, d_sampled), deg', q['angle_error_deg'], 1),
            ('beta (all components)', c.shape.ravel(), 1)):
        v = np.asarray(vals, np.float64) * scale
        lines.append(f'| {name} | {_percentile(v, 5):.2f} | {_percentile(v, 50):.2f} | '
                     f'{_percentile(v, 95):.2f} | {(v.max() if len(v) else float("nan")):.2f} |')
    return lines


def _simulation_lines(sim: dict | None) -> list[str]:
    if not sim:
        return []
    lines = ['', '## Simulated stability (independent of the filter)', '',
             f'PyBullet displacement of the object (benchmark protocol: hand static, '
             f'object 1 kg under gravity along -z, friction 3, 35 steps) for {sim["n"]} '
             f'random accepted grasps ({sim["seconds"]:.0f} s); the filter itself uses '
             'the contact-normal stability energy, not this simulation.', '',
             '| grasp type | grasps | median [cm] | share < 2 cm | share < 5 cm |',
             '|---|---:|---:|---:|---:|']
    for t, r in sim['per_type'].items():
        lines.append(f'| {t} | {r["n"]} | {r["median"]:.2f} | {r["lt2"]:.0%} | {r["lt5"]:.0%} |')
    return lines
