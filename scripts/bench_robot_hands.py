#!/usr/bin/env python3
"""Robot-hand benchmark (issue 15): plain retargeting vs retargeting + refinement against the
object, for every shipped robot hand, on the evaluation objects; writes the BENCHMARKS.md region
``robot-hands``, a JSON of the run and the gallery (protocol:
``dcgrasp_ros/core/evaluation/robot_hands.py``).

    python scripts/bench_robot_hands.py --update-benchmarks-md BENCHMARKS.md
    python scripts/bench_robot_hands.py --objects mug apple --no-sim          # a quick look
    python scripts/bench_robot_hands.py --report-only docs/benchmark/robot_hands.json \\
        --update-benchmarks-md BENCHMARKS.md
    python scripts/bench_robot_hands.py --requests 2 --hands allegro_left \\
        --merge docs/benchmark/robot_hands.json --gallery docs/benchmark/robot_gallery_left.png \\
        --update-benchmarks-md BENCHMARKS.md      # add (or re-measure) one hand's rows
"""
from __future__ import annotations

import argparse
from datetime import datetime, timezone
import json
import os
from pathlib import Path
import shlex
import sys

import torch

from dcgrasp_ros.core.evaluation.environment import git_revision
from dcgrasp_ros.core.evaluation.eval_objects import EVAL_OBJECTS
from dcgrasp_ros.core.evaluation.markdown import update_benchmarks_md
from dcgrasp_ros.core.evaluation.records import write_json
from dcgrasp_ros.core.evaluation.robot_hands import (RobotHandsConfig, merge_records,
                                                     robot_hands_markdown, run_robot_hands)

REGION = 'robot-hands'


def report(result: dict, md: str | None, json_path: str, gallery: str | None) -> None:
    command = result.get('command_line', 'python scripts/bench_robot_hands.py')
    rel = None
    galleries = [run.get('gallery') for run in result.get('runs') or []] or [gallery]
    if md and any(galleries):
        rel = [os.path.relpath(Path(g).resolve(), Path(md).resolve().parent)
               for g in galleries if g]
    text = robot_hands_markdown(result, command, rel)
    if md:
        update_benchmarks_md(Path(md), {REGION: text})
        print(f'[robot-hands] updated the region {REGION!r} of {md}')
    else:
        print(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--objects', nargs='+', default=list(EVAL_OBJECTS), choices=EVAL_OBJECTS)
    p.add_argument('--hands', nargs='+', default=['allegro_right', 'fourier_right', 'allegro_left'])
    p.add_argument('--requests', type=int, default=1, help='requests (of 8 grasps) per object')
    p.add_argument('--no-sim', action='store_true', help='skip the simulation displacement')
    p.add_argument('--json', default='docs/benchmark/robot_hands.json')
    p.add_argument('--gallery', default='docs/benchmark/robot_gallery.png')
    p.add_argument('--update-benchmarks-md', default=None, metavar='BENCHMARKS.md',
                   help='rewrite the region "robot-hands" of this file')
    p.add_argument('--report-only', default=None, metavar='JSON', help='only regenerate from this JSON')
    p.add_argument('--merge', default=None, metavar='JSON',
                   help="merge this run into that record (same protocol; this run's hands "
                        "replace theirs) and write the merged record to --json")
    args = p.parse_args(argv)
    if args.report_only:
        report(json.loads(Path(args.report_only).read_text()), args.update_benchmarks_md,
               args.report_only, args.gallery)
        return 0
    torch.set_num_threads(1)            # as the pipeline's cpu_threads default
    cfg = RobotHandsConfig(hands=tuple(args.hands), objects=tuple(args.objects),
                           requests_per_object=args.requests, simulate=not args.no_sim)
    git = git_revision()                # the code that runs: recorded before the run
    result = run_robot_hands(cfg, gallery=args.gallery)
    result['git'] = (git['revision'] or 'unknown')[:12] + ('-dirty' if git['dirty'] else '')
    result['created'] = datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    result['command_line'] = 'python scripts/bench_robot_hands.py ' + ' '.join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    if args.merge:
        result = merge_records(json.loads(Path(args.merge).read_text()), result)
    write_json(Path(args.json), result)
    print(f'[robot-hands] wrote {args.json}')
    report(result, args.update_benchmarks_md, args.json, args.gallery)
    return 0


if __name__ == '__main__':
    sys.exit(main())
