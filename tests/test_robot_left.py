"""Left robot hands (issue 15): a left human grasp retargeted and refined for ``allegro_left``.

The left grasps are made on an ellipsoid off the mirror plane; penetration is measured against
the analytic sphere on dense samples of the posed robot mesh (``sphere_depth``), not by the code
under test. That the robot hand is a left one is checked on the geometry: each robot fingertip
lands on its own human left fingertip, while the right Allegro hand cannot reach the left
keypoints (a mirror image is no rotation)."""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from shapes import fibonacci_sphere
from test_robot_stage import RADIUS, sphere_depth

from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES
from dcgrasp_ros.core.pipeline import handedness
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, to_npz_dict
from dcgrasp_ros.core.pipeline.robot_stage import RobotStage
from dcgrasp_ros.core.robot.spec import ROBOT_HANDS, SPEC_SUFFIX, robot_hand_spec
from dcgrasp_ros.core.robot.urdf import ROBOTS_DIR, SHIPPED_HANDS

REQUEST = dict(direction=(0.3, 0.2, -1.0), root_distance=0.09, num_samples=4, seed=3)


@pytest.fixture(scope='module')
def sphere():
    return fibonacci_sphere(2048, RADIUS)


@pytest.fixture(scope='module')
def left_pipeline():
    return GraspPipeline(PipelineConfig(checkpoint='none', robot_hand='allegro_left'))


@pytest.fixture(scope='module')
def right_pipeline():
    return GraspPipeline(PipelineConfig(checkpoint='none', robot_hand='allegro_right'))


@pytest.fixture(scope='module')
def left(left_pipeline, sphere):
    pts, nrm = sphere
    return left_pipeline.generate(pts, nrm, GraspRequest(hand_side='left', **REQUEST))


def test_the_spec_sides(tmp_path):
    assert robot_hand_spec('allegro_left').side == 'left'
    assert {robot_hand_spec(n).side for n in ('allegro_right', 'fourier_right')} == {'right'}
    spec = {'urdf': str(ROBOTS_DIR / SHIPPED_HANDS['allegro_left']), 'wrist_link': 'wrist',
            'wrist_axes': [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            'fingertips': {'thumb': 'link_15.0_tip', 'middle': 'link_7.0_tip'}}
    (tmp_path / 'r.json').write_text(json.dumps(spec))
    (tmp_path / 'l.json').write_text(json.dumps({**spec, 'side': 'left'}))
    (tmp_path / 'x.json').write_text(json.dumps({**spec, 'side': 'up'}))
    assert robot_hand_spec(str(tmp_path / 'r.json')).side == 'right'        # the default
    assert robot_hand_spec(str(tmp_path / 'l.json')).side == 'left'
    assert handedness.robot_hand_side(str(tmp_path / 'l.json')) == 'left'
    with pytest.raises(ValueError, match='"side" must be one of'):
        robot_hand_spec(str(tmp_path / 'x.json'))
    with pytest.raises(ValueError, match="side='up'"):
        dataclasses.replace(ROBOT_HANDS['allegro_left'], side='up').check(
            ROBOT_HANDS['allegro_left'].load())


def test_allegro_left_ships_beside_allegro_right():
    """The left URDF shares the right hand's identical mesh files; every file it names exists."""
    spec = ROBOT_HANDS['allegro_left']
    model = spec.load()
    assert model.name == 'allegro_left' and model.joint_names == tuple(f'joint_{i}.0' for i in range(16))
    files = {g.filename for link in model.links.values() for g in link.visuals + link.collisions
             if g.kind == 'mesh'}
    assert files and all(Path(f).is_file() for f in files)
    shared = {f for f in files if '/allegro_right/' in f}
    own = files - shared
    assert shared and {f.rsplit('/', 1)[1] for f in own} == {'base_link_left.obj',
                                                             'link_12.0_left.obj'}
    assert (ROBOTS_DIR / 'allegro_left' / 'LICENSE').read_text() == \
        (ROBOTS_DIR / 'allegro_right' / 'LICENSE').read_text()


def test_left_result_carries_robot_grasps_within_the_limits(left_pipeline, left):
    robot = left.robot
    assert left.hand_side == 'left' and robot is not None and robot.hand == 'allegro_left'
    assert robot.joint_positions.shape == (4, 16) and robot.fingertips.shape == (4, 4, 3)
    lim = left_pipeline.robot_stage().retargeter.fk.limits.numpy()
    q = robot.joint_positions
    assert ((q >= lim[:, 0] - 1e-6) & (q <= lim[:, 1] + 1e-6)).all()
    assert all(m['joint_limit_violation'] == 0.0 and m['refined'] for m in robot.metrics)
    assert np.allclose(np.linalg.det(robot.base_pose[:, :3, :3].astype(np.float64)), 1.0, atol=1e-4)
    assert 'robot_s' in left.timings
    out = to_npz_dict(left)
    assert str(out['robot_hand']) == 'allegro_left' and str(out['hand_side']) == 'left'
    assert out['robot_joint_positions'].shape == (4, 16)


def test_refinement_lowers_penetration_of_the_sphere(left_pipeline, left, sphere):
    pts, nrm = sphere
    plain = left_pipeline.robot_stage()(left, pts, nrm, refine=False)
    d_plain = sphere_depth(plain.vertices, plain.faces)
    d_ref = sphere_depth(left.robot.vertices, left.robot.faces)
    # the worst refined grasp stays within 5 mm (4.2 mm since the root weight 6 moved the human
    # grasps; 3.6 mm before), the mean is below half the plain retarget's
    assert d_plain.mean() > 0.005 and d_ref.max() < 0.005 and d_ref.mean() < 0.5 * d_plain.mean(), \
        (d_plain, d_ref)


def test_the_left_robot_hand_is_left(left_pipeline, right_pipeline, sphere):
    """On an ellipsoid off the mirror plane: the plain retarget's fingertips of allegro_left
    on the left grasps are as close to the human fingertips as allegro_right's on the mirrored
    right grasps (a few mm), every robot tip is nearest to its own human fingertip (thumb to
    thumb, index to index: the thumb is on the correct side), and the right hand forced onto the
    left grasps misses them by far."""
    pts, nrm = sphere
    pts = pts * np.array([1.0, 0.7, 1.3]) + np.array([0.01, 0.0, 0.0])
    nrm = nrm / np.array([1.0, 0.7, 1.3])
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    left = left_pipeline.generate(pts, nrm, GraspRequest(hand_side='left', **REQUEST))
    mirrored = dict(REQUEST, direction=(-0.3, 0.2, -1.0))
    right = right_pipeline.generate(handedness.mirror_points(pts), handedness.mirror_points(nrm),
                                    GraspRequest(**mirrored))
    lstage, rstage = left_pipeline.robot_stage(), right_pipeline.robot_stage()
    plain_l = lstage(left, pts, nrm, refine=False)
    plain_r = rstage(right, handedness.mirror_points(pts), handedness.mirror_points(nrm),
                     refine=False)
    err_l = np.array([m['fingertip_error_m'] for m in plain_l.metrics])
    err_r = np.array([m['fingertip_error_m'] for m in plain_r.metrics])
    assert err_l.mean() < 0.006 and abs(err_l.mean() - err_r.mean()) < 0.003, (err_l, err_r)
    human = {n: left.keypoints[:, KEYPOINT_NAMES.index(f'{n}_tip')] for n in
             ('thumb', 'index', 'middle', 'ring')}
    rt = lstage.retargeter
    for (h, link, _), k in zip([p for p in rt.spec.pairs if p[0].endswith('_tip')], range(4)):
        tip = plain_l.fingertips[:, k]
        d = {n: np.linalg.norm(tip - v, axis=1) for n, v in human.items()}
        assert all((d[h[:-4]] < d[n]).all() for n in d if n != h[:-4]), (h, link, d)
    forced = rstage(dataclasses.replace(left, hand_side='right'), pts, nrm, refine=False)
    err_f = np.array([m['fingertip_error_m'] for m in forced.metrics])
    assert err_f.mean() > 2.0 * err_l.mean(), (err_f, err_l)


def test_mismatched_sides_are_refused(left_pipeline, right_pipeline, left, sphere):
    pts, nrm = sphere
    with pytest.raises(ValueError, match=r"hand_side='right'.*robot_hand='allegro_left', a left"):
        left_pipeline.generate(pts, nrm, GraspRequest(**REQUEST))
    with pytest.raises(ValueError, match=r"hand_side='left'.*robot_hand='allegro_right', a right"):
        right_pipeline.generate(pts, nrm, GraspRequest(hand_side='left', **REQUEST))
    with pytest.raises(ValueError, match=r"hand_side='left'.*robot_hand='allegro_right'"):
        right_pipeline.robot_stage()(left, pts, nrm)
    handedness.check_robot_hand('allegro_left', 'left')
    handedness.check_robot_hand('none', 'right')


def test_a_user_urdf_with_a_left_spec_serves_left_requests(tmp_path, left_pipeline, left, sphere):
    """A copy of the robots folder with ``<name>.retarget.json`` beside the left URDF, saying
    side left: it retargets the left grasps and refuses right requests."""
    import shutil
    folder = tmp_path / 'hands'
    shutil.copytree(ROBOTS_DIR, folder)
    urdf = folder / SHIPPED_HANDS['allegro_left']
    spec = ROBOT_HANDS['allegro_left']
    tips = {h[:-4]: link for h, link, _ in spec.pairs if h.endswith('_tip')}
    urdf.with_name(urdf.stem + SPEC_SUFFIX).write_text(json.dumps(
        {'urdf': urdf.name, 'side': 'left', 'wrist_link': 'wrist',
         'wrist_axes': [[1, 0, 0], [0, 1, 0], [0, 0, 1]], 'fingertips': tips}))
    stage = RobotStage(str(urdf), left_pipeline.hand)
    assert stage.side == 'left'
    with pytest.raises(ValueError, match='a left robot hand'):
        handedness.check_robot_hand(str(urdf), 'right')
    pts, nrm = sphere
    out = stage(left, pts, nrm, refine=False)
    assert out.joint_positions.shape == (4, 16)
    assert np.mean([m['fingertip_error_m'] for m in out.metrics]) < 0.008


def _swap(name: str) -> str:
    """allegro_right link -> the allegro_left link in its mirror place (fingers 0 and 8 swap)."""
    for a, b in (('link_0.', 'link_8.'), ('link_1.', 'link_9.'), ('link_2.', 'link_10.'),
                 ('link_3.', 'link_11.')):
        if name.startswith(a):
            return b + name[len(a):]
        if name.startswith(b):
            return a + name[len(b):]
    return name


def test_allegro_left_is_the_mirror_of_allegro_right():
    """At random joint values, the posed collision geometry of allegro_left is that of
    allegro_right mirrored across its x-z plane (index and ring fingers swap, abductions
    negate), link by link; this pins the two thumb offsets corrected in the shipped URDF (10 and
    18 mm off before)."""
    from scipy.spatial import cKDTree
    from dcgrasp_ros.core.robot.retarget import Retargeter
    from dcgrasp_ros.core.robot.surface import RobotSurface
    import torch
    R, L = (Retargeter(f'allegro_{s}', torch.float64) for s in ('right', 'left'))
    sr, sl = RobotSurface(R.fk), RobotSurface(L.fk)
    lim = R.fk.limits
    q = lim[:, 0] + (lim[:, 1] - lim[:, 0]) * torch.rand(3, 16, generator=torch.Generator().manual_seed(2),
                                                         dtype=torch.float64)
    q_left = q.clone()
    q_left[:, 0:4], q_left[:, 8:12] = q[:, 8:12], q[:, 0:4]
    q_left[:, [0, 4, 8]] *= -1.0
    vr = sr.posed_mesh(R.fk(q)).numpy() * [1.0, -1.0, 1.0]
    vl = sl.posed_mesh(L.fk(q_left)).numpy()
    for name in R.fk.link_names:
        i, j = R.fk.link_index(name), L.fk.link_index(_swap(name))
        a, b = (sr.vertices.links == i).numpy(), (sl.vertices.links == j).numpy()
        assert a.sum() == b.sum(), name
        for k in range(3):
            if a.any():
                # boxes match exactly; the shared fingertip mesh is not quite symmetric (1 mm)
                assert cKDTree(vr[k, a]).query(vl[k, b])[0].max() < 0.002, name
