"""What the finger-curl trials of the table lift cost (``refinement.plane_curl_rad``, issue 13).

Two warm pipelines alternate over ``--rounds`` rounds in one process: the curl off
(``plane_curl_rad`` 0, before 2026-12-17) and the defaults. Each round sends each of them the
single-view protocol's own ``top`` requests (``evaluation.single_view``), where the model's
hands reach through the table and are lifted: the torus lying flat seen at 40 deg (sigma 1.5 mm,
no normals) and the smartphone lying flat as the full-surface cloud with normals, both with
the table plane, 8 grasps each. Medians over the rounds after the first (warm-up), per stage.
``--figure``: the published grasp of each variant and request (the last round's), on the table,
from two views.

    python scripts/bench_plane_curl_cost.py [--rounds 6] [--json docs/benchmark/plane_curl_cost.json]
        [--figure docs/img/plane_curl.png]
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path

import numpy as np

VARIANTS = {'curl off (plane_curl_rad 0)': 0.0, 'default': None}


def requests():
    """{name: (points, normals, request factory, mesh in the world, input -> world)} of the two
    ``top`` requests."""
    from dcgrasp_ros.core.evaluation import single_view as sv
    cfg = sv.SingleViewConfig()
    out = {}
    for name, view in (('torus, single view 40 deg', sv.ViewSpec(40.0)), ('smartphone, full surface', None)):
        obj = name.split(',')[0]
        scene = sv.make_scene(cfg, obj)
        vi = sv.full_surface_input(scene) if view is None else sv.view_input(cfg, scene, view)
        ctrl = scene.controls['top']                                     # object frame
        ctrl = replace(ctrl, direction=np.linalg.inv(vi.to_object)[:3, :3] @ np.asarray(ctrl.direction))
        mesh = scene.cloud.mesh.copy()
        mesh.apply_transform(vi.to_world @ np.linalg.inv(vi.to_object))   # object -> world
        out[name] = (vi.points, vi.normals,
                     lambda seed, ctrl=ctrl, vi=vi: sv.make_request(ctrl, 8, seed, vi, (True, True)),
                     mesh, vi.to_world)
    return out


def figure(path: str, results: dict, reqs: dict) -> None:
    """The published grasps ``results[(variant, request)]`` in the world frame (table z = 0)."""
    from dcgrasp_ros.core.evaluation.render import render_grid
    from dcgrasp_ros.core.evaluation.single_view import apply
    table = (np.array([[-0.12, -0.12, 0.0], [0.12, -0.12, 0.0], [0.12, 0.12, 0.0], [-0.12, 0.12, 0.0]]),
             np.array([[0, 1, 2], [0, 2, 3]]), (0.85, 0.85, 0.8))
    scenes, titles = [], []
    for (k, r), res in results.items():
        *_, mesh, to_world = reqs[r]
        b = res.best_index
        scenes.append([table, (mesh.vertices, mesh.faces, (0.6, 0.6, 0.7)),
                       (apply(to_world, res.hand_vertices[b]), res.hand_faces, (0.9, 0.6, 0.4))])
        err = res.metrics[b].root_distance_error_m * 1000.0
        titles.append(f'{r}: {k.split(" (")[0]}, |r - r_req| {err:.0f} mm')
    for view, suffix in (((15.0, -60.0), ''), ((50.0, 40.0), '_above')):
        out = Path(path)
        render_grid(out.with_name(out.stem + suffix + out.suffix), scenes, titles, view=view,
                    cols=len(reqs), size=3.2)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rounds', type=int, default=6)
    ap.add_argument('--json', default=None)
    ap.add_argument('--figure', default=None)
    args = ap.parse_args(argv)
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline
    base = PipelineConfig()
    pipes = {k: GraspPipeline(base if c is None else replace(base, refinement=base.refinement.replace(plane_curl_rad=c)))
             for k, c in VARIANTS.items()}
    reqs = requests()
    times = {(k, r): [] for k in VARIANTS for r in reqs}
    last = {}
    for rnd in range(args.rounds):
        for k, pipe in pipes.items():
            for r, (pts, nrm, make, *_) in reqs.items():
                last[(k, r)] = pipe.generate(pts, nrm, make(rnd))
                times[(k, r)].append(last[(k, r)].timings)
    out = {}
    for (k, r), ts in times.items():
        warm = ts[1:]
        out.setdefault(k, {})[r] = {s: float(np.median([t[s] for t in warm])) for s in warm[0]}
        print(k, '|', r, {s: round(v, 3) for s, v in out[k][r].items()})
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + '\n')
    if args.figure:
        figure(args.figure, last, reqs)
    return out


if __name__ == '__main__':
    main()
