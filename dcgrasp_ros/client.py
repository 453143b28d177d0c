"""``grasp_client``: try a running ``grasp_node`` on your own mesh or cloud file.

    grasp_client --object mug.ply [--scale S] [--frame F] [--direction X Y Z]
                 [--root-distance M] [--shape B1 ... B10] [--num N] [--seed K]
                 [--timeout S] [--out-dir DIR] [--ros-args -r __ns:=/robot ...]
    grasp_client --object mug.obj --view ELEV_DEG [--view-distance M] [--view-azimuth DEG]
                 [--view-noise M] [--table-points FRACTION] [--support-plane-auto] ...

Loads the object (``core.objects.load_object``), publishes it as a PointCloud2 on
``object_cloud`` (reliable, transient-local, republished every 0.5 s until answered), sends one
request on ``grasp_request``, waits (bounded by ``--timeout``) for its ``grasp/result`` and writes
into ``--out-dir``: ``result.json`` (the node's answer), ``grasp.npz`` (the ``dcgrasp generate``
format, rebuilt from the result with the hand model) and ``grasp.png`` (the best grasp on the
object). Exit status 0 on an ``ok`` result, 1 on an ``error`` result, 2 on a timeout.

``--view``: what a robot's depth camera would send instead of the whole surface. The mesh
stands on a table (the plane z = 0 of its file frame, lowest point on it) and a virtual depth
camera (``core.geometry.camera``: 320 x 240 pixels over 60 deg, ray cast) looks at its
bounding-box centre from ``--view-distance`` at ``ELEV_DEG`` above the table. The client publishes
that single-view cloud (no normals) in the camera's optical frame (``camera_optical_frame``)
and sends the request with ``viewpoint`` [0, 0, 0] (the sensor at the frame origin) and the
table as ``support_plane`` (or ``auto``). The result's grasps are in the camera frame, and so
are ``grasp.npz`` and ``grasp.png``; ``view.npy`` (the organised cloud) and ``view.json``
(camera pose, table plane) are written beside them.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

RETRY_CODES = ('no_cloud', 'busy')
CAMERA_FRAME = 'camera_optical_frame'
"""frame_id of a ``--view`` cloud (the sensor at its origin, z forward, x right, y down)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='grasp_client', description=__doc__.splitlines()[0])
    p.add_argument('--object', required=True, metavar='FILE',
                   help='mesh (.obj/.ply/.stl/.glb) or cloud (.ply/.npy) in metres')
    p.add_argument('--scale', type=float, default=1.0, help='scale about the file origin')
    p.add_argument('--frame', default=None,
                   help=f"frame_id of the published cloud (default: 'object'; with --view "
                        f"{CAMERA_FRAME!r})")
    p.add_argument('--direction', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                   help="hand direction in the object's file frame (default: sampled); with "
                        "--view it is turned into the camera frame for the request")
    p.add_argument('--root-distance', type=float, metavar='M',
                   help='wrist to object distance in metres, 0.0-0.3 (default: sampled)')
    p.add_argument('--shape', type=float, nargs=10, metavar='B', help='10 betas (default: sampled)')
    p.add_argument('--num', type=int, default=None, help="grasps (default: the node's num_samples)")
    p.add_argument('--seed', type=int, default=None, help='seed for reproducible grasps')
    p.add_argument('--num-points', type=int, default=2048, help='points sampled from a mesh')
    p.add_argument('--timeout', type=float, default=120.0, help='seconds to wait for the result')
    p.add_argument('--out-dir', default='out/client', help='where the outputs are written')
    p.add_argument('--request-id', default=None, help='default: a random id')
    p.add_argument('--hand-model', default='builtin',
                   help="hand model used to rebuild the meshes (the node's hand_model)")
    p.add_argument('--hand-side', choices=('right', 'left'), default=None,
                   help="which hand grasps (default: the node's, right); a left grasp is the "
                        'mirror image of a right grasp on the mirrored object')
    p.add_argument('--no-render', action='store_true', help='skip grasp.png')
    _add_view_arguments(p)
    return p


def _add_view_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        'single view (--view)',
        'Send what a depth camera sees of the mesh standing on a table (z = 0 of its file '
        'frame) instead of its whole surface: the cloud in the camera optical frame '
        f'({CAMERA_FRAME!r}, no normals), viewpoint [0, 0, 0], the table as support_plane. '
        'The grasps in result.json, grasp.npz and grasp.png are then in the camera frame; '
        'view.npy (the organised H x W x 3 cloud, NaN holes) and view.json (camera pose in '
        'the table frame, object pose and table plane in the camera frame) are written too. '
        'The view is deterministic for --seed (seed 0 without it).')
    g.add_argument('--view', type=float, metavar='ELEV_DEG', default=None,
                   help='camera elevation above the table in degrees, 0 (face-on) to 89 (top-down)')
    g.add_argument('--view-distance', type=float, metavar='M', default=0.5,
                   help='camera distance to the bounding-box centre, metres (default 0.5)')
    g.add_argument('--view-azimuth', type=float, metavar='DEG', default=0.0,
                   help='camera azimuth about the table normal, degrees; 0: on the +x side (default 0)')
    g.add_argument('--view-noise', type=float, metavar='M', default=0.0015,
                   help='Gaussian depth noise along each ray, metres, 0 to 0.05 (default 0.0015)')
    g.add_argument('--table-points', type=float, metavar='FRACTION', default=0.0,
                   help='table points left in the cloud around the object, as a share of the '
                        "object's points, 0 to 1 (default 0: a clean segmentation)")
    g.add_argument('--support-plane-auto', action='store_true',
                   help="send support_plane 'auto' (the node detects the table) instead of the "
                        'known plane')


@dataclass
class TableView:
    """A virtual depth camera's view of a mesh standing on a table (``--view``)."""

    points: np.ndarray            # (M, 3) float32 metres, camera optical frame (finite)
    organised: np.ndarray         # (H, W, 3) float32, NaN where no return
    is_table: np.ndarray          # (M,) bool: a table leftover, not the object
    camera_pose: np.ndarray       # (4, 4) camera in the table frame: x_table = R x_cam + t
    object_to_camera: np.ndarray  # (4, 4) object file frame -> camera frame
    support_plane: np.ndarray     # (4,) [a, b, c, d] the table in the camera frame, normal up
    mesh: object                  # trimesh.Trimesh in the camera frame (for the picture)


def render_table_view(mesh, elevation_deg: float, rng: np.random.Generator, *,
                      distance_m: float = 0.5, azimuth_deg: float = 0.0, noise_m: float = 0.0015,
                      table_fraction: float = 0.0) -> TableView:
    """``mesh`` (file frame, +z up) standing on the table z = 0 with its lowest point, seen
    by the virtual depth camera from ``elevation_deg`` above the table (``rng``: the noise and
    the table points, the only randomness). Raises ValueError for a setting out of range or
    a view that sees fewer than ``MIN_POINTS`` object points."""
    from dcgrasp_ros.core.common.checks import MIN_POINTS
    from dcgrasp_ros.core.geometry.camera import orbit_pose, render_view
    from dcgrasp_ros.core.evaluation.single_view import TABLE_WORLD, resting_pose
    if not 0.0 <= float(elevation_deg) <= 89.0:
        raise ValueError(f'--view {elevation_deg}: expected an elevation in [0, 89] degrees')
    T_wo, _ = resting_pose(mesh, stand=False)                         # (4, 4) object -> table
    world_mesh = mesh.copy()
    world_mesh.apply_transform(T_wo)
    pose = orbit_pose(world_mesh.bounds.mean(0), distance_m, elevation_deg, azimuth_deg)
    dv = render_view(world_mesh, pose, rng, noise_m=noise_m, table_plane_world=TABLE_WORLD,
                     table_fraction=table_fraction)
    seen = int((~dv.is_table).sum())
    if seen < MIN_POINTS:
        raise ValueError(f'the camera sees {seen} points of the object (at least {MIN_POINTS} are '
                         f'needed): move it closer (--view-distance {distance_m:g})')
    to_cam = np.linalg.inv(pose) @ T_wo                               # (4, 4) object -> camera
    cam_mesh = mesh.copy()
    cam_mesh.apply_transform(to_cam)
    return TableView(points=dv.points.astype(np.float32), organised=dv.organised.astype(np.float32),
                     is_table=dv.is_table, camera_pose=pose, object_to_camera=to_cam,
                     support_plane=np.asarray(dv.table_plane, dtype=np.float64), mesh=cam_mesh)


def make_request(args, view: Optional[TableView] = None) -> dict:
    """The ``grasp_request`` JSON dict of the arguments; with a ``view``, in its camera frame:
    the direction turned into it, ``viewpoint`` the frame origin, the table as ``support_plane``."""
    req = {'request_id': args.request_id or f'grasp_client-{uuid.uuid4().hex[:8]}'}
    if args.direction is not None:
        d = np.asarray(args.direction, dtype=np.float64)
        req['direction'] = (d if view is None else view.object_to_camera[:3, :3] @ d).tolist()
    if args.root_distance is not None:
        req['root_distance'] = args.root_distance
    if args.shape is not None:
        req['shape'] = list(args.shape)
    if args.num is not None:
        req['num_samples'] = args.num
    if args.seed is not None:
        req['seed'] = args.seed
    if getattr(args, 'hand_side', None) is not None:
        req['hand_side'] = args.hand_side
    if view is not None:
        req['viewpoint'] = [0.0, 0.0, 0.0]
        req['support_plane'] = 'auto' if args.support_plane_auto else view.support_plane.tolist()
    return req


@dataclass
class Outgoing:
    """What the client sends: the cloud (in ``frame``), the request, and the picture's object
    (anything with ``points`` and ``mesh``: the loaded object or the table view)."""

    points: np.ndarray                # (P, 3) metres, in ``frame``
    normals: Optional[np.ndarray]     # (P, 3) or None (a camera view: the node estimates them)
    frame: str
    request: dict
    picture: object
    view: Optional[TableView] = None


def prepare(args) -> Outgoing:
    """Load ``--object`` and build the cloud and request (``--view``: render the single view).
    Raises ValueError / OSError when the object cannot be loaded or viewed."""
    from dcgrasp_ros.core.geometry.objects import load_object
    obj = load_object(args.object, scale=args.scale, num_points=args.num_points)
    if args.view is None:
        return Outgoing(obj.points, obj.normals, args.frame or 'object', make_request(args),
                        picture=obj)
    if obj.mesh is None:
        raise ValueError('--view needs a mesh (.obj/.ply/.stl/.glb with faces), not a point cloud')
    rng = np.random.default_rng(0 if args.seed is None else args.seed)
    view = render_table_view(obj.mesh, args.view, rng,
                             distance_m=args.view_distance, azimuth_deg=args.view_azimuth,
                             noise_m=args.view_noise, table_fraction=args.table_points)
    return Outgoing(view.points, None, args.frame or CAMERA_FRAME, make_request(args, view),
                    picture=view, view=view)


def write_view(out_dir: Path, view: TableView, frame: str) -> list[Path]:
    """``view.npy`` (the organised cloud, loadable by ``load_object``) and ``view.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / 'view.npy', view.organised)
    meta = {'frame_id': frame, 'camera_pose_in_table': view.camera_pose.tolist(),
            'object_to_camera': view.object_to_camera.tolist(),
            'support_plane': view.support_plane.tolist(), 'viewpoint': [0.0, 0.0, 0.0],
            'points': int(len(view.points)), 'table_points': int(view.is_table.sum())}
    (out_dir / 'view.json').write_text(json.dumps(meta, indent=1))
    return [out_dir / 'view.npy', out_dir / 'view.json']


def grasp_quality(metrics: dict):
    """The ``GraspQuality`` of one grasp's JSON ``metrics`` (null, a non-finite number, -> NaN)."""
    from dataclasses import fields
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspQuality
    return GraspQuality(**{f.name: np.nan if metrics.get(f.name) is None else metrics[f.name]
                           for f in fields(GraspQuality)})


def robot_npz_dict(result: dict) -> dict[str, np.ndarray]:
    """The ``robot_*`` arrays of a ``grasp/result`` JSON's robot block (empty without one):
    ``robot_hand``, ``robot_joint_names``, ``robot_joint_positions (N, J)``, ``robot_base_pose
    (N, 4, 4)``, ``robot_fingertip_names``, ``robot_fingertips (N, T, 3)``. The robot mesh is not
    in the JSON (``grasp/robot_marker`` carries the best one)."""
    import torch

    from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix, quaternion_to_axis_angle
    robot, grasps = result.get('robot'), result.get('grasps') or []
    if not robot or not all(isinstance(g.get('robot'), dict) for g in grasps):
        return {}
    blocks = [g['robot'] for g in grasps]
    xyzw = np.asarray([b['base_pose']['orientation'] for b in blocks], np.float64)   # (N, 4)
    T = np.tile(np.eye(4), (len(blocks), 1, 1))                                      # (N, 4, 4)
    wxyz = torch.from_numpy(np.roll(xyzw, 1, axis=-1))
    T[:, :3, :3] = axis_angle_to_matrix(quaternion_to_axis_angle(wxyz)).numpy()
    T[:, :3, 3] = [b['base_pose']['position'] for b in blocks]
    return {'robot_hand': np.asarray(robot['hand'], dtype=np.str_),
            'robot_joint_names': np.asarray(robot['joint_names'], dtype=np.str_),
            'robot_joint_positions': np.asarray([b['joint_positions'] for b in blocks], np.float32),
            'robot_base_pose': T.astype(np.float32),
            'robot_fingertip_names': np.asarray(robot['fingertip_names'], dtype=np.str_),
            'robot_fingertips': np.asarray([b['fingertips'] for b in blocks], np.float32)}


def result_to_npz_dict(result: dict, hand) -> dict[str, np.ndarray]:
    """The CLI's .npz arrays (``core.pipeline.to_npz_dict``) rebuilt from a ``grasp/result``
    JSON: meshes from the hand model's forward pass (the left hand model for a left result,
    ``core.pipeline.handedness``), everything else from the JSON; ``robot_*`` from its robot
    block (:func:`robot_npz_dict`)."""
    from dcgrasp_ros.conversions import pre_grasp_fields
    from dcgrasp_ros.core.pipeline import handedness
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspResult, to_npz_dict
    grasps = result['grasps']
    if not grasps:
        raise ValueError('result has no grasps')
    side = str(result.get('hand_side') or 'right')

    def stack(key, dtype=np.float32):
        return np.asarray([g[key] for g in grasps], dtype=dtype)

    def forward(t, p, s):
        out = handedness.hand_forward(hand, t, p, s, side)
        return out.vertices.cpu().numpy().astype(np.float32)  # (N, S, 3) metres

    translation, pose, shape = stack('translation'), stack('pose'), stack('shape')
    has_init = all('init_translation' in g and 'init_pose' in g for g in grasps)
    init_t = stack('init_translation') if has_init else translation
    init_p = stack('init_pose') if has_init else pose
    req_d = result.get('requested_direction')
    req_r = result.get('requested_root_distance')
    gr = GraspResult(
        hand_vertices=forward(translation, pose, shape),
        init_hand_vertices=forward(init_t, init_p, shape),
        hand_faces=handedness.hand_faces(hand, side),
        root=stack('root'), direction=stack('direction'), translation=translation, pose=pose,
        shape=shape, joint_positions=stack('joint_positions'), keypoints=stack('keypoints'),
        distance_profile=stack('distance_profile') if all('distance_profile' in g for g in grasps)
        else np.zeros((len(grasps), 0), np.float32),
        requested_direction=np.asarray(req_d if req_d is not None else [np.nan] * 3, np.float32),
        requested_root_distance=float('nan') if req_r is None else float(req_r),
        sampled_controls={k: v for k, v in (result.get('sampled_controls') or {}).items()},
        metrics=[grasp_quality(g['metrics']) for g in grasps],
        best_index=int(result.get('best_index') or 0),
        timings={k: float(v) for k, v in (result.get('timings') or {}).items()},
        generator=str(result.get('generator') or ''),
        init_translation=init_t, init_pose=init_p,
        joint_names=tuple(result.get('joint_names') or hand.joint_names),
        joint_position_names=tuple(result.get('joint_position_names') or ()),
        direction_vertex_ids=hand.direction_vertex_ids.cpu().numpy().astype(np.int64),
        profile_vertex_ids=hand.profile_vertex_ids.cpu().numpy().astype(np.int64),
        seed=int(result.get('seed') or 0),
        **pre_grasp_fields(grasps),
        hand_length_m=stack('hand_length_m') if all('hand_length_m' in g for g in grasps) else None,
        hand_side=side,
    )
    return {**to_npz_dict(gr), **robot_npz_dict(result)}


def write_outputs(out_dir: Path, result: dict, obj, hand, render: bool = True) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / 'result.json']
    paths[0].write_text(json.dumps(result, indent=1))
    if result.get('status') != 'ok':
        return paths
    arrays = result_to_npz_dict(result, hand)
    np.savez(out_dir / 'grasp.npz', **arrays)
    paths.append(out_dir / 'grasp.npz')
    if render:
        from dcgrasp_ros.core.evaluation.render import render_scene
        best = int(arrays['best_index'])
        meshes = []
        if getattr(obj, 'mesh', None) is not None:
            meshes.append((np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces),
                           (0.62, 0.66, 0.72)))
        meshes.append((arrays['hand_vertices'][best], arrays['hand_faces'], (0.93, 0.72, 0.60)))
        png = render_scene(out_dir / 'grasp.png', meshes,
                           points=None if meshes[:-1] else obj.points,
                           views=((20.0, -60.0), (20.0, 30.0), (70.0, -90.0)),
                           titles=[f'best grasp #{best}', 'side', 'top'])
        paths.append(Path(png))
    return paths


class _Session:
    """The client's ROS side: the latched cloud publisher, the request publisher and the
    ``grasp/result`` subscription, with a bounded exchange loop."""

    def __init__(self, node, request: dict, cloud_msg):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String
        self.node, self.request, self.cloud_msg, self._String = node, request, cloud_msg, String
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        self.cloud_pub = node.create_publisher(PointCloud2, 'object_cloud', latched)
        self.req_pub = node.create_publisher(String, 'grasp_request', reliable)
        self.results: list[dict] = []
        node.create_subscription(String, 'grasp/result', self._on_result, reliable)

    def _on_result(self, msg) -> None:
        try:
            res = json.loads(msg.data)
        except ValueError:
            return
        if res.get('request_id') == self.request['request_id']:
            self.results.append(res)

    def _spin(self, seconds: float) -> None:
        import rclpy
        rclpy.spin_once(self.node, timeout_sec=seconds)

    def wait_for_node(self, deadline: float) -> None:
        """Spin until a grasp node is connected (or the deadline passes)."""
        result_topic = self.node.resolve_topic_name('grasp/result')
        while time.monotonic() < deadline and not (
                self.req_pub.get_subscription_count() and self.cloud_pub.get_subscription_count()
                and self.node.count_publishers(result_topic)):
            self._spin(0.1)

    def exchange(self, deadline: float) -> dict | None:
        """Keep the cloud fresh, send the request (again after a retryable error) and return
        the final result, or None at the deadline."""
        log = self.node.get_logger()
        last_cloud, send_at, sent_at = 0.0, None, None
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now - last_cloud > 0.5:  # keep the node's cloud fresh until answered
                self.cloud_pub.publish(self.cloud_msg)
                last_cloud = now
                send_at = now + 0.3 if send_at is None else send_at  # the cloud goes first
            if send_at is not None and now >= send_at and sent_at is None:
                self.req_pub.publish(self._String(data=json.dumps(self.request)))
                sent_at = now
                log.info(f'request {self.request["request_id"]} sent')
            self._spin(0.05)
            results, self.results = self.results, []
            final = [r for r in results if r.get('error_code') not in RETRY_CODES]
            if final:
                final[0]['client_latency_s'] = time.monotonic() - sent_at
                return final[0]
            if results:  # no cloud yet / busy: try again shortly
                log.info(f'{results[-1].get("error_code")}: retrying')
                sent_at, send_at = None, time.monotonic() + 0.5
        return None


def _report(res: dict, args, out: Outgoing, log) -> int:
    """Write the outputs of a final result; the exit status (0 ok, 1 error result)."""
    paths = write_outputs(Path(args.out_dir), res, out.picture, hand=_hand(args, res),
                          render=not args.no_render)
    if out.view is not None:
        paths += write_view(Path(args.out_dir), out.view, out.frame)
    if res.get('status') == 'ok':
        log.info(f'{len(res["grasps"])} {res.get("hand_side", "right")}-hand grasps, best '
                 f'#{res["best_index"]}, {res["client_latency_s"]:.2f} s')
        line = robot_line(res)
        if line:
            log.info(line)
        code = 0
    else:
        log.error(f'the node answered with an error: {res.get("error")}')
        code = 1
    for p in paths:
        print(p)
    return code


def robot_line(res: dict) -> str | None:
    """What the best grasp's robot hand looks like (None without a robot block)."""
    robot, grasps = res.get('robot'), res.get('grasps') or []
    best = int(res.get('best_index') or 0)
    if not robot or best >= len(grasps) or not isinstance(grasps[best].get('robot'), dict):
        return None
    block = grasps[best]['robot']
    m = block.get('metrics') or {}
    pen, err = m.get('max_penetration_m'), m.get('fingertip_error_m')
    joints = ', '.join(f'{n} {q:+.2f}' for n, q in zip(robot['joint_names'], block['joint_positions']))
    return (f"robot hand {robot['hand']} (best grasp): penetration "
            f"{'n/a' if pen is None else f'{1000 * pen:.1f} mm'}, fingertip error "
            f"{'n/a' if err is None else f'{1000 * err:.1f} mm'}, fingertips within 5 mm "
            f"{m.get('fingertips_in_contact', 'n/a')} of {len(robot['fingertip_names'])}; "
            f'joints: {joints}')


def _load(args) -> Optional[Outgoing]:
    """What to send, or None after saying why the object cannot be loaded or viewed."""
    try:
        return prepare(args)
    except (OSError, ValueError) as exc:
        print(f'grasp_client: cannot send {args.object}: {exc}', file=sys.stderr)
        return None


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from dcgrasp_ros.conversions import arrays_to_pointcloud2

    argv = sys.argv if argv is None else ['grasp_client'] + list(argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    if args.timeout <= 0:
        print('grasp_client: --timeout must be > 0 seconds', file=sys.stderr)
        return 2
    out = _load(args)
    if out is None:
        return 2
    request = out.request
    rclpy.init(args=argv)
    node = rclpy.create_node('grasp_client')
    log = node.get_logger()
    cloud_msg = arrays_to_pointcloud2(out.points, out.normals, frame_id=out.frame,
                                      stamp=node.get_clock().now().to_msg())
    session = _Session(node, request, cloud_msg)
    deadline = time.monotonic() + args.timeout
    code = 2
    try:
        topic = node.resolve_topic_name('grasp_request')
        log.info(f'waiting for a grasp node on {topic} ({len(out.points)} points in '
                 f'{out.frame!r}) ...')
        session.wait_for_node(deadline)
        res = session.exchange(deadline)
        if res is not None:
            code = _report(res, args, out, log)
        else:
            log.error(f'no result for {request["request_id"]} within {args.timeout:g} s; is '
                      f'grasp_node running (topic {topic})?')
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def _hand(args, result):
    if result.get('status') != 'ok':
        return None
    from dcgrasp_ros.core.hand.model import load_hand_model
    hand = load_hand_model(None if args.hand_model == 'builtin' else args.hand_model)
    if result.get('hand_id') and result['hand_id'] != hand.hand_id:
        print(f"grasp_client: warning: the node used hand {result['hand_id']!r}, rebuilding with "
              f"{hand.hand_id!r} (pass --hand-model)", file=sys.stderr)
    return hand


if __name__ == '__main__':
    sys.exit(main())
