"""Left hands (core/pipeline/handedness.py): the mirror image of a right grasp on the mirrored
object, with a left-hand mesh, left-hand parameters and a right-handed left wrist frame,
checked against the hand model's geometry."""
import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES
from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.pipeline import handedness as H
from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, GraspRequest, PipelineConfig
from dcgrasp_ros.core.refinement.config import RefinementConfig
from shapes import fibonacci_sphere

pytestmark = pytest.mark.usefixtures('one_thread')

M = np.diag([-1.0, 1.0, 1.0])
KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}


def _object():
    """An ellipsoid off the mirror plane (mirroring changes it), with its normals."""
    pts, nrm = fibonacci_sphere(512)
    scale = np.array([1.6, 0.8, 1.0])
    nrm = nrm / scale
    return pts * scale + [0.05, 0.01, 0.3], nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


@pytest.fixture(scope='module')
def pipe():
    return GraspPipeline(PipelineConfig(checkpoint='none', refinement=RefinementConfig(iterations=25),
                                        max_points=512))


@pytest.fixture(scope='module')
def hand64():
    return load_hand_model(dtype=torch.float64)


def _left(request: GraspRequest) -> GraspRequest:
    """The left request of the mirrored scene."""
    return dataclasses.replace(H.mirror_request(request), hand_side='left')


def _assert_mirrored(left, right):
    for name in (*H.POINT_FIELDS, *H.POSE_FIELDS):
        a, b = getattr(left, name), getattr(right, name)
        if b is None:
            assert a is None, name
            continue
        expect = H.mirror_points(b) if name in H.POINT_FIELDS else H.mirror_axis_angle(b)
        np.testing.assert_allclose(a, expect, atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(left.hand_faces, right.hand_faces[:, [0, 2, 1]])
    for name in ('shape', 'distance_profile', 'table_clearance', 'hand_length_m',
                 'pre_grasp_clearance_m', 'pre_grasp_clear'):
        np.testing.assert_allclose(getattr(left, name), getattr(right, name), atol=1e-6,
                                   err_msg=name)
    assert [m.as_dict() for m in left.metrics] == pytest.approx(
        [m.as_dict() for m in right.metrics], abs=1e-6, nan_ok=True)
    assert (left.best_index, left.seed, left.warnings) == (right.best_index, right.seed,
                                                          right.warnings)


def test_left_grasp_on_the_mirrored_object_is_the_mirror_of_the_right_grasp(pipe):
    pts, nrm = _object()
    req = GraspRequest(direction=(0.3, -0.2, -1.0), root_distance=0.08, num_samples=3, seed=5,
                       viewpoint=(0.2, 0.1, -0.2), support_plane=(0.0, 0.0, 1.0, -0.25))
    right = pipe.generate(pts, nrm, req)
    left = pipe.generate(H.mirror_points(pts), H.mirror_points(nrm), _left(req))
    assert (right.hand_side, left.hand_side) == ('right', 'left')
    _assert_mirrored(left, right)
    np.testing.assert_allclose(left.requested_direction, M @ np.asarray(req.direction), atol=1e-6)
    np.testing.assert_allclose(left.viewpoint, [-0.2, 0.1, -0.2], atol=1e-6)
    np.testing.assert_allclose(left.support_plane, right.support_plane * [-1, 1, 1, 1], atol=1e-6)
    assert left.support_plane_mode == 'given'


def test_sampled_direction_is_reported_in_the_left_frame_and_runs_are_deterministic(pipe):
    pts, nrm = _object()
    right = pipe.generate(pts, nrm, GraspRequest(num_samples=2, seed=3))
    left_req = GraspRequest(num_samples=2, seed=3, hand_side='left')
    left = pipe.generate(H.mirror_points(pts), H.mirror_points(nrm), left_req)
    again = pipe.generate(H.mirror_points(pts), H.mirror_points(nrm), left_req)
    _assert_mirrored(left, right)
    np.testing.assert_allclose(left.sampled_controls['direction'],
                               M @ right.sampled_controls['direction'], atol=1e-7)
    for name in (*H.POINT_FIELDS[:6], *H.POSE_FIELDS[:2]):
        np.testing.assert_array_equal(getattr(left, name), getattr(again, name), err_msg=name)


def test_left_parameters_rebuild_the_left_mesh(pipe):
    """The result's left pose/translation through the left hand model (M . right(M t,
    flip(pose))) give the result's own left mesh, keypoints and wrist."""
    pts, nrm = _object()
    left = pipe.generate(pts, nrm, GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.07,
                                               num_samples=2, seed=1, hand_side='left'))
    out = H.hand_forward(pipe.hand, left.translation, left.pose, left.shape, 'left')
    np.testing.assert_allclose(out.vertices.numpy(), left.hand_vertices, atol=2e-5)
    np.testing.assert_allclose(out.keypoints.numpy(), left.keypoints, atol=2e-5)
    np.testing.assert_allclose(out.joints[:, 0].numpy(), left.root, atol=2e-5)
    np.testing.assert_array_equal(H.hand_faces(pipe.hand, 'left'), left.hand_faces)


def test_mirrored_rotation_is_m_r_m():
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(64, 3)) * rng.uniform(0.0, 3.0, size=(64, 1))
    R = axis_angle_to_matrix(torch.as_tensor(aa)).numpy()
    R_mirror = axis_angle_to_matrix(torch.as_tensor(H.mirror_axis_angle(aa))).numpy()
    np.testing.assert_allclose(R_mirror, M @ R @ M, atol=1e-12)
    np.testing.assert_array_equal(H.mirror_axis_angle(H.mirror_axis_angle(aa)), aa)


def _rest_pair(hand, pose_name='flat', orient=(0.0, 0.0, 0.0)):
    """A right hand in a named pose and the left hand of its mirror image (left parameters:
    the pose flipped, the translation mirrored)."""
    pose = hand.named_pose(pose_name).numpy()
    pose[:, 0] = orient
    t, s = np.array([[0.02, -0.01, 0.03]]), np.zeros((1, 10))
    return {'right': H.hand_forward(hand, t, pose, s, 'right'),
            'left': H.hand_forward(hand, H.mirror_points(t), H.mirror_axis_angle(pose), s, 'left')}, pose


def _chirality(flat, fist):
    """sign det[palm side, thumb side, fingers] from the geometry alone: the palm side is
    where the fingers curl to, the thumb side points from the pinky to the thumb tip."""
    k, kf = flat.keypoints[0].numpy(), fist.keypoints[0].numpy()
    tips = [KP[f'{f}_tip'] for f in ('index', 'middle', 'ring', 'pinky')]
    palm = (kf[tips] - k[tips]).mean(0)
    thumb = k[KP['thumb_tip']] - k[KP['pinky_tip']]
    fingers = k[KP['middle_tip']] - k[KP['wrist']]
    return np.sign(np.linalg.det(np.stack([palm, thumb, fingers]))), palm, thumb, fingers


@pytest.mark.parametrize('orient', [(0.0, 0.0, 0.0), (0.4, -1.1, 2.0)])
def test_the_left_hand_is_a_left_hand(hand64, orient):
    flat, _ = _rest_pair(hand64, 'flat', orient)
    fist, _ = _rest_pair(hand64, 'fist', orient)
    assert _chirality(flat['right'], fist['right'])[0] == 1.0
    assert _chirality(flat['left'], fist['left'])[0] == -1.0
    # the right-hand palm-normal rule ((index1 - wrist) x (pinky1 - wrist)) points out of the
    # palm of the right hand and out of the back of the left hand
    from dcgrasp_ros.core.hand.model import palm_normal
    for side, sign in (('right', 1.0), ('left', -1.0)):
        palm = _chirality(flat[side], fist[side])[1]
        assert sign * float(palm_normal(flat[side].joints[0].numpy()) @ palm) > 0, side


def _signed_volume(vertices, faces):
    v = vertices - vertices.mean(0)
    return float(np.einsum('fi,fi->f', v[faces[:, 0]], np.cross(v[faces[:, 1]], v[faces[:, 2]])).sum()) / 6


def test_left_faces_point_out_of_the_left_mesh(hand64):
    flat, _ = _rest_pair(hand64, 'relaxed', (0.3, 0.2, -0.5))
    right_faces, left_faces = H.hand_faces(hand64, 'right'), H.hand_faces(hand64, 'left')
    vr, vl = flat['right'].vertices[0].numpy(), flat['left'].vertices[0].numpy()
    assert _signed_volume(vr, right_faces) > 0
    assert _signed_volume(vl, left_faces) > 0
    assert _signed_volume(vl, right_faces) < 0          # the right winding would turn it inside out
    assert _signed_volume(vl, left_faces) == pytest.approx(_signed_volume(vr, right_faces), rel=1e-9)


def test_left_wrist_frame_is_right_handed_palm_out_pinky_side_fingers(hand64):
    flat, pose = _rest_pair(hand64, 'flat', (0.4, -1.1, 2.0))
    fist, _ = _rest_pair(hand64, 'fist', (0.4, -1.1, 2.0))
    for side, thumb_sign in (('right', 1.0), ('left', -1.0)):
        out = flat[side]
        side_pose = pose if side == 'right' else H.mirror_axis_angle(pose)
        arrs = H.convention_arrays(out.keypoints, side_pose, out.joints[:, 0], side)
        T = arrs['wrist_pose_robot'][0].astype(np.float64)
        R = T[:3, :3]
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
        _, palm, thumb, fingers = _chirality(out, fist[side])
        assert R[:, 0] @ palm > 0                        # x out of the palm
        assert thumb_sign * (R[:, 1] @ thumb) > 0        # y: thumb side (right), pinky side (left)
        assert R[:, 2] @ fingers > 0                     # z along the fingers
        np.testing.assert_allclose(T[:3, 3], out.joints[0, 0].numpy(), atol=1e-6)
        wrist = arrs['keypoints_wrist'][0]
        assert thumb_sign * wrist[KP['thumb_tip'], 1] > 0
        np.testing.assert_allclose(wrist, (out.keypoints[0].numpy() - T[:3, 3]) @ R, atol=1e-5)
        np.testing.assert_allclose(arrs['keypoints_mediapipe'][0, 4],
                                   out.keypoints[0, KP['thumb_tip']].numpy(), atol=1e-6)
    # the closed form of the left frame: R(pose_left[0]) @ C_L^T
    C_L = H.REST_TO_ROBOT_LEFT
    assert np.linalg.det(C_L) == pytest.approx(1.0)
    left_orient = H.mirror_axis_angle(pose)[0, 0]
    direct = axis_angle_to_matrix(torch.as_tensor(left_orient)[None]).numpy()[0] @ C_L.T
    np.testing.assert_allclose(R, direct, atol=1e-5)


def test_mirror_helpers_check_their_inputs():
    assert H.mirror_plane('auto') == 'auto' and H.mirror_plane(None) is None
    np.testing.assert_array_equal(H.mirror_plane([0.6, 0.8, 0.0, -0.1]), [-0.6, 0.8, 0.0, -0.1])
    with pytest.raises(ValueError, match='support_plane'):
        H.mirror_plane([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r'\(\.\.\., 3\)'):
        H.mirror_points(np.zeros((4, 2)))
    with pytest.raises(ValueError, match='faces'):
        H.mirror_faces(np.zeros((4, 4), int))
    with pytest.raises(ValueError, match="hand_side='up'"):
        H.convention_arrays(np.zeros((1, 21, 3)), np.zeros((1, 16, 3)), np.zeros((1, 3)), 'up')
    pts = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(H.mirror_points(H.mirror_points(pts)), pts)
    assert torch.equal(H.mirror_points(torch.ones(2, 3))[:, 0], -torch.ones(2))


@pytest.mark.parametrize('robot_hand', ['allegro_right', 'fourier_right'])
def test_left_requests_with_a_right_robot_hand_are_refused_by_name(robot_hand):
    def never(*args, **kwargs):
        raise AssertionError('the pipeline must not run')
    pipeline = SimpleNamespace(config=SimpleNamespace(robot_hand=robot_hand), generate=never)
    pts, nrm = _object()
    with pytest.raises(ValueError, match=r"hand_side='left'.*robot_hand=.*a right robot hand") as err:
        H.generate_left(pipeline, pts, nrm, GraspRequest(hand_side='left', seed=0))
    assert robot_hand in str(err.value)
    H.check_robot_hand(robot_hand, 'right')       # right hands are served
    H.check_robot_hand('none', 'left')
    H.check_robot_hand('allegro_left', 'left')    # and left ones by a left hand
    with pytest.raises(ValueError, match=r"hand_side='right'.*'allegro_left', a left robot hand"):
        H.check_robot_hand('allegro_left', 'right')
    with pytest.raises(ValueError, match='robot_hand='):
        H.check_robot_hand('/tmp/definitely/missing.urdf', 'left')