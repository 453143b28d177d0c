"""`dcgrasp corpus`: synthesise the training corpus on procedural objects (issue 4), and
optionally write its report (statistics, histograms, a gallery) to a directory.

    dcgrasp corpus --out data/corpus --preset default --seed 0 --workers 2
    dcgrasp corpus --out data/corpus --report-only --report docs/corpus
    dcgrasp corpus --out data/corpus_v3 --preset v3 --scene-views data/corpus_v3_views
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser('corpus', help='Synthesise the training corpus on procedural '
                              'objects.', description=__doc__.splitlines()[0])
    p.add_argument('--out', default='data/corpus', help='corpus directory (default %(default)s)')
    p.add_argument('--preset', default='default', choices=('smoke', 'default', 'v2', 'v3', 'v4', 'large'),
                   help='v1: default; v2: grasps that hold; v3: v2 plus table scenes and whole-finger closing; v4: the v2 grasps on the v3 tables (docs/corpus/README.md)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--workers', type=int, default=1, help='parallel processes')
    p.add_argument('--objects', type=int, default=None, help="override the preset's object count")
    p.add_argument('--candidates-per-object', type=int, default=None,
                   help="override the preset's optimised candidates per object (about half "
                        'are accepted)')
    p.add_argument('--no-resume', action='store_true', help='rebuild finished shards too')
    p.add_argument('--report', default=None, metavar='DIR',
                   help='write the report (markdown, PNG histograms and gallery) to DIR')
    p.add_argument('--report-only', action='store_true', help='only write the report')
    p.add_argument('--status-file', default=None,
                   help='append CORPUS_PARTIAL/CORPUS_READY lines to this file')
    p.add_argument('--hand-model', default=None, help='"builtin" (default) or MANO_RIGHT.pkl')
    p.add_argument('--scene-views', default=None, metavar='DIR',
                   help='after the build, render every object\'s single views again and encode them '
                        'as the pipeline preprocesses a request (table objects on their plane, with '
                        'the table patch: train with --table-codes) into DIR, for `dcgrasp train '
                        '--scene-views DIR` (resumable)')
    return p


def run(args) -> int:
    out = Path(args.out)
    if not args.report_only:
        from dcgrasp_ros.core.data.corpus import build_corpus
        t0 = time.time()
        man = build_corpus(out, preset=args.preset, seed=args.seed, workers=args.workers,
                           resume=not args.no_resume, hand_source=args.hand_model,
                           status_file=args.status_file, num_objects=args.objects,
                           candidates_per_object=args.candidates_per_object)
        print(f'corpus: {man["num_samples"]} grasps on {man["num_objects"]} objects in '
              f'{out} ({time.time() - t0:.0f} s this run, acceptance '
              f'{man["acceptance_rate"]}, {man["accepted_per_s"]} accepted/s overall)')
    if args.scene_views:
        import numpy as np

        from dcgrasp_ros.core.data.corpus import load_corpus
        from dcgrasp_ros.core.geometry.plane import table_patch_params
        from dcgrasp_ros.core.training.scene_views import build_scene_views
        planes = load_corpus(out).object_plane
        on_table = planes is not None and bool(np.isfinite(planes).all(1).any())
        patch = table_patch_params() if on_table else None
        t0 = time.time()
        build_scene_views(out, args.scene_views, table_patch=patch)
        print(f'scene views: {args.scene_views} ({time.time() - t0:.0f} s this run)')
    if args.report or args.report_only:
        from dcgrasp_ros.core.evaluation.corpus_report import write_report
        report_dir = Path(args.report or 'docs/corpus')
        path = write_report(out, report_dir, hand_source=args.hand_model, seed=args.seed)
        print(f'report: {path}')
    return 0
