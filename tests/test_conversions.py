"""Pure conversions (no rclpy.init): PointCloud2 <-> numpy, result -> messages/JSON, requests."""
import array
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('sensor_msgs')
jsonschema = pytest.importorskip('jsonschema')

from sensor_msgs.msg import PointCloud2, PointField  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from dcgrasp_ros import conversions as conv  # noqa: E402


def _rng():
    return np.random.default_rng(1234)


# ------------------------------------------------------------------ PointCloud2 -> arrays

@pytest.mark.parametrize('dtype', [np.float32, np.float64])
def test_round_trip_with_and_without_normals(dtype):
    pts = _rng().normal(size=(50, 3))
    nrm = _rng().normal(size=(50, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    msg = conv.arrays_to_pointcloud2(pts, nrm, frame_id='cam', stamp=12.5, dtype=dtype)
    assert msg.header.frame_id == 'cam' and msg.header.stamp.sec == 12
    assert msg.header.stamp.nanosec == 500_000_000
    p, n = conv.pointcloud2_to_arrays(msg)
    tol = 1e-6 if dtype is np.float32 else 1e-12
    assert p.dtype == np.float64 and p.shape == (50, 3)
    np.testing.assert_allclose(p, pts, atol=tol)
    np.testing.assert_allclose(n, nrm, atol=tol)
    p2, n2 = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(pts, dtype=dtype))
    np.testing.assert_allclose(p2, pts, atol=tol)
    assert n2 is None


def _custom_cloud(points, normals, *, big_endian, height, width, row_pad, xyz_type='f8'):
    """A cloud with fields out of order, extra fields, padding and row padding."""
    order = '>' if big_endian else '<'
    layout = [('intensity', 'f4', 0), ('z', xyz_type, 4), ('ring', 'u2', 14), ('x', xyz_type, 16),
              ('y', xyz_type, 28), ('normal_z', 'f4', 40), ('normal_x', 'f4', 44),
              ('normal_y', 'f4', 48)]
    point_step = 60  # 8 trailing padding bytes
    dt = np.dtype({'names': [n for n, _, _ in layout],
                   'formats': [order + t for _, t, _ in layout],
                   'offsets': [o for _, _, o in layout], 'itemsize': point_step})
    rec = np.zeros(height * width, dtype=dt)
    rec['x'], rec['y'], rec['z'] = points.T
    rec['normal_x'], rec['normal_y'], rec['normal_z'] = normals.T
    rec['intensity'] = 7.0
    row_step = width * point_step + row_pad
    buf = bytearray(row_step * height)
    raw = rec.tobytes()
    for r in range(height):
        buf[r * row_step:r * row_step + width * point_step] = \
            raw[r * width * point_step:(r + 1) * width * point_step]
    codes = {'f4': PointField.FLOAT32, 'f8': PointField.FLOAT64, 'u2': PointField.UINT16}
    msg = PointCloud2()
    msg.height, msg.width = height, width
    msg.fields = [PointField(name=n, offset=o, datatype=codes[t], count=1) for n, t, o in layout]
    msg.is_bigendian = big_endian
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = array.array('B', bytes(buf))
    return msg


@pytest.mark.parametrize('big_endian', [False, True])
def test_organised_padded_big_endian_cloud_with_nans(big_endian):
    h, w = 3, 5
    pts = _rng().uniform(-1, 1, size=(h * w, 3))
    nrm = np.tile([0.0, 0.0, 2.0], (h * w, 1))  # non-unit: normalised on the way out
    pts[[2, 7]] = np.nan
    pts[11, 1] = np.inf
    msg = _custom_cloud(pts, nrm, big_endian=big_endian, height=h, width=w, row_pad=13)
    p, n = conv.pointcloud2_to_arrays(msg)
    keep = np.isfinite(pts).all(axis=1)
    assert p.shape == (keep.sum(), 3)
    np.testing.assert_array_equal(p, pts[keep])
    np.testing.assert_allclose(n, np.tile([0, 0, 1.0], (keep.sum(), 1)))


def test_float32_xyz_in_custom_layout_and_list_data():
    pts = _rng().uniform(-1, 1, size=(6, 3)).astype(np.float32).astype(np.float64)
    msg = _custom_cloud(pts, np.ones((6, 3)), big_endian=False, height=1, width=6, row_pad=0,
                        xyz_type='f4')
    # a plain list of ints as data (as a hand-built message may carry)
    p, _ = conv.pointcloud2_to_arrays(SimpleNamespace(**{
        k: getattr(msg, k) for k in ('header', 'height', 'width', 'fields', 'is_bigendian',
                                     'point_step', 'row_step')}, data=list(bytes(msg.data))))
    np.testing.assert_array_equal(p, pts)


def test_partial_bad_normals_are_ignored():
    pts = _rng().normal(size=(10, 3))
    nrm = np.tile([1.0, 0, 0], (10, 1))
    nrm[3] = np.nan
    _, n = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(pts, nrm))
    assert n is None
    nrm[3] = 0.0
    _, n = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(pts, nrm))
    assert n is None


def test_empty_and_all_nan_clouds():
    p, n = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(np.zeros((0, 3))))
    assert p.shape == (0, 3) and n is None
    p, n = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(np.full((5, 3), np.nan)))
    assert p.shape == (0, 3)


def test_missing_xyz_wrong_type_truncated_and_bad_steps_raise():
    msg = conv.arrays_to_pointcloud2(_rng().normal(size=(8, 3)))
    no_z = conv.arrays_to_pointcloud2(_rng().normal(size=(8, 3)))
    no_z.fields = [f for f in no_z.fields if f.name != 'z']
    with pytest.raises(ValueError, match='missing z'):
        conv.pointcloud2_to_arrays(no_z)
    ints = conv.arrays_to_pointcloud2(_rng().normal(size=(8, 3)))
    ints.fields[0].datatype = PointField.INT32
    with pytest.raises(ValueError, match="field 'x'.*FLOAT32"):
        conv.pointcloud2_to_arrays(ints)
    short = conv.arrays_to_pointcloud2(_rng().normal(size=(8, 3)))
    short.data = short.data[:-5]
    with pytest.raises(ValueError, match='truncated'):
        conv.pointcloud2_to_arrays(short)
    msg.point_step = 8
    with pytest.raises(ValueError, match='point_step'):
        conv.pointcloud2_to_arrays(msg)
    organised = conv.arrays_to_pointcloud2(_rng().normal(size=(8, 3)))
    organised.height, organised.width, organised.row_step = 2, 4, 10
    with pytest.raises(ValueError, match='row_step'):
        conv.pointcloud2_to_arrays(organised)


def test_huge_cloud_converts_without_loss():
    pts = _rng().normal(size=(400_000, 3))
    pts[::9] = np.nan  # dropped rows
    msg = conv.arrays_to_pointcloud2(pts)
    p, n = conv.pointcloud2_to_arrays(msg)
    keep = np.isfinite(pts).all(axis=1)
    assert p.shape == (int(keep.sum()), 3) and n is None
    np.testing.assert_array_equal(p, pts[keep].astype(np.float32).astype(np.float64))


def test_request_schema_is_generated_from_the_grasp_request_settings():
    from dcgrasp_ros.core.pipeline.config import MAX_ABS_BETA, MAX_SAMPLES, ROOT_DISTANCE_RANGE
    from dcgrasp_ros.requests import request_schema
    committed = conv.load_schema(conv.REQUEST_SCHEMA)
    assert committed == request_schema(), 'regenerate with `dcgrasp config --write`'
    props = committed['properties']
    assert props['num_samples']['maximum'] == MAX_SAMPLES
    assert props['root_distance']['maximum'] == ROOT_DISTANCE_RANGE[1]
    assert props['shape']['items']['maximum'] == MAX_ABS_BETA


@pytest.mark.parametrize('text, field', [
    ('{"request_id": "a", "num_samples": 65}', 'num_samples'),
    ('{"request_id": "a", "root_distance": 0.31}', 'root_distance'),
    ('{"request_id": "a", "shape": [0,0,0,0,0,0,0,0,0,5.01]}', 'shape'),
])
def test_parse_request_ranges_are_the_core_ranges(text, field):
    """The schema and GraspRequest refuse the same values (both come from one declaration)."""
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    obj = json.loads(text)
    with pytest.raises(ValueError, match=field):
        GraspRequest(**{k: v for k, v in obj.items() if k != 'request_id'})
    with pytest.raises(conv.RequestError, match=field):
        conv.parse_request(text)


# ------------------------------------------------------------------ results

NUM_S, NUM_F = 12, 8


def _fake_result(n=3):
    """A GraspResult-shaped record with known numbers (data only; the node tests use the
    real pipeline)."""
    rng = _rng()
    pose = np.zeros((n, 16, 3))
    pose[:, 0] = [[0.0, 0.0, math.pi / 2], [math.pi, 0.0, 0.0], [0.0, 0.0, 0.0]][:n]
    return SimpleNamespace(
        hand_vertices=rng.normal(size=(n, NUM_S, 3)),
        init_hand_vertices=rng.normal(size=(n, NUM_S, 3)),
        hand_faces=rng.integers(0, NUM_S, size=(NUM_F, 3)),
        root=rng.normal(size=(n, 3)), direction=np.tile([0.0, 0.0, 1.0], (n, 1)),
        translation=rng.normal(size=(n, 3)), pose=pose, shape=np.zeros((n, 10)),
        joint_positions=rng.normal(size=(n, 48)), keypoints=rng.normal(size=(n, 21, 3)),
        distance_profile=rng.uniform(size=(n, 5)), requested_direction=np.array([0, 0, 1.0]),
        requested_root_distance=0.05, sampled_controls={'shape': np.zeros((n, 10))},
        metrics=[{'max_penetration_m': 0.001 * i, 'contact': True, 'weird': float('nan')}
                 for i in range(n)],
        best_index=1, timings={'preprocess_s': 0.01, 'sampling_s': 0.1, 'refinement_s': 0.2,
                               'total_s': 0.31})


HAND = SimpleNamespace(joint_names=tuple(f'j{i}' for i in range(16)), hand_id='test-hand')


def test_joint_state_marker_markers_and_pose():
    res = _fake_result()
    js = conv.result_to_joint_state(res, 'obj', {'sec': 3, 'nanosec': 4}, HAND)
    assert js.header.frame_id == 'obj' and js.header.stamp.sec == 3
    assert js.name[:4] == ['j0_x', 'j0_y', 'j0_z', 'j1_x'] and len(js.name) == 48
    np.testing.assert_allclose(js.position, res.joint_positions[1])

    mk = conv.result_to_marker(res, 'obj', None, HAND)
    assert mk.type == Marker.TRIANGLE_LIST and mk.action == Marker.ADD
    assert len(mk.points) == NUM_F * 3 and mk.scale.x == 1.0 and mk.pose.orientation.w == 1.0
    tri = np.array([[p.x, p.y, p.z] for p in mk.points])
    np.testing.assert_allclose(tri, res.hand_vertices[1][res.hand_faces.reshape(-1)])

    arr = conv.result_to_marker_array(res, 'obj', None, HAND)
    assert arr.markers[0].action == Marker.DELETEALL
    ids = [m.id for m in arr.markers[1:]]
    assert ids == [0, 1, 2] and all(m.type == Marker.TRIANGLE_LIST for m in arr.markers[1:])
    assert all(m.header.frame_id == 'obj' for m in arr.markers)

    best, arr2 = conv.result_to_markers(res, 'obj', None, HAND)
    assert best.points is arr2.markers[2].points and best.ns != arr2.markers[2].ns
    assert len(arr2.markers) == 4

    ps = conv.result_to_wrist_pose(res, 'obj', None)
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               res.root[1])
    q = ps.pose.orientation  # rotation by pi about x
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [1, 0, 0, 0], atol=1e-12)


def test_axis_angle_to_quaternion_matches_rotation_matrix():
    torch = pytest.importorskip('torch')
    from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix
    for aa in ([0, 0, 0], [1e-9, 0, 0], [0.3, -0.2, 0.9], [math.pi, 0, 0], [0, 2.5, 1.0]):
        x, y, z, w = conv.axis_angle_to_quaternion(aa)
        assert abs(x * x + y * y + z * z + w * w - 1) < 1e-12
        R_q = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        R = axis_angle_to_matrix(torch.tensor(aa, dtype=torch.float64)).numpy()
        np.testing.assert_allclose(R_q, R, atol=1e-9)


def test_result_json_matches_schema_and_is_strict_json():
    res = _fake_result()
    d = conv.result_to_dict(res, request_id='r', frame_id='obj', stamp=None, hand=HAND,
                            request={'direction': np.array([0, 0, 1.0]), 'root_distance': None,
                                     'shape': None, 'num_samples': 3, 'seed': 4},
                            num_cloud_points=100, extra_timings={'node_total_s': 0.5})
    conv.validate_result(d)
    assert d['status'] == 'ok' and d['best_index'] == 1 and len(d['grasps']) == 3
    g = d['grasps'][1]
    assert len(g['pose']) == 16 and len(g['keypoints']) == 21 and len(g['joint_positions']) == 48
    assert g['metrics']['weird'] is None and g['metrics']['contact'] is True
    assert d['joint_names'] == list(HAND.joint_names) and d['hand_id'] == 'test-hand'
    assert d['timings']['node_total_s'] == 0.5 and d['timings']['total_s'] == 0.31
    text = conv.dumps(d)
    assert 'NaN' not in text
    assert json.loads(text)['grasps'][0]['distance_profile'] == \
        pytest.approx(res.distance_profile[0].tolist(), abs=1e-6)
    err = conv.error_result_dict('x', 'broken', 'busy', frame_id='f', stamp={'sec': 1, 'nanosec': 2})
    conv.validate_result(err)
    with pytest.raises(jsonschema.ValidationError):
        conv.validate_result({**err, 'status': 'maybe'})


def test_schemas_are_valid_draft_2020_12_and_request_refuses_unknown_fields():
    for name in ('grasp_request.schema.json', 'grasp_result.schema.json'):
        schema = conv.load_schema(name)
        assert schema['$schema'].endswith('2020-12/schema')
        jsonschema.Draft202012Validator.check_schema(schema)
    assert conv.load_schema('grasp_request.schema.json')['additionalProperties'] is False


# ------------------------------------------------------------------ requests

def test_parse_request_good_and_defaults():
    r = conv.parse_request('{"request_id": "a", "direction": [0, 0, 2], "root_distance": 0.05,'
                           ' "shape": [0,0,0,0,0,0,0,0,0,1.5], "num_samples": 4, "seed": 7}')
    np.testing.assert_allclose(r['direction'], [0, 0, 1])
    assert r['root_distance'] == 0.05 and r['num_samples'] == 4 and r['seed'] == 7
    assert r['shape'][-1] == 1.5
    r = conv.parse_request('{"request_id": "b"}', default_num_samples=3)
    assert r['direction'] is None and r['shape'] is None and r['num_samples'] == 3


@pytest.mark.parametrize('text, rid, code, field', [
    ('{not json', '', 'invalid_json', 'JSON'),
    ('{"request_id": "q7", "direction": [0, 0,', 'q7', 'invalid_json', 'JSON'),
    ('[1, 2]', '', 'invalid_request', 'object'),
    ('{"direction": [0, 0, 1]}', '', 'invalid_request', 'request_id'),
    ('{"request_id": 5}', '', 'invalid_request', 'request_id'),
    ('{"request_id": "u", "colour": "red"}', 'u', 'invalid_request', 'colour'),
    ('{"request_id": "d", "direction": [0, 0, 0]}', 'd', 'invalid_request', 'direction'),
    ('{"request_id": "d", "direction": [NaN, 0, 1]}', 'd', 'invalid_request', 'direction'),
    ('{"request_id": "d", "direction": [1, 0]}', 'd', 'invalid_request', 'direction'),
    ('{"request_id": "d", "direction": ["x", 0, 1]}', 'd', 'invalid_request', 'direction'),
    ('{"request_id": "r", "root_distance": -0.01}', 'r', 'invalid_request', 'root_distance'),
    ('{"request_id": "r", "root_distance": 3.0}', 'r', 'invalid_request', 'root_distance'),
    ('{"request_id": "r", "root_distance": NaN}', 'r', 'invalid_request', 'root_distance'),
    ('{"request_id": "s", "shape": [0, 0, 0]}', 's', 'invalid_request', 'shape'),
    ('{"request_id": "s", "shape": [0,0,0,0,0,0,0,0,0,5.5]}', 's', 'invalid_request', 'shape'),
    ('{"request_id": "n", "num_samples": 0}', 'n', 'invalid_request', 'num_samples'),
    ('{"request_id": "n", "num_samples": 65}', 'n', 'invalid_request', 'num_samples'),
    ('{"request_id": "n", "num_samples": 2.5}', 'n', 'invalid_request', 'num_samples'),
    ('{"request_id": "e", "seed": -1}', 'e', 'invalid_request', 'seed'),
])
def test_parse_request_refusals_name_the_field(text, rid, code, field):
    with pytest.raises(conv.RequestError) as info:
        conv.parse_request(text)
    assert info.value.request_id == rid and info.value.code == code
    assert field in str(info.value)


# ------------------------------------------------------------------ issue 12: refused layouts

def _layout_error(mutate) -> str:
    msg = conv.arrays_to_pointcloud2(_rng().normal(size=(40, 3)) * 0.05)
    mutate(msg)
    with pytest.raises(ValueError) as err:
        conv.pointcloud2_to_arrays(msg)
    return str(err.value)


def _dup_x(m):
    m.fields = list(m.fields) + [PointField(name='x', offset=0, datatype=PointField.FLOAT32, count=1)]


def _set(attr, index, value):
    def mutate(m):
        setattr(m.fields[index], attr, value)
    return mutate


@pytest.mark.parametrize('mutate, words', [
    (_dup_x, ["'x'", 'appears 2 times']),
    (_set('count', 1, 0), ["'y'", 'count 0', 'accepted: 1']),
    (_set('offset', 2, 10), ["'z'", 'point_step']),
    (_set('datatype', 0, 42), ["'x'", '42', 'FLOAT32']),
    (_set('offset', 1, 2), ["'x'", "'y'", 'overlap']),
    (lambda m: setattr(m, 'row_step', 5), ['row_step', 'width * point_step']),
    (lambda m: setattr(m, 'data', m.data + m.data[:12]), ['height * row_step']),
    (lambda m: setattr(m, 'data', m.data[:-1]), ['truncated']),
])
def test_bad_layouts_are_refused_naming_the_field(mutate, words):
    text = _layout_error(mutate)
    for word in words:
        assert word in text, (word, text)


def test_big_endian_is_byte_swapped_and_a_wrong_flag_is_caught_by_the_cloud_check():
    from dcgrasp_ros.core.geometry import clean_cloud
    pts = _rng().normal(size=(64, 3)) * 0.05
    msg = conv.arrays_to_pointcloud2(pts, dtype=np.float64)
    big = conv.arrays_to_pointcloud2(pts, dtype=np.float64)
    big.is_bigendian = True
    big.data = np.frombuffer(bytes(msg.data), dtype='<f8').astype('>f8').tobytes()
    np.testing.assert_array_equal(conv.pointcloud2_to_arrays(big)[0], pts)
    wrong = conv.arrays_to_pointcloud2(pts, dtype=np.float32)
    wrong.is_bigendian = True                 # little-endian bytes read as big-endian
    got, _ = conv.pointcloud2_to_arrays(wrong)
    with pytest.raises(ValueError, match='beyond|at least|collinear|equal'):
        clean_cloud(got)


@pytest.mark.parametrize('case', ['1e300', 'ten_at_1e30', 'all_1e30'])
def test_huge_coordinates_are_refused_as_a_bad_cloud(case):
    from dcgrasp_ros.core.geometry import clean_cloud
    pts = _rng().normal(size=(256, 3)) * 0.05
    if case == '1e300':
        pts = pts * 1e300 / 0.05
    elif case == 'ten_at_1e30':
        pts[:10] = 1e30
    else:
        pts[:] = 1e30 * np.sign(pts)
    got, _ = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(pts, dtype=np.float64))
    with pytest.raises(ValueError, match=r'beyond \+-1000 m') as err:
        clean_cloud(got)
    assert ('10 of 256' if case == 'ten_at_1e30' else '256 of 256') in str(err.value)


@pytest.mark.parametrize('width_m, ok', [(10.0, False), (0.002, False), (0.2, True)])
def test_object_size_is_hand_scale(width_m, ok):
    from dcgrasp_ros.core.geometry import check_object_extent
    pts = _rng().uniform(-0.5, 0.5, size=(200, 3)) * width_m
    if ok:
        assert check_object_extent(pts) == pytest.approx(np.ptp(pts, axis=0).max())
        return
    with pytest.raises(ValueError, match=r'object size.*accepted: largest extent in \[0.01, 0.5\] m'):
        check_object_extent(pts)


def test_huge_float64_normals_are_normalised_without_overflow():
    pts = _rng().normal(size=(40, 3)) * 0.05
    nrm = np.tile([1e300, 1e300, 0.0], (40, 1))
    _, n = conv.pointcloud2_to_arrays(conv.arrays_to_pointcloud2(pts, nrm, dtype=np.float64))
    np.testing.assert_allclose(n, np.tile([2 ** -0.5, 2 ** -0.5, 0.0], (40, 1)))


# ------------------------------------------------------------------ left hands, robot hands

def _robot(n=3, best_rot=True):
    """Hand-made RobotGrasps with known numbers: J = 4 joints, a 5-vertex mesh, 2 fingertips;
    grasp 1's base rotated by +90 deg about z."""
    from dcgrasp_ros.core.robot.grasps import RobotGrasps
    rng = _rng()
    base = np.tile(np.eye(4), (n, 1, 1))
    base[1, :3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    base[:, :3, 3] = rng.normal(size=(n, 3))
    return RobotGrasps(
        hand='allegro_right', joint_names=('joint_0.0', 'joint_1.0', 'joint_2.0', 'joint_3.0'),
        joint_positions=rng.uniform(-0.3, 1.2, size=(n, 4)), base_pose=base,
        vertices=rng.normal(size=(n, 5, 3)), faces=np.array([[0, 1, 2], [2, 3, 4]]),
        fingertip_names=('link_3.0_tip', 'link_15.0_tip'), fingertips=rng.normal(size=(n, 2, 3)),
        metrics=[{'max_penetration_m': 0.001 * i, 'fingertips_in_contact': i, 'refined': True}
                 for i in range(n)], timings={'retarget_s': 0.02, 'refine_s': 0.1})


def test_robot_block_in_the_json_and_the_robot_messages():
    res = _fake_result()
    res.robot = _robot()
    d = conv.result_to_dict(res, request_id='r', frame_id='obj', stamp=None, hand=HAND)
    conv.validate_result(d)
    assert d['robot'] == {'hand': 'allegro_right', 'joint_names': list(res.robot.joint_names),
                          'fingertip_names': ['link_3.0_tip', 'link_15.0_tip'],
                          'mesh_kind': 'collision', 'timings': {'retarget_s': 0.02, 'refine_s': 0.1}}
    g = d['grasps'][1]['robot']
    assert set(g) == {'joint_positions', 'base_pose', 'fingertips', 'metrics'}   # no mesh
    np.testing.assert_allclose(g['joint_positions'], res.robot.joint_positions[1], atol=1e-6)
    np.testing.assert_allclose(g['base_pose']['position'], res.robot.base_pose[1, :3, 3], atol=1e-6)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(g['base_pose']['orientation'], [0, 0, s, s], atol=1e-6)
    np.testing.assert_allclose(g['fingertips'], res.robot.fingertips[1], atol=1e-6)
    assert g['metrics'] == {'max_penetration_m': 0.001, 'fingertips_in_contact': 1, 'refined': True}
    assert 'vertices' not in conv.dumps(d)

    js = conv.result_to_robot_joint_state(res, 'obj', {'sec': 2, 'nanosec': 0})
    assert js.name == list(res.robot.joint_names) and js.header.frame_id == 'obj'
    np.testing.assert_allclose(js.position, res.robot.joint_positions[1])       # best_index 1
    mk = conv.result_to_robot_marker(res, 'obj', None)
    assert mk.type == Marker.TRIANGLE_LIST and mk.ns == 'dcgrasp_robot'
    tri = np.array([[p.x, p.y, p.z] for p in mk.points])
    np.testing.assert_allclose(tri, res.robot.vertices[1][[0, 1, 2, 2, 3, 4]])
    ps = conv.result_to_robot_base_pose(res, 'obj', None, index=1)
    q = ps.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, s, s], atol=1e-12)
    np.testing.assert_allclose([ps.pose.position.x, ps.pose.position.y, ps.pose.position.z],
                               res.robot.base_pose[1, :3, 3])


def test_without_a_robot_hand_the_json_says_null_and_robot_messages_are_refused():
    res = _fake_result()
    d = conv.result_to_dict(res, request_id='r', frame_id='obj', stamp=None, hand=HAND)
    conv.validate_result(d)
    assert d['robot'] is None and all('robot' not in g for g in d['grasps'])
    assert d['hand_side'] == 'right'
    for make in (conv.result_to_robot_joint_state, conv.result_to_robot_marker,
                 conv.result_to_robot_base_pose):
        with pytest.raises(ValueError, match='result.robot'):
            make(res, 'obj', None)


def test_a_left_result_carries_the_left_conventions():
    from dcgrasp_ros.core.pipeline.handedness import convention_arrays
    res = _fake_result()
    res.hand_side = 'left'
    d = conv.result_to_dict(res, request_id='r', frame_id='obj', stamp=None, hand=HAND,
                            request=SimpleNamespace(direction=None, root_distance=None, shape=None,
                                                    num_samples=3, seed=None, hand_side='left'))
    conv.validate_result(d)
    assert d['hand_side'] == 'left' and d['requested']['hand_side'] == 'left'
    left = convention_arrays(res.keypoints, res.pose, res.root, 'left')
    right = convention_arrays(res.keypoints, res.pose, res.root, 'right')
    for i, g in enumerate(d['grasps']):
        np.testing.assert_allclose(g['keypoints_wrist'], left['keypoints_wrist'][i], atol=1e-6)
        R = left['wrist_pose_robot'][i, :3, :3].astype(np.float64)
        x, y, z, w = g['wrist_pose_robot']['orientation']
        R_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R_q, R, atol=1e-5)
        assert not np.allclose(left['wrist_pose_robot'][i], right['wrist_pose_robot'][i], atol=1e-3)


def _action_result(res):
    """The extra GraspResult attributes result_message reads, on a _fake_result."""
    from dataclasses import fields

    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspQuality
    row = {f.name: 0.0 for f in fields(GraspQuality)}
    res.metrics = [GraspQuality(**{**row, 'failed': False, 'converged': True, 'in_contact': True})
                   for _ in res.metrics]
    res.generator, res.seed, res.hand_length_m = 'placement', 7, np.array([0.18, 0.19, 0.2])
    res.sampled_controls = {'shape': np.zeros(10)}
    return res


def test_the_action_result_carries_hand_side_conventions_and_robot_fields(monkeypatch):
    act = pytest.importorskip('dcgrasp_ros.action_conversions')
    import importlib
    for module in ('dcgrasp_interfaces.msg._grasp', 'dcgrasp_interfaces.action._generate_grasps'):
        # as with ROS_PYTHON_CHECK_FIELDS=1: every field's type and size is checked when set
        monkeypatch.setattr(importlib.import_module(module), 'ros_python_check_fields', '1')
    res = _action_result(_fake_result())
    res.robot, res.hand_side = _robot(), 'right'
    msg = act.result_message(res, act.header('obj'), HAND, 100)
    assert (msg.hand_side, msg.robot_hand) == ('right', 'allegro_right')
    assert list(msg.robot_fingertip_names) == ['link_3.0_tip', 'link_15.0_tip']
    g = msg.grasps[1]
    assert list(g.robot_joint_names) == list(res.robot.joint_names)
    np.testing.assert_allclose(g.robot_joint_positions, res.robot.joint_positions[1])
    s = math.sqrt(0.5)
    o = g.robot_base_pose.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], [0, 0, s, s], atol=1e-12)
    assert len(g.robot_fingertips) == 2 and g.robot_fingertips[0].x == res.robot.fingertips[1, 0, 0]
    assert dict(zip(g.robot_metric_names, g.robot_metric_values)) == {
        'max_penetration_m': 0.001, 'fingertips_in_contact': 1.0, 'refined': 1.0}
    assert g.hand_length_m == pytest.approx(0.19)
    p = g.wrist_pose_robot.position
    np.testing.assert_allclose([p.x, p.y, p.z], res.root[1], atol=1e-6)

    res.robot = None
    plain = act.result_message(res, act.header('obj'), HAND, 100)
    assert plain.robot_hand == '' and list(plain.grasps[0].robot_joint_names) == []


def test_a_left_goal_becomes_a_left_request():
    act = pytest.importorskip('dcgrasp_ros.action_conversions')
    from dcgrasp_interfaces.action import GenerateGrasps
    assert act.goal_to_request(GenerateGrasps.Goal(hand_side='left'), 4).hand_side == 'left'
    assert act.goal_to_request(GenerateGrasps.Goal(), 4).hand_side == 'right'
    with pytest.raises(conv.RequestError, match="field 'hand_side'"):
        act.goal_to_request(GenerateGrasps.Goal(hand_side='up'), 4)
