#!/usr/bin/env python3
"""Figure of the view smoothing (issue 13): a horizontal slice through the single-view
protocol's can seen from 40 deg with 3 mm depth noise, the observed points as the pipeline
receives them and after ``geometry.denoise_along_rays`` (the default two passes), over the true
surface. The camera is towards the bottom of the picture.

    python scripts/figure_view_denoise.py [--out docs/img/view_denoise.png]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.evaluation import single_view as sv
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.scene import prepare_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=Path('docs/img/view_denoise.png'))
    ap.add_argument('--object', default='can')
    args = ap.parse_args(argv)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cfg = sv.SingleViewConfig(objects=(args.object,))
    scene = sv.make_scene(cfg, args.object)
    view = sv.view_input(cfg, scene, sv.ViewSpec(40.0, noise_m=0.003))
    req = GraspRequest(viewpoint=[0.0, 0.0, 0.0], support_plane=view.plane)
    iters = PipelineConfig().view_denoise_iterations
    clouds = {n: prepare_scene(view.points, None, req, 0.005, 0, 2048, n)[0] for n in (0, iters)}
    mesh = scene.cloud.mesh
    surface = mesh.sample(200000)
    mid = float(np.median(sv.apply(view.to_object, clouds[0])[:, 2]))
    cam = sv.apply(view.to_object, np.zeros((1, 3)))[0]
    toward = cam[:2] / np.linalg.norm(cam[:2])                         # the camera's side, in x-y
    rot = np.array([[-toward[1], toward[0]], [-toward[0], -toward[1]]])  # camera side -> -y
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 4.2), sharex=True, sharey=True)
    true = surface[np.abs(surface[:, 2] - mid) < 0.0015][:, :2] @ rot.T * 1000
    for ax, (n, pts) in zip(axes, clouds.items()):
        obj = sv.apply(view.to_object, pts)
        band = obj[np.abs(obj[:, 2] - mid) < 0.004]
        rms = float(np.sqrt(np.mean(geometry.mesh_signed_distance(mesh, band) ** 2))) * 1000
        ax.scatter(true[:, 0], true[:, 1], s=0.3, c='0.7', label='true surface')
        xy = band[:, :2] @ rot.T * 1000
        ax.scatter(xy[:, 0], xy[:, 1], s=6, c='tab:red' if n == 0 else 'tab:blue',
                   label='observed points' if n == 0 else f'after {n} passes')
        ax.set_title(('as received' if n == 0 else f'smoothed along the rays ({n} passes)')
                     + f'\nRMS distance to the mesh {rms:.2f} mm')
        ax.set_aspect('equal')
        ax.set_xlabel('mm')
        ax.legend(loc='upper right', fontsize=7, markerscale=2)
    axes[0].set_ylabel('mm (camera below)')
    fig.suptitle(f'{args.object}, 40 deg, sigma 3 mm: an 8 mm slice of the view at mid-height', fontsize=10)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
