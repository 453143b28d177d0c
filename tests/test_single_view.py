"""The single-view protocol (core.evaluation.single_view): scenes, a tiny run, full-mesh scoring."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.diffusion.checkpoint import SHIPPED_CHECKPOINT, resolve_checkpoint
from dcgrasp_ros.core.geometry.camera import plane_in_camera
from dcgrasp_ros.core.evaluation.markdown import single_view_markdown
from dcgrasp_ros.core.evaluation.pipelines import PipelineSet
from dcgrasp_ros.core.evaluation.single_view import (FULL_SURFACE, TABLE_WORLD, Condition, FrameEvaluator,
                                                     FramedResult, SingleViewConfig, SingleViewRun, ViewSpec,
                                                     apply, make_scene, resting_pose, table_clearance_m,
                                                     view_input, world_directions)


def _tiny(**kw) -> SingleViewConfig:
    base = SingleViewConfig(preset='test', objects=('can',), directions=('far side',),
                            conditions=(Condition('single view', (ViewSpec(40.0),)),),
                            samples_per_request=2, refinement_iterations=5, rows=('Init', 'GE-opt'))
    return replace(base, **kw)


def test_objects_rest_on_the_table_and_slabs_stand_for_face_on():
    cfg = _tiny()
    scene = make_scene(cfg, 'smartphone')
    mesh = scene.cloud.mesh
    T, az = resting_pose(mesh, stand=False)
    assert az is None and apply(T, mesh.vertices)[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    T, az = resting_pose(mesh, stand=True)
    standing = apply(T, mesh.vertices)
    assert az is not None and standing[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert np.ptp(standing[:, 2]) == pytest.approx(mesh.extents[1], rel=1e-6)      # 7.2 cm tall
    vi = view_input(cfg, scene, ViewSpec(0.0, noise_m=0.0))
    # face-on: the camera looks at the large flat face (z = +4 mm in the object frame)
    obj = apply(vi.to_object, vi.points)
    assert vi.points.shape[0] > 1000 and (obj[:, 2] > 0).all()
    assert (np.abs(obj[:, 2] - 0.004) < 5e-4).mean() > 0.9


def test_directions_camera_and_far_side():
    d = world_directions(0.0, 30.0)                       # camera on the +x side
    assert d['camera side'][0] < 0 and d['far side'][0] > 0
    for v in d.values():
        assert np.linalg.norm(v) == pytest.approx(1.0) and v[2] < 0


def test_a_grasp_through_the_hidden_back_side_counts_as_penetrating():
    """The hand pushed into the back of the can (never seen by the camera) is scored
    against the full mesh, in the object frame, whatever frame the result is in."""
    from dcgrasp_ros.core.hand.model import hand_direction, load_hand_model
    cfg = _tiny()
    scene = make_scene(cfg, 'can')
    vi = view_input(cfg, scene, ViewSpec(40.0))
    eye_obj = apply(vi.to_object, np.zeros(3))
    back = -eye_obj[:2] / np.linalg.norm(eye_obj[:2])     # the horizontal direction away from the camera
    visible = apply(vi.to_object, vi.points)
    wall = np.abs(visible[:, 2]) < 0.04                    # the side wall, below the visible lid
    assert (visible[wall, :2] @ back).max() < 0.0          # the camera saw nothing of its back half
    hand = load_hand_model(None)
    with torch.no_grad():
        out = hand(torch.zeros(1, 3, dtype=hand.dtype), torch.zeros(1, 16, 3, dtype=hand.dtype),
                   torch.zeros(1, 10, dtype=hand.dtype))
    v = out.vertices[0].numpy().astype(np.float64)
    shift = np.array([*(back * 0.02), 0.0]) - v.mean(0)    # centroid 1.3 cm inside the back wall
    v_obj = v + shift
    to_cam = np.linalg.inv(vi.to_object)

    class Result:                                          # the pipeline's result, camera frame
        hand_vertices = apply(to_cam, v_obj)[None]
        root = apply(to_cam, out.joints[0, 0].numpy() + shift)[None]
        direction = (hand_direction(out.vertices, hand).numpy() @ to_cam[:3, :3].T)
        hand_faces = hand.faces.numpy()
        pose = np.zeros((1, 16, 3))

    ev = FrameEvaluator(cfg.bench_config(), hand=hand)
    mets, _ = ev.evaluate(FramedResult(Result(), vi.to_object), scene.cloud, scene.controls['far side'], 'final', 0)
    assert mets[0]['pen_pct'] == 100.0 and mets[0]['max_pen_mm'] > 10.0
    # and the same hand well outside the object does not
    class Outside(Result):
        hand_vertices = apply(to_cam, v_obj + np.array([*(back * 0.2), 0.0]))[None]
    mets, _ = ev.evaluate(FramedResult(Outside(), vi.to_object), scene.cloud, scene.controls['far side'], 'final', 0)
    assert mets[0]['pen_pct'] == 0.0 and mets[0]['max_pen_mm'] == 0.0


def test_table_clearance_of_hand_and_forearm():
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    joints = np.zeros((1, 16, 3))
    joints[0, 0] = [0.0, 0.0, 0.10]
    joints[0, 4] = [0.0, 0.0, 0.05]                        # fingers down: the forearm points up
    verts = np.array([[[0.0, 0.0, 0.02], [0.0, 0.01, 0.09]]])
    assert table_clearance_m(verts, joints, plane, 0.25, 0.04)[0] == pytest.approx(0.02)
    joints[0, 4] = [0.0, 0.0, 0.15]                        # fingers up: the elbow is 15 cm below
    assert table_clearance_m(verts, joints, plane, 0.25, 0.04)[0] == pytest.approx(0.10 - 0.25 - 0.04)
    # the table plane of a view is the world table seen from the camera
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.3]
    assert plane_in_camera(TABLE_WORLD, pose)[3] == pytest.approx(0.3)


@pytest.mark.filterwarnings('ignore')
def test_tiny_protocol_run_gives_the_expected_keys():
    cfg = _tiny()
    pipes = PipelineSet(cfg.bench_config(), {'ours': resolve_checkpoint(None, shipped=SHIPPED_CHECKPOINT)})
    run = SingleViewRun(cfg, pipes, log=lambda _m: None)
    res = run.run()
    assert res['errors'] == [] and res['num_requests'] == 2
    recs = res['records']
    assert len(recs) == 2 * 2 * 2                          # (full, single view) x (Init, GE-opt) x 2 samples
    ge = [r for r in recs if r['row'] == 'GE-opt']
    for r in ge:
        for key in ('pen_pct', 'pen_5mm_pct', 'fcon_pct', 'r_dist_mm', 'angle_deg', 'max_pen_mm',
                    'table_clearance_mm', 'below_table_pct', 'best', 'condition', 'side', 'cloud_points'):
            assert key in r and r[key] is not None, key
        assert r['side'] == 'hidden'
    assert sum(r['best'] for r in ge) == 2                 # one best grasp per request
    single = [r for r in ge if r['condition'] == 'single view']
    assert single[0]['elevation_deg'] == 40.0 and single[0]['noise_mm'] == pytest.approx(1.5)
    summ = res['summary']
    assert set(summ['conditions']) == {FULL_SURFACE, 'single view'}
    g = summ['conditions']['single view']
    assert g['grasps'] == 2 and g['requests'] == 1
    assert set(g['GE-opt']) >= {'pen_pct', 'pen_5mm_pct', 'fcon_pct', 'r_dist_mm', 'angle_deg'}
    assert g['best_max_pen_mm']['max'] is not None and g['samples_below_table_pct'] is not None
    assert summ['views']['single view'].keys() == {'40 deg'}
    text = single_view_markdown(dict(res, config={'preset': 'test'}))
    assert '| full surface |' in text and '| single view |' in text


@pytest.mark.filterwarnings('ignore')
def test_run_single_view_writes_json_and_the_command_writes_the_region(tmp_path):
    from dcgrasp_ros import cli
    from dcgrasp_ros.core.evaluation.benchmark import run_single_view
    cfg = _tiny(rows=('GE-opt',), refinement_iterations=2)
    res = run_single_view(cfg, out_dir=tmp_path / 'sv', log=lambda _m: None, command_line='test')
    assert (tmp_path / 'sv' / 'single_view.json').exists()
    lines = (tmp_path / 'sv' / 'records.jsonl').read_text().splitlines()
    assert len(lines) == res['num_grasps'] == 4                      # 2 requests x 2 samples
    assert res['git'] is not None and res['machine'] and res['timing']['total_s'] > 0
    md = tmp_path / 'BENCHMARKS.md'
    md.write_text('# Benchmarks\n\nkept\n')
    rc = cli.main(['benchmark', '--single-view', '--report-only', str(tmp_path / 'sv' / 'single_view.json'),
                   '--region', 'single-view-test', '--update-benchmarks-md', str(md)])
    text = md.read_text()
    assert rc == 0 and 'kept' in text
    assert '<!-- BEGIN GENERATED: single-view-test -->' in text and '| full surface |' in text
