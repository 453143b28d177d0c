"""`dcgrasp generate --hand-side / --robot-hand` and grasp_client's npz of left and robot-hand
results (the client rebuilds the left mesh with the left hand model)."""
import json

import numpy as np
import pytest

from dcgrasp_ros import cli
from dcgrasp_ros.core.pipeline import handedness

pytestmark = pytest.mark.usefixtures('one_thread')


def _clouds(tmp_path):
    v = np.random.default_rng(0).normal(size=(600, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pts = np.array([0.2, 0.05, 0.0]) + v * [0.05, 0.03, 0.035]
    np.save(tmp_path / 'right.npy', pts)
    np.save(tmp_path / 'left.npy', handedness.mirror_points(pts))
    return tmp_path / 'right.npy', tmp_path / 'left.npy'


def _generate(obj, out, *extra):
    return cli.main(['generate', '--object', str(obj), '--checkpoint', 'none', '--num', '2',
                     '--seed', '1', '--root-distance', '0.07', '--points', '512', '--out', str(out),
                     *extra])


def test_generate_left_writes_the_mirror_of_the_right_npz(tmp_path, capsys):
    right_obj, left_obj = _clouds(tmp_path)
    assert _generate(right_obj, tmp_path / 'r.npz', '--direction', '0.2', '0', '-1') == 0
    assert _generate(left_obj, tmp_path / 'l.npz', '--direction', '-0.2', '0', '-1',
                     '--hand-side', 'left') == 0
    assert 'left-hand grasps' in capsys.readouterr().out
    r, l_ = np.load(tmp_path / 'r.npz'), np.load(tmp_path / 'l.npz')
    assert (str(r['hand_side']), str(l_['hand_side'])) == ('right', 'left')
    np.testing.assert_allclose(l_['hand_vertices'], handedness.mirror_points(r['hand_vertices']),
                               atol=1e-6)
    np.testing.assert_array_equal(l_['hand_faces'], r['hand_faces'][:, [0, 2, 1]])
    np.testing.assert_allclose(l_['pose'], handedness.mirror_axis_angle(r['pose']), atol=1e-6)
    np.testing.assert_allclose(l_['keypoints_wrist'], r['keypoints_wrist'] * [1, -1, 1], atol=1e-6)
    left = handedness.convention_arrays(l_['keypoints'], l_['pose'], l_['root'], 'left')
    np.testing.assert_allclose(l_['wrist_pose_robot'], left['wrist_pose_robot'], atol=1e-6)
    assert np.linalg.det(l_['wrist_pose_robot'][:, :3, :3].astype(np.float64)) == \
        pytest.approx(np.ones(2), abs=1e-5)


def test_generate_refuses_a_left_hand_with_a_robot_hand(tmp_path, capsys):
    _, left_obj = _clouds(tmp_path)
    code = _generate(left_obj, tmp_path / 'x.npz', '--hand-side', 'left', '--robot-hand',
                     'allegro_right')
    err = capsys.readouterr().err
    assert code == 2 and "hand_side='left'" in err and "robot_hand='allegro_right'" in err
    assert not (tmp_path / 'x.npz').exists()


def test_generate_a_left_hand_with_the_left_allegro_hand(tmp_path, capsys):
    _, left_obj = _clouds(tmp_path)
    assert _generate(left_obj, tmp_path / 'l.npz', '--direction', '-0.2', '0', '-1',
                     '--hand-side', 'left', '--robot-hand', 'allegro_left') == 0
    out = np.load(tmp_path / 'l.npz')
    assert (str(out['hand_side']), str(out['robot_hand'])) == ('left', 'allegro_left')
    assert out['robot_joint_positions'].shape == (2, 16) and out['robot_fingertips'].shape == (2, 4, 3)
    code = _generate(left_obj, tmp_path / 'r.npz', '--robot-hand', 'allegro_left')
    err = capsys.readouterr().err
    assert code == 2 and "hand_side='right'" in err and 'a left robot hand' in err
    assert not (tmp_path / 'r.npz').exists()


def test_the_client_rebuilds_a_left_result_with_the_left_hand(tmp_path):
    from dcgrasp_ros import client, conversions as conv
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, GraspRequest, PipelineConfig
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    _, left_obj = _clouds(tmp_path)
    pipe = GraspPipeline(PipelineConfig(checkpoint='none', max_points=512,
                                        refinement=RefinementConfig(iterations=10)))
    pts = np.load(left_obj)
    res = pipe.generate(pts, None, GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.07,
                                                num_samples=2, seed=3, hand_side='left'))
    d = json.loads(conv.dumps(conv.result_to_dict(res, request_id='c', frame_id='f', stamp=None,
                                                  hand=pipe.hand)))
    arrays = client.result_to_npz_dict(d, pipe.hand)
    assert str(arrays['hand_side']) == 'left'
    np.testing.assert_allclose(arrays['hand_vertices'], res.hand_vertices, atol=2e-5)
    np.testing.assert_array_equal(arrays['hand_faces'], res.hand_faces)
    direct = handedness.convention_arrays(res.keypoints, res.pose, res.root, 'left')
    np.testing.assert_allclose(arrays['wrist_pose_robot'], direct['wrist_pose_robot'], atol=2e-5)
    assert not any(k.startswith('robot_') for k in arrays)          # no robot hand


def test_the_client_npz_carries_the_robot_block():
    from dcgrasp_ros.client import robot_line, robot_npz_dict
    s = np.sqrt(0.5)
    result = {'best_index': 1, 'robot': {'hand': 'allegro_right', 'joint_names': ['a', 'b'],
                                         'fingertip_names': ['tip']},
              'grasps': [{'robot': {'joint_positions': [0.1 * i, 0.2], 'fingertips': [[i, 0, 0]],
                                    'base_pose': {'position': [i, 2.0, 3.0],
                                                  'orientation': [0.0, 0.0, s, s]},
                                    'metrics': {'max_penetration_m': 0.002,
                                                'fingertips_in_contact': 1}}} for i in range(2)]}
    arrays = robot_npz_dict(result)
    assert arrays['robot_joint_names'].tolist() == ['a', 'b'] and str(arrays['robot_hand']) == 'allegro_right'
    assert arrays['robot_joint_positions'].shape == (2, 2) and arrays['robot_fingertips'].shape == (2, 1, 3)
    np.testing.assert_allclose(arrays['robot_base_pose'][1], [[0, -1, 0, 1], [1, 0, 0, 2],
                                                              [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-6)
    line = robot_line(result)
    assert 'allegro_right' in line and '2.0 mm' in line and 'a +0.10' in line
    assert robot_npz_dict({'grasps': [{}]}) == {} and robot_line({'grasps': []}) is None


def test_generate_with_a_robot_hand_writes_the_robot_arrays(tmp_path, capsys):
    right_obj, _ = _clouds(tmp_path)
    assert _generate(right_obj, tmp_path / 'robot.npz', '--direction', '0.2', '0', '-1',
                     '--robot-hand', 'allegro_right') == 0
    assert 'robot hand allegro_right' in capsys.readouterr().out
    d = np.load(tmp_path / 'robot.npz')
    n, j = d['robot_joint_positions'].shape
    assert (n, j) == (2, len(d['robot_joint_names'])) and str(d['robot_hand']) == 'allegro_right'
    assert d['robot_base_pose'].shape == (2, 4, 4) and d['robot_fingertips'].shape == (2, 4, 3)
    assert d['robot_hand_vertices'].shape[0] == 2 and d['robot_hand_faces'].shape[1] == 3
    assert str(d['hand_side']) == 'right' and d['robot_metric_max_penetration_m'].shape == (2,)
