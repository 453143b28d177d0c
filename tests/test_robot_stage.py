"""The robot stage end to end (issue 15): human grasps on a sphere retargeted to a robot hand
and refined against it. Penetration is measured against the analytic sphere (|p| - R) on dense
samples of the posed robot mesh, not by the code under test."""
import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from shapes import fibonacci_sphere

from dcgrasp_ros.core.geometry import sample_surface
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import ROBOT_NPZ_KEYS, GraspPipeline, to_npz_dict
from dcgrasp_ros.core.pipeline.robot_stage import RobotStage
from dcgrasp_ros.core.robot.refine import ObjectCloud
from dcgrasp_ros.core.robot.spec import ROBOT_HANDS, SPEC_SUFFIX
from dcgrasp_ros.core.robot.urdf import ROBOTS_DIR, SHIPPED_HANDS

RADIUS = 0.04


def sphere_depth(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, V, 3) posed robot meshes -> (N,) deepest point inside the sphere, metres (0 when
    outside), over the mesh vertices and 3000 surface samples of each."""
    out = []
    for v in vertices:
        pts, _ = sample_surface(trimesh.Trimesh(v, faces, process=False), 3000,
                                np.random.default_rng(0))
        p = np.concatenate([v, pts])
        out.append(max(0.0, RADIUS - np.linalg.norm(p, axis=1).min()))
    return np.asarray(out)


@pytest.fixture(scope='module')
def sphere():
    return fibonacci_sphere(2048, RADIUS)


@pytest.fixture(scope='module')
def pipeline():
    return GraspPipeline(PipelineConfig(checkpoint='none', robot_hand='allegro_right'))


@pytest.fixture(scope='module')
def result(pipeline, sphere):
    pts, nrm = sphere
    return pipeline.generate(pts, nrm, GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.09,
                                                    num_samples=4, seed=3))


def test_result_carries_robot_grasps_within_the_limits(result):
    robot = result.robot
    assert robot is not None and robot.hand == 'allegro_right'
    n, J = robot.joint_positions.shape
    assert n == 4 and J == 16 and robot.joint_names[0] == 'joint_0.0'
    lim = np.array([[-0.47, 0.47], [0.263, 1.396]])
    q = robot.joint_positions
    assert (q[:, 0] >= lim[0, 0] - 1e-6).all() and (q[:, 0] <= lim[0, 1] + 1e-6).all()
    assert (q[:, 12] >= lim[1, 0] - 1e-6).all() and (q[:, 12] <= lim[1, 1] + 1e-6).all()
    assert all(m['joint_limit_violation'] == 0.0 and m['refined'] for m in robot.metrics)
    assert robot.base_pose.shape == (4, 4, 4) and robot.fingertips.shape == (4, 4, 3)
    assert robot.vertices.shape[0] == 4 and robot.faces.max() < robot.vertices.shape[1]
    assert 'robot_s' in result.timings and set(robot.timings) == {'retarget_s', 'refine_s'}


def test_refinement_lowers_penetration_of_the_sphere(pipeline, result, sphere):
    """Plain retargeting vs the stage's refined grasps; then a start pushed 15 mm into the
    sphere is refined back out, within the joint limits."""
    pts, nrm = sphere
    stage = pipeline.robot_stage()
    plain = stage(result, pts, nrm, refine=False)
    refined = result.robot
    d_plain = sphere_depth(plain.vertices, plain.faces)
    d_ref = sphere_depth(refined.vertices, refined.faces)
    assert d_ref.max() < 0.003 and d_ref.mean() < 0.5 * d_plain.mean(), (d_plain, d_ref)
    # a deep start: every base moved 15 mm towards the centre
    q = torch.as_tensor(plain.joint_positions)
    base = torch.as_tensor(plain.base_pose).clone()
    base[:, :3, 3] -= 0.015 * base[:, :3, 3] / base[:, :3, 3].norm(dim=1, keepdim=True)
    fk, surf = stage.retargeter.fk, stage.surface
    deep = sphere_depth(surf.posed_mesh(fk(q, base)).numpy(), surf.faces)
    obj = ObjectCloud(torch.as_tensor(pts, dtype=torch.float32), torch.as_tensor(nrm, dtype=torch.float32))
    tips = fk(q, base)[:, stage.retargeter.link_ids[stage.retargeter.tip_mask], :3, 3]
    verts = torch.zeros(4, 1, 3)
    targets = stage.refiner.targets(q, base, verts, torch.ones(4, 1), np.zeros(1, int), tips)
    out = stage.refiner.refine(q, base, obj, targets, iterations=30)
    after = sphere_depth(surf.posed_mesh(fk(out.q, out.base)).numpy(), surf.faces)
    assert deep.min() > 0.008 and after.max() < 0.003, (deep, after)
    lim = fk.limits
    assert ((out.q >= lim[:, 0] - 1e-6) & (out.q <= lim[:, 1] + 1e-6)).all()


def test_npz_has_robot_keys_only_with_a_robot_hand(result):
    out = to_npz_dict(result)
    assert set(ROBOT_NPZ_KEYS) <= set(out)
    assert out['robot_joint_positions'].shape == (4, 16)
    assert out['robot_hand_vertices'].shape == result.robot.vertices.shape
    assert out['robot_fingertips'].shape == (4, 4, 3) and out['robot_base_pose'].shape == (4, 4, 4)
    assert out['robot_metric_max_penetration_m'].shape == (4,)
    assert str(out['robot_hand']) == 'allegro_right'
    plain = to_npz_dict(type(result)(**{**result.__dict__, 'robot': None}))
    assert not [k for k in plain if k.startswith('robot_')]


@pytest.mark.parametrize('value, match', [('no_such_hand', 'robot_hand'),
                                          ('/tmp/definitely/missing.urdf', 'robot_hand'),
                                          ('allegro', 'allegro_right')])
def test_bad_robot_hand_values_are_refused(value, match):
    with pytest.raises(ValueError, match=match):
        PipelineConfig(robot_hand=value)


def _spec_json(name: str, urdf: str) -> dict:
    spec = ROBOT_HANDS[name]
    return {'urdf': urdf, 'wrist_link': spec.wrist_link,
            'wrist_axes': [list(r) for r in spec.wrist_axes],
            'fingertips': {h[:-4]: link for h, link, w in spec.pairs if h.endswith('_tip')},
            'middles': {h: link for h, link, w in spec.pairs if not h.endswith('_tip')},
            'segments': {s: list(links) for s, links in spec.segments}}


def test_a_user_urdf_with_its_spec_gives_the_shipped_hands_grasps(tmp_path, pipeline, result, sphere):
    """The shipped Allegro through the path routes (a copied URDF folder with its
    '<name>.retarget.json', and a spec JSON naming the URDF) gives the same robot grasps."""
    folder = tmp_path / 'allegro'
    shutil.copytree(ROBOTS_DIR / 'allegro_right', folder)
    urdf = folder / SHIPPED_HANDS['allegro_right'].split('/')[-1]
    with pytest.raises(ValueError, match='retarget.json'):
        PipelineConfig(robot_hand=str(urdf))
    (folder / (urdf.stem + SPEC_SUFFIX)).write_text(json.dumps(_spec_json('allegro_right', urdf.name)))
    spec_only = tmp_path / 'my_hand.json'
    spec_only.write_text(json.dumps(_spec_json('allegro_right', str(urdf))))
    pts, nrm = sphere
    want = result.robot
    for value in (str(urdf), str(spec_only)):
        assert PipelineConfig(robot_hand=value).robot_hand == value
        got = RobotStage(value, pipeline.hand)(result, pts, nrm)
        assert got.joint_names == want.joint_names and got.hand == value
        assert np.allclose(got.joint_positions, want.joint_positions, atol=1e-4)
    bad = _spec_json('allegro_right', urdf.name)
    bad['fingertips']['index'] = 'no_such_link'
    (folder / (urdf.stem + SPEC_SUFFIX)).write_text(json.dumps(bad))
    with pytest.raises(ValueError, match='no_such_link'):
        RobotStage(str(urdf), pipeline.hand)


def test_a_minimal_spec_without_segments_still_refines(tmp_path, pipeline, result, sphere):
    """Only wrist, axes and fingertips: no profile correspondences, the collision, contact and
    fingertip terms still act, within the limits."""
    spec = _spec_json('allegro_right', str(ROBOTS_DIR / SHIPPED_HANDS['allegro_right']))
    del spec['segments'], spec['middles']
    path = tmp_path / 'minimal.json'
    path.write_text(json.dumps(spec))
    pts, nrm = sphere
    got = RobotStage(str(path), pipeline.hand)(result, pts, nrm)
    assert np.isfinite(got.joint_positions).all()
    assert all(m['joint_limit_violation'] == 0.0 for m in got.metrics)
    assert sphere_depth(got.vertices, got.faces).max() < 0.003


def test_robot_hand_none_gives_no_robot_grasps(pipeline, sphere):
    from dataclasses import replace
    pts, nrm = sphere
    config = pipeline.config
    try:
        pipeline.update_config(replace(config, robot_hand='none'))
        res = pipeline.generate(pts, nrm, GraspRequest(direction=(0.0, 0.0, -1.0), num_samples=1,
                                                       seed=3))
    finally:
        pipeline.update_config(config)
    assert res.robot is None and 'robot_s' not in res.timings
