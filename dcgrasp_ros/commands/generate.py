"""`dcgrasp generate`: grasps for an object file (diffusion candidates + refinement).

The object is used in its own file frame, scaled about the file's origin (never re-centred):
every array in the .npz is in that frame, metres. See ``core.pipeline.to_npz_dict`` for the
keys. A mesh file is a complete object (no viewpoint unless --viewpoint); a cloud file (a single
depth view) is oriented towards --viewpoint when given. --support-plane keeps hand and forearm
above the table (see ``core.pipeline.scene``). --hand-side left gives left hands (the mirror
image of right grasps on the mirrored object, ``core.pipeline.handedness``); --robot-hand also
retargets every grasp to a robot hand and refines it (``robot_*`` arrays).
"""
from __future__ import annotations

import argparse
import sys


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser('generate', help=__doc__.splitlines()[0],
                              description=__doc__)
    p.add_argument('--object', required=True, metavar='FILE',
                   help='mesh (.obj .ply .stl .glb) or cloud (.ply .npy) in metres')
    p.add_argument('--scale', type=float, default=1.0, help='scale about the file origin')
    p.add_argument('--num', type=int, default=8, metavar='N', help='grasps to generate (1..64)')
    p.add_argument('--direction', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                   help='hand direction (normalised); default: sampled uniformly')
    p.add_argument('--root-distance', type=float, metavar='M',
                   help='wrist to nearest object point, metres in (0, 0.3]; default U[0.05, 0.11]')
    p.add_argument('--shape', type=float, nargs=10, metavar='B',
                   help='10 shape betas, |beta| <= 5; default N(0, I)')
    p.add_argument('--seed', type=int, default=None, help='random seed (recorded in the output)')
    p.add_argument('--viewpoint', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                   help='sensor position in the file frame (metres): normals face it; default: '
                        'none (a complete object)')
    p.add_argument('--support-plane', nargs='+', metavar='A|auto',
                   help="table plane a x + b y + c z + d = 0 (4 numbers, normal away from the "
                        "table) or 'auto' (detected, its points dropped); default: none")
    p.add_argument('--hand-side', default='right', choices=('right', 'left'),
                   help="which hand grasps (default right); a left grasp is the mirror image of a "
                        'right grasp on the mirrored object (core.pipeline.handedness)')
    p.add_argument('--robot-hand', default='none', metavar='NAME|URDF',
                   help="also retarget every grasp to a robot hand and refine it: 'allegro_right', "
                        "'fourier_right', 'allegro_left' (with --hand-side left), a retargeting "
                        "spec .json, or a .urdf with its '<name>.retarget.json' beside it; a robot "
                        "hand serves only its own side (exit 2 otherwise); default 'none'")
    p.add_argument('--checkpoint', default=None, metavar='DIR',
                   help="diffusion checkpoint directory (default: the shipped weights; 'none': "
                        'placement candidates + refinement only)')
    p.add_argument('--points', type=int, default=2048, help='object points sampled / kept')
    p.add_argument('--device', default='cpu', help="'cpu' or 'cuda[:N]'")
    p.add_argument('--out', default='grasps.npz', metavar='FILE.npz', help='output file')
    p.add_argument('--render', default=None, metavar='FILE.png', help='also render the best grasp')
    return p


def support_plane_arg(values):
    """``--support-plane`` values -> None, 'auto' or 4 floats; ValueError otherwise."""
    if values is None:
        return None
    if len(values) == 1 and values[0] == 'auto':
        return 'auto'
    try:
        plane = [float(v) for v in values]
    except ValueError:
        plane = []
    if len(plane) != 4:
        raise ValueError(f"--support-plane {' '.join(values)}: expected 4 numbers A B C D or "
                         "'auto'")
    return plane


def npz_dict(result) -> dict:
    """The ``.npz`` arrays of a result (``core.pipeline.to_npz_dict``: it includes ``hand_side``
    and that side's conventions)."""
    from dcgrasp_ros.core.pipeline.grasp_pipeline import to_npz_dict
    return to_npz_dict(result)


def robot_summary(robot, best: int) -> str:
    """One line on the best grasp's robot hand (``core.robot.grasps.RobotGrasps``)."""
    m = dict(robot.metrics[best]) if best < len(robot.metrics or ()) else {}

    def mm(key):
        v = m.get(key)
        return 'n/a' if v is None else f'{1000 * float(v):.1f} mm'
    tips = m.get('fingertips_in_contact')
    return (f'robot hand {robot.hand}: {len(robot.joint_names)} joints, best grasp penetration '
            f"{mm('max_penetration_m')}, fingertip error {mm('fingertip_error_m')}, "
            f"{'n/a' if tips is None else int(tips)} of {len(robot.fingertip_names)} fingertips "
            f'within 5 mm; ' + ', '.join(f'{k} {v:.3f}s' for k, v in dict(robot.timings).items()))


def run(args) -> int:
    import numpy as np

    from dcgrasp_ros.core.geometry.objects import load_object
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, GraspRequest, PipelineConfig

    try:
        cloud = load_object(args.object, scale=args.scale, num_points=args.points)
        request = GraspRequest(direction=args.direction, root_distance=args.root_distance,
                               shape=args.shape, num_samples=args.num, seed=args.seed,
                               viewpoint=args.viewpoint,
                               support_plane=support_plane_arg(args.support_plane),
                               hand_side=args.hand_side)
        config = PipelineConfig(checkpoint=args.checkpoint, device=args.device,
                                max_points=max(32, min(args.points, 100000)),
                                robot_hand=args.robot_hand)
        pipeline = GraspPipeline(config)
        result = pipeline.generate(cloud.points, cloud.normals, request)
    except ValueError as exc:
        print(f'dcgrasp generate: error: {exc}', file=sys.stderr)
        return 2
    np.savez(args.out, **npz_dict(result))
    best = result.metrics[result.best_index]
    t = result.timings
    print(f'{len(result.metrics)} {result.hand_side}-hand grasps ({result.generator}) -> {args.out}; '
          f'best #{result.best_index}: '
          f'penetration {1000 * best.max_penetration_m:.1f} mm, '
          f'r error {1000 * best.root_distance_error_m:.1f} mm, '
          f'angle error {best.angle_error_deg:.1f} deg, contact {best.in_contact}')
    print('timings: ' + ', '.join(f'{k} {v:.3f}s' for k, v in t.items()))
    if result.robot is not None:
        print(robot_summary(result.robot, result.best_index))
    if result.support_plane_mode != 'none':
        clear = np.asarray(result.table_clearance)
        print(f'support plane ({result.support_plane_mode}) '
              f'{np.round(np.asarray(result.support_plane, np.float64), 4).tolist()}: best grasp '
              f'clearance '
              f'{1000 * clear[result.best_index]:.1f} mm, {int((clear < -0.005).sum())} of '
              f'{clear.size} grasps more than 5 mm below')
    for warning in result.warnings:
        print(f'warning: {warning}')
    if result.sampled_controls:
        print('sampled controls: ' + ', '.join(
            f'{k}={np.round(v, 4).tolist() if not isinstance(v, int) else v}'
            for k, v in result.sampled_controls.items()))
    if args.render:
        from dcgrasp_ros.core.evaluation.render import render_scene
        i = result.best_index
        meshes = [(result.hand_vertices[i], result.hand_faces)]
        if result.robot is not None:
            meshes.append((result.robot.vertices[i], result.robot.faces, (0.55, 0.58, 0.62)))
        obj_pts = np.asarray(cloud.points)
        if cloud.mesh is not None:
            meshes.append((np.asarray(cloud.mesh.vertices), np.asarray(cloud.mesh.faces),
                           (0.6, 0.7, 0.9)))
            obj_pts = None
        render_scene(args.render, meshes, obj_pts, views=((20.0, -60.0), (20.0, 60.0)))
        print(f'rendered -> {args.render}')
    return 0
