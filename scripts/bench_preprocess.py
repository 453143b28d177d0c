"""Preprocessing speed of big clouds, before and after, in one run.

Measures ``core.pipeline.preprocess.prepare_cloud`` (cleaning, presampling, normals, farthest
point sampling, centring) on a 100 k and a 1 M point surface cloud of the evaluation mug (with
normals, as the speed protocol feeds them; 1 M also without), and on an organised 480 x 640
depth-camera frame with NaN holes and no normals (``evaluation.speed.camera_frame_cloud``);
step 1 of a request that carries a viewpoint (``grasp_pipeline.request_cloud``: the scene,
smoothing and normals facing the sensor, the completed back, then ``prepare_cloud``), as the
node's default ``viewpoint_mode: frame_origin`` sends a camera frame (the camera at the frame
origin; the 1 M mug cloud seen from 0.5 m); and the end-to-end latency of the warm pipeline on a 2,048-point cloud (8 samples, the
shipped model). Each tree is measured in its own process: the baseline tree ``--baseline-ref``
(default HEAD) and the tree ``--after-ref`` (default: the working tree), both extracted with
``git archive``, alternating over ``--rounds`` rounds in the same run, so that their ratios are
comparable on this shared CPU (the load average is recorded around each process).

    python scripts/bench_preprocess.py [--baseline-ref REF] [--after-ref REF [--overlay FILE ...]] [--rounds 2]
        [--json out/bench_preprocess.json] [--update-benchmarks-md BENCHMARKS.md]
    python scripts/bench_preprocess.py --from-json out/bench_preprocess.json --update-benchmarks-md BENCHMARKS.md
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
REGION = 'preprocess-speed'
MAX_POINTS = 2048
CASES = (  # name, cloud file, with normals, repeats (after / baseline)
    ('100k, normals given', 'mug_100k', True, (7, 3)),
    ('307k organised 480x640, NaN holes, no normals', 'camera', False, (7, 3)),
    ('1M, normals given', 'mug_1m', True, (7, 3)),
    ('1M, no normals', 'mug_1m', False, (5, 1)),
)
VIEW_CASES = (  # name, cloud file, viewpoint, repeats (after / baseline): step 1 with a viewpoint
    ('307k organised 480x640, no normals, viewpoint at the camera', 'camera', (0.0, 0.0, 0.0), (7, 7)),
    ('1M, no normals, viewpoint 0.5 m away', 'mug_1m', (0.0, 0.0, -0.5), (7, 7)),
)


def _stats(xs):
    xs = sorted(float(x) for x in xs)
    return {'n': len(xs), 'median': float(np.median(xs)), 'min': xs[0], 'max': xs[-1]}


def make_clouds(folder: Path, seed: int) -> dict:
    """The clouds as .npy files (from the working tree), so both trees get the same arrays."""
    from dcgrasp_ros.core.evaluation.clouds import eval_cloud, surface_cloud
    from dcgrasp_ros.core.evaluation.plan import rng_for
    from dcgrasp_ros.core.evaluation.speed import camera_frame_cloud
    mug = eval_cloud('mug', 1.0, MAX_POINTS, seed)
    info = {}
    for name, n in (('mug_100k', 100_000), ('mug_1m', 1_000_000)):
        pts, nrm = surface_cloud(mug.mesh, n, rng_for(seed, 'speed-cloud', n))
        np.save(folder / f'{name}_points.npy', pts)
        np.save(folder / f'{name}_normals.npy', nrm)
    cam = camera_frame_cloud(seed=seed)
    np.save(folder / 'camera_points.npy', cam)
    info['camera_nan_fraction'] = float(np.isnan(cam[..., 2]).mean())
    np.save(folder / 'small_points.npy', mug.points)
    np.save(folder / 'small_normals.npy', mug.normals)
    return info


def worker(folder: Path, baseline: bool, latency_repeats: int = 7) -> dict:
    """Run in the tree under test (PYTHONPATH): every case, then the 2,048-point latency."""
    import torch
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, GraspRequest, PipelineConfig
    from dcgrasp_ros.core.pipeline.preprocess import prepare_cloud
    out = {'cases': {}}
    for label, name, with_normals, repeats in CASES:
        pts = np.load(folder / f'{name}_points.npy')
        nrm = np.load(folder / f'{name}_normals.npy') if with_normals else None
        organised = pts.ndim == 3
        times, note = [], None
        for r in range(repeats[1] if baseline else repeats[0]):
            t = time.perf_counter()
            try:
                cloud = prepare_cloud(pts, nrm, MAX_POINTS, r, torch.float32, torch.device('cpu'))
            except ValueError as exc:            # an (H, W, 3) cloud the tree does not accept
                if not organised:
                    raise
                note = f'organised input refused ({exc}); measured on the flattened (H*W, 3) rows'
                pts, organised = pts.reshape(-1, 3), False
                t = time.perf_counter()
                cloud = prepare_cloud(pts, nrm, MAX_POINTS, r, torch.float32, torch.device('cpu'))
            times.append(time.perf_counter() - t)
        out['cases'][label] = {'preprocess_s': times, 'points_out': int(cloud.points.shape[0]),
                               'note': note}
    out['cases'].update(view_cases(folder, baseline))
    pipe = GraspPipeline(PipelineConfig())
    pts, nrm = np.load(folder / 'small_points.npy'), np.load(folder / 'small_normals.npy')
    for label, normals in (('2048 points, normals given', nrm), ('2048 points, no normals', None)):
        pipe.generate(pts, normals, GraspRequest(num_samples=8, seed=0))          # warm-up
        wall, pre = [], []
        for r in range(latency_repeats):
            t = time.perf_counter()
            res = pipe.generate(pts, normals, GraspRequest(num_samples=8, seed=r + 1))
            wall.append(time.perf_counter() - t)
            pre.append(res.timings['preprocess_s'])
        out['cases'][label] = {'total_s': wall, 'preprocess_s': pre}
    return out


def view_cases(folder: Path, baseline: bool) -> dict:
    """Step 1 of a request with a viewpoint (``request_cloud``, default settings) on the
    ``VIEW_CASES``; {} in a tree without it."""
    import torch
    try:
        from dcgrasp_ros.core.pipeline.grasp_pipeline import request_cloud
    except ImportError:
        return {}
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspRequest, PipelineConfig
    out, config = {}, PipelineConfig()
    for label, name, viewpoint, repeats in VIEW_CASES:
        pts = np.load(folder / f'{name}_points.npy')
        request = GraspRequest(viewpoint=list(viewpoint))
        request_cloud(pts, None, request, config, 0, torch.float32, torch.device('cpu'))  # warm-up
        times = []
        for r in range(repeats[1] if baseline else repeats[0]):
            t = time.perf_counter()
            cloud, _ = request_cloud(pts, None, request, config, r, torch.float32, torch.device('cpu'))
            times.append(time.perf_counter() - t)
        out[label] = {'preprocess_s': times, 'points_out': int(cloud.points.shape[0]), 'note': None}
    return out


def run_tree(tree: Path, folder: Path, baseline: bool, latency_repeats: int = 7) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=os.environ.get('OMP_NUM_THREADS', '2'))
    load0 = os.getloadavg()[0]
    cmd = [sys.executable, __file__, '--worker', str(folder), '--latency-repeats', str(latency_repeats)]
    cmd += ['--as-baseline'] if baseline else []
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
    if proc.returncode != 0:
        raise RuntimeError(f'worker in {tree} failed:\n{proc.stderr[-3000:]}')
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res['load_1min'] = [load0, os.getloadavg()[0]]
    return res


def merge_rounds(runs: list) -> dict:
    """Samples of every round pooled per case and timing, as statistics; the load range."""
    out = {'cases': {}, 'load_1min': [min(r['load_1min'][0] for r in runs),
                                      max(max(r['load_1min']) for r in runs)]}
    for label, case in runs[0]['cases'].items():
        merged = {k: _stats([x for r in runs for x in r['cases'][label][k]])
                  for k in ('preprocess_s', 'total_s') if k in case}
        for k in list(merged):
            merged[k]['round_medians'] = [float(np.median(r['cases'][label][k])) for r in runs]
        out['cases'][label] = dict(merged, note=case.get('note'), points_out=case.get('points_out'))
    return out


def extract(ref: str, folder: Path) -> str:
    """The dcgrasp_ros package of commit ``ref`` under ``folder``; returns the commit."""
    commit = subprocess.run(['git', 'rev-parse', ref], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.strip()
    folder.mkdir(parents=True)
    archive = subprocess.run(['git', 'archive', commit, 'dcgrasp_ros'], cwd=REPO, capture_output=True,
                             check=True).stdout
    subprocess.run(['tar', '-x', '-C', str(folder)], input=archive, check=True)
    return commit


def markdown(res: dict) -> str:
    def ms(entry, key):
        s = (entry or {}).get(key)
        return 'n/a' if not s else f'{s["median"] * 1000:.0f}'
    m = res['machine']
    before, after = res['baseline']['cases'], res['after']['cases']
    lines = ['## Preprocessing of big clouds (camera frames), before and after', '',
             f'Measured by `python scripts/bench_preprocess.py {res.get("command_args", "")}` on '
             f'{res["created"]}: {m.get("cpu_model")}, {m.get("usable_cpus")} usable CPUs (shared; 1-minute load '
             f'average between {res["baseline"]["load_1min"][0]:.2f} and {res["baseline"]["load_1min"][1]:.2f} '
             f'during the baseline, {res["after"]["load_1min"][0]:.2f} and {res["after"]["load_1min"][1]:.2f} '
             f'during the new tree). `prepare_cloud` to {MAX_POINTS:,} points, medians; the camera frame has '
             f'{res["camera_nan_fraction"] * 100:.0f} % NaN pixels. Before: the tree at '
             f'`{res["baseline_commit"][:10]}`; after: {res["after_label"]}; each in its own process, '
             f'alternating over {res["rounds"]} rounds.', '',
             'The last two rows are step 1 of a request with a viewpoint (`request_cloud`: the scene, the '
             'smoothing along the rays, normals facing the sensor, the completed back, then `prepare_cloud`), '
             'what the node does with a camera frame by default (`viewpoint_mode: frame_origin`); n/a: the '
             'tree has no viewpoint path.', '',
             '| cloud | before [ms] | after [ms] | speed-up | repeats (before / after) |',
             '|---|---:|---:|---:|---:|']
    for label, *_ in CASES + VIEW_CASES:
        b, a = before.get(label, {}), after.get(label, {})
        ratio = f"{b['preprocess_s']['median'] / a['preprocess_s']['median']:.1f}x" if b and a else 'n/a'
        lines.append(f'| {label} | {ms(b, "preprocess_s")} | {ms(a, "preprocess_s")} | {ratio} | '
                     f'{b.get("preprocess_s", {}).get("n", 0)} / {a.get("preprocess_s", {}).get("n", 0)} |')
    lines += ['', 'End-to-end warm latency, 8 samples, the shipped model (medians of all rounds; ratio '
              'after / before; the medians of the single rounds are in the JSON):', '',
              '| cloud | before total [ms] | after total [ms] | ratio | before preprocess [ms] | after preprocess [ms] |',
              '|---|---:|---:|---:|---:|---:|']
    for label in ('2048 points, normals given', '2048 points, no normals'):
        b, a = before[label], after[label]
        lines.append(f'| {label} | {ms(b, "total_s")} | {ms(a, "total_s")} | '
                     f'{a["total_s"]["median"] / b["total_s"]["median"]:.2f} | {ms(b, "preprocess_s")} | '
                     f'{ms(a, "preprocess_s")} |')
    notes = sorted({c.get('note') for c in before.values() if c.get('note')})
    lines += [''] + [f'Baseline note: {n}.' for n in notes]
    return '\n'.join(lines).rstrip() + '\n'


def measure(args, machine: dict) -> dict:
    """Both trees, alternating over the rounds, on the same clouds."""
    with tempfile.TemporaryDirectory(prefix='bench_preprocess_') as tmp:
        tmp = Path(tmp)
        res = {'created': datetime.now(timezone.utc).isoformat(timespec='seconds'),
               'baseline_ref': args.baseline_ref, 'baseline_commit': extract(args.baseline_ref, tmp / 'baseline'),
               'machine': machine, 'max_points': MAX_POINTS, 'rounds': args.rounds,
               'command_args': ' '.join(sys.argv[1:])}
        after = REPO
        res['after_label'] = 'the working tree'
        if args.after_ref:
            commit = extract(args.after_ref, tmp / 'after')
            after, res['after_label'] = tmp / 'after', f'the tree at `{commit[:10]}`'
            for rel in args.overlay:
                shutil.copyfile(REPO / rel, after / rel)
            if args.overlay:
                res['after_label'] += ' with the working-tree ' + ', '.join(f'`{r}`' for r in args.overlay)
        res.update(make_clouds(tmp, args.seed))
        runs = {'baseline': [], 'after': []}
        for _ in range(args.rounds):
            runs['baseline'].append(run_tree(tmp / 'baseline', tmp, True, args.latency_repeats))
            runs['after'].append(run_tree(after, tmp, False, args.latency_repeats))
        res.update({k: merge_rounds(v) for k, v in runs.items()})
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--baseline-ref', default='HEAD', help='git ref of the baseline tree (default HEAD)')
    p.add_argument('--after-ref', default=None, help='git ref of the new tree (default: the working tree)')
    p.add_argument('--overlay', nargs='*', default=(), metavar='PATH',
                   help='files copied from the working tree onto the --after-ref tree (isolates a change)')
    p.add_argument('--rounds', type=int, default=2, help='alternating rounds per tree (default 2)')
    p.add_argument('--from-json', default=None, help='only render this earlier result')
    p.add_argument('--latency-repeats', type=int, default=7, help='2,048-point requests per round and case')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--json', default=None, help='write the results here')
    p.add_argument('--update-benchmarks-md', default=None, metavar='BENCHMARKS.md',
                   help=f'rewrite the {REGION} region of this file')
    p.add_argument('--worker', default=None, help=argparse.SUPPRESS)
    p.add_argument('--as-baseline', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(Path(args.worker), args.as_baseline, args.latency_repeats)))
        return 0
    sys.path.insert(0, str(REPO))
    from dcgrasp_ros.core.evaluation.environment import describe_machine
    from dcgrasp_ros.core.evaluation.markdown import update_benchmarks_md
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
    else:
        res = measure(args, describe_machine('cpu'))
    text = markdown(res)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    if args.update_benchmarks_md:
        update_benchmarks_md(Path(args.update_benchmarks_md), {REGION: text})
    return 0


if __name__ == '__main__':
    sys.exit(main())
