"""The support plane (issue 13): detection, the table term, selection, outputs."""
import numpy as np
import pytest
import torch
import trimesh

from dcgrasp_ros.core.geometry.mesh import sample_surface
from dcgrasp_ros.core.geometry.plane import (
    detect_support_plane,
    forearm_axis,
    hand_forearm_clearance,
    normalise_plane,
)
from dcgrasp_ros.core.pipeline.config import GraspRequest
from dcgrasp_ros.core.pipeline.grasp_pipeline import (
    NPZ_KEYS,
    GraspPipeline,
    PipelineConfig,
    select_best,
    to_npz_dict,
)
from dcgrasp_ros.core.pipeline.scene import direction_warning, prepare_scene

Z_UP = np.array([0.0, 0.0, 1.0, 0.0])


def box_on_table(rng, table_points=300, size=(0.08, 0.06, 0.1)):
    """A box's full surface standing on z = 0, plus table points around it (1.5 mm noise)."""
    box = trimesh.creation.box(size)
    box.apply_translation([0.0, 0.0, size[2] / 2])
    pts, nrm = sample_surface(box, 2500, rng)
    xy = rng.uniform(-0.12, 0.12, size=(4 * table_points, 2))
    xy = xy[(np.abs(xy[:, 0]) > size[0] / 2 + 0.01) | (np.abs(xy[:, 1]) > size[1] / 2 + 0.01)]
    table = np.c_[xy[:table_points], rng.normal(0.0, 0.0015, table_points)]
    return pts, nrm, table


def test_normalise_plane():
    np.testing.assert_allclose(normalise_plane([0, 0, 2, 1]), [0, 0, 1, 0.5])
    for bad in ([0, 0, 0, 1], [1, 2, 3], [np.inf, 0, 1, 0], 'x'):
        with pytest.raises(ValueError, match='support_plane'):
            normalise_plane(bad)
    np.testing.assert_allclose(GraspRequest(support_plane=[0, 0, -3, 0.3]).support_plane,
                               [0, 0, -1, 0.1])
    assert GraspRequest(support_plane='auto').support_plane == 'auto'
    with pytest.raises(ValueError, match='GraspRequest.support_plane'):
        GraspRequest(support_plane='table')


@pytest.mark.parametrize('viewpoint', [None, (0.3, 0.0, 0.4)])
def test_auto_finds_the_table_under_a_box(viewpoint):
    rng = np.random.default_rng(0)
    pts, _, table = box_on_table(rng)
    cloud = np.r_[pts, table]
    fit = detect_support_plane(cloud, threshold_m=0.005, generator=np.random.default_rng(1),
                               viewpoint=viewpoint)
    assert fit is not None
    assert fit.plane[2] > 0.999 and abs(fit.plane[3]) < 0.002            # z = 0, normal up
    assert fit.inliers[len(pts):].mean() > 0.95                          # the table points
    assert not fit.inliers[:len(pts)][pts[:, 2] > 0.01].any()            # not the box above


def test_a_box_face_seen_face_on_is_not_a_table():
    rng = np.random.default_rng(2)
    xy = rng.uniform([-0.05, -0.04], [0.05, 0.04], size=(2000, 2))
    face = np.c_[xy, 0.5 + rng.normal(0.0, 0.0015, 2000)]                # one plane, nothing above
    for vp in (None, (0.0, 0.0, 0.0)):
        assert detect_support_plane(face, threshold_m=0.005, generator=np.random.default_rng(0),
                                    viewpoint=vp) is None


def test_a_complete_box_without_table_points_has_no_table():
    """Its bottom face has the rest of the box right above it: the footprint test."""
    pts, _, _ = box_on_table(np.random.default_rng(3))
    assert detect_support_plane(pts, threshold_m=0.005, generator=np.random.default_rng(0)) is None


def test_a_camera_below_the_plane_rejects_it():
    pts, _, table = box_on_table(np.random.default_rng(4))
    assert detect_support_plane(np.r_[pts, table], threshold_m=0.005,
                                generator=np.random.default_rng(1),
                                viewpoint=(0.3, 0.0, -0.4)) is None


def test_prepare_scene_drops_the_table_points():
    pts, nrm, table = box_on_table(np.random.default_rng(5))
    cloud = np.r_[pts, table]
    normals = np.r_[nrm, np.tile([0.0, 0.0, 1.0], (len(table), 1))]
    for plane, mode in ((Z_UP.tolist(), 'given'), ('auto', 'auto')):
        out, out_n, scene = prepare_scene(cloud, normals, GraspRequest(support_plane=plane),
                                          0.005, 0)
        assert scene.mode == mode and out.shape == out_n.shape
        assert (out[:, 2] > 0.005).all() and scene.dropped_points >= len(table)
        assert scene.warnings == ()
    _, _, scene = prepare_scene(pts, nrm, GraspRequest(support_plane='auto'), 0.005, 0)
    assert scene.plane is None and scene.warnings[0].startswith('support_plane_not_found')
    with pytest.raises(ValueError, match='object points'):
        prepare_scene(table, None, GraspRequest(support_plane=Z_UP.tolist()), 0.005, 0)


def test_clearance_of_hand_and_forearm():
    verts = torch.tensor([[[0.0, 0.0, 0.10], [0.0, 0.0, 0.05]]])           # lowest hand: 5 cm
    joints = torch.zeros(1, 16, 3)
    joints[0, 0] = torch.tensor([0.0, 0.0, 0.10])                          # wrist at 10 cm
    joints[0, 4] = torch.tensor([0.0, 0.6, 0.18])                          # axis up-forward
    axis = forearm_axis(joints)
    c = hand_forearm_clearance(verts, joints[:, 0], axis, Z_UP, 0.25, 0.035)
    elbow = 0.10 - 0.25 * float(axis[0, 2])
    assert float(c[0]) == pytest.approx(min(0.05, elbow - 0.035), abs=1e-6)


def test_direction_warning():
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]])                     # 5 cm tall
    assert direction_warning(np.array([0.0, 0.0, -1.0]), 0.08, pts, Z_UP, 0.25, 0.035, 0.005) is None
    assert direction_warning(np.array([1.0, 0.0, 0.0]), 0.08, pts, Z_UP, 0.25, 0.035, 0.005) is None
    up = direction_warning(np.array([0.0, 0.0, 1.0]), 0.08, pts, Z_UP, 0.25, 0.035, 0.005)
    assert up.startswith('direction_through_support_plane')
    assert direction_warning(np.array([0.0, 0.0, 1.0]), 0.08, pts, None, 0.25, 0.035, 0.005) is None


class _M:
    def __init__(self, pen):
        self.max_penetration_m, self.in_contact, self.profile_error_m = pen, True, 0.001


def test_select_best_prefers_grasps_above_the_table():
    metrics = [_M(0.0), _M(0.004)]
    assert select_best(metrics, 0.002) == 0
    assert select_best(metrics, 0.002, np.array([-0.02, 0.01]), -0.005) == 1
    assert select_best(metrics, 0.002, np.array([-0.02, -0.01]), -0.005) == 1   # least below
    assert select_best(metrics, 0.002, np.array([-0.004, 0.01]), -0.005) == 0   # within 5 mm


@pytest.fixture(scope='module')
def pipeline():
    return GraspPipeline(PipelineConfig(checkpoint='none'))


def test_the_pipeline_keeps_hand_and_forearm_above_a_given_table(pipeline):
    pts, nrm, table = box_on_table(np.random.default_rng(6))
    cloud = np.r_[pts, table]
    normals = np.r_[nrm, np.tile([0.0, 0.0, 1.0], (len(table), 1))]
    req = dict(direction=(1.0, 0.0, -0.3), root_distance=0.08, num_samples=4, seed=3)
    plain = pipeline.generate(pts, nrm, GraspRequest(**req))
    on_table = pipeline.generate(cloud, normals, GraspRequest(**req, support_plane=Z_UP.tolist()))
    d0, d1 = to_npz_dict(plain), to_npz_dict(on_table)
    assert set(NPZ_KEYS) <= set(d1) and set(NPZ_KEYS) <= set(d0)
    assert np.isnan(d0['viewpoint']).all() and np.isnan(d0['support_plane']).all()
    assert np.isnan(d0['table_clearance']).all() and str(d0['support_plane_mode']) == 'none'
    assert d0['warnings'].shape == (0,)
    np.testing.assert_allclose(d1['support_plane'], Z_UP, atol=1e-7)
    assert str(d1['support_plane_mode']) == 'given' and d1['table_clearance'].shape == (4,)
    # the clearance is measured in the caller's frame from the result's own hands
    v = torch.as_tensor(on_table.hand_vertices)
    j = torch.as_tensor(on_table.keypoints[:, :16])
    cfg = pipeline.config.refinement
    want = hand_forearm_clearance(v, j[:, 0], forearm_axis(j), Z_UP, cfg.forearm_length_m,
                                  cfg.forearm_radius_m).numpy()
    np.testing.assert_allclose(d1['table_clearance'], want, atol=1e-4)
    assert d1['table_clearance'][on_table.best_index] >= -0.005


def test_a_direction_from_below_the_table_is_reported(pipeline):
    pts, nrm, _ = box_on_table(np.random.default_rng(7))
    res = pipeline.generate(pts, nrm, GraspRequest(direction=(0.0, 0.0, 1.0), root_distance=0.08,
                                                   num_samples=2, seed=1,
                                                   support_plane=Z_UP.tolist()))
    codes = [w.split(':')[0] for w in res.warnings]
    assert 'direction_through_support_plane' in codes


def test_the_result_json_has_the_scene(pipeline):
    from dcgrasp_ros import conversions as conv
    pts, nrm, table = box_on_table(np.random.default_rng(8))
    res = pipeline.generate(np.r_[pts, table], None,
                            GraspRequest(direction=(0.0, 0.0, 1.0), root_distance=0.08,
                                         num_samples=2, seed=2, support_plane='auto',
                                         viewpoint=(0.3, 0.0, 0.4)))
    out = conv.result_to_dict(res, request_id='r', frame_id='cam', stamp=None)
    conv.validate_result(out)
    assert out['support_plane_mode'] == 'auto' and out['viewpoint'] == [0.3, 0.0, 0.4]
    assert out['support_plane'][2] > 0.999
    assert all(isinstance(g['table_clearance'], float) for g in out['grasps'])
    assert any(w.startswith('direction_through_support_plane') for w in out['warnings'])
    plain = conv.result_to_dict(pipeline.generate(pts, nrm, GraspRequest(num_samples=1, seed=0)),
                                request_id='p', frame_id='cam', stamp=None)
    conv.validate_result(plain)
    assert plain['viewpoint'] is None and plain['support_plane'] is None
    assert plain['support_plane_mode'] == 'none' and plain['warnings'] == []
    assert plain['grasps'][0]['table_clearance'] is None


def test_root_distance_warning_when_the_best_grasp_gave_up_the_requested_distance():
    from types import SimpleNamespace
    from dcgrasp_ros.core.pipeline.grasp_pipeline import ROOT_DISTANCE_WARNING_M, root_distance_warning
    def q(r, requested):             # the GraspQuality fields the warning reads
        return SimpleNamespace(root_distance_m=r, root_distance_error_m=abs(r - requested))
    assert root_distance_warning(q(0.08 + 0.5 * ROOT_DISTANCE_WARNING_M, 0.08), 0.08) is None
    assert root_distance_warning(q(float('nan'), 0.08), 0.08) is None
    far = root_distance_warning(q(0.145, 0.061), 0.061)
    assert far.startswith('root_distance_not_kept:') and '0.145' in far and '0.061' in far
    assert root_distance_warning(q(0.03, 0.061), 0.061).startswith('root_distance_not_kept')


def test_a_flat_object_grasped_from_above_reports_the_lost_root_distance(pipeline):
    """A 6 mm slab lying on the table, a top-down request 3 cm above it: the fingers cannot
    reach that close without going through the table, and the result says so."""
    rng = np.random.default_rng(9)
    pts = np.c_[rng.uniform(-0.07, 0.07, 1500), rng.uniform(-0.035, 0.035, 1500), rng.uniform(0, 0.006, 1500)]
    pts[:, 2] = np.where(rng.random(1500) < 0.5, 0.006, pts[:, 2])
    res = pipeline.generate(pts, None, GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.03,
                                                    num_samples=2, seed=1, support_plane=Z_UP.tolist(),
                                                    viewpoint=(0.0, 0.0, 0.5)))
    r = res.metrics[res.best_index].root_distance_m
    assert abs(r - 0.03) > 0.02                      # today the hand is lifted to ~15 cm (a limit)
    assert [w.split(':')[0] for w in res.warnings] == ['root_distance_not_kept']
