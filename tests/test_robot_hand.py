"""core/robot: the URDF reader and the torch forward kinematics, on a hand-written 2-link chain
(poses computed by hand), on the shipped Allegro and Fourier hands (joint counts, names,
limits) and against trimesh's scene graph composing the same transforms independently."""
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from dcgrasp_ros.core.common.constants import KEYPOINT_NAMES
from dcgrasp_ros.core.robot.kinematics import RobotKinematics
from dcgrasp_ros.core.robot.retarget import ROBOT_HANDS, Retargeter
from dcgrasp_ros.core.robot.urdf import (ROBOTS_DIR, SHIPPED_HANDS, link_mesh, parse_urdf,
                                         rpy_matrix, shipped_urdf)

CHAIN = """<?xml version="1.0"?>
<robot name="chain">
  <link name="base"><collision><origin xyz="0 0 0.01"/>
    <geometry><box size="0.02 0.02 0.02"/></geometry></collision></link>
  <link name="upper"/>
  <link name="lower"/>
  <link name="tip"/>
  <link name="slider"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="2.0" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="lower"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="0.5" effort="1" velocity="1"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="lower"/><child link="tip"/><origin xyz="0.2 0 0"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="slider"/><axis xyz="0 2 0"/>
    <limit lower="0" upper="0.05" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.fixture
def chain(tmp_path):
    path = tmp_path / 'chain.urdf'
    path.write_text(CHAIN)
    return parse_urdf(path)


def test_two_link_chain_matches_hand_computed_poses(chain):
    assert chain.root == 'base' and chain.joint_names == ('shoulder', 'elbow', 'slide')
    assert chain.leaf_links == ('tip', 'slider')
    assert np.allclose(chain.joint_limits, [[-1, 2], [-2.5, 0.5], [0, 0.05]])
    fk = RobotKinematics(chain, dtype=torch.float64)
    a, b, s = 0.4, -0.9, 0.03
    poses = fk(torch.tensor([[a, b, s]], dtype=torch.float64))[0].numpy()
    tip = poses[fk.link_index('tip')]
    want = np.array([0.3 * math.cos(a) + 0.2 * math.cos(a + b),
                     0.3 * math.sin(a) + 0.2 * math.sin(a + b), 0.1])
    assert np.allclose(tip[:3, 3], want, atol=1e-12)
    assert np.isclose(math.atan2(tip[1, 0], tip[0, 0]), a + b)
    assert np.allclose(poses[fk.link_index('slider')][:3, 3], [0, s, 0])   # axis normalised
    # a base pose puts the whole tree in another frame
    base = np.eye(4)
    base[:3, :3] = rpy_matrix([0.3, -0.2, 1.1])
    base[:3, 3] = [1, 2, 3]
    moved = fk(torch.tensor([[a, b, s]], dtype=torch.float64), torch.tensor(base)[None])[0].numpy()
    assert np.allclose(moved[fk.link_index('tip')], base @ tip)


def test_gradients_flow_to_the_joints(chain):
    fk = RobotKinematics(chain, dtype=torch.float64)
    q = torch.tensor([[0.4, -0.9, 0.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: fk(x)[:, fk.link_index('tip'), :3, 3], (q,))
    assert fk.limit_violation(torch.tensor([[3.0, 0.0, 0.1]])).item() == pytest.approx(1.0 + 0.05 ** 2)
    assert torch.equal(fk.clamp(torch.tensor([[3.0, -3.0, 0.01]])), torch.tensor([[2.0, -2.5, 0.01]]))


def test_rpy_is_urdf_fixed_axis_order():
    r, p, y = 0.3, -0.7, 1.2
    want = trimesh.transformations.euler_matrix(r, p, y, 'sxyz')[:3, :3]
    assert np.allclose(rpy_matrix([r, p, y]), want)


def test_bad_urdfs_are_refused_naming_the_problem(tmp_path):
    bad = tmp_path / 'bad.urdf'
    bad.write_text(CHAIN.replace('type="fixed"', 'type="floating"'))
    with pytest.raises(ValueError, match='floating'):
        parse_urdf(bad)
    bad.write_text(CHAIN.replace('<child link="tip"/>', '<child link="nowhere"/>'))
    with pytest.raises(ValueError, match='nowhere'):
        parse_urdf(bad)
    with pytest.raises(ValueError, match='does not exist'):
        parse_urdf(tmp_path / 'missing.urdf')
    with pytest.raises(ValueError, match='unknown'):
        shipped_urdf('no_such_hand')
    with pytest.raises(ValueError, match='q must have shape'):
        RobotKinematics(shipped_urdf('allegro_right'))(torch.zeros(1, 15))


def test_allegro_right_description():
    m = shipped_urdf('allegro_right')
    assert m.name == 'allegro_right' and m.root == 'base_link'
    assert m.joint_names == tuple(f'joint_{i}.0' for i in range(16))
    assert set(m.leaf_links) == {'wrist', 'link_3.0_tip', 'link_7.0_tip', 'link_11.0_tip',
                                 'link_15.0_tip'}
    lim = m.joint_limits
    assert lim.shape == (16, 2) and (lim[:, 0] < lim[:, 1]).all()
    assert np.allclose(lim[0], [-0.47, 0.47]) and np.allclose(lim[12], [0.263, 1.396])
    # every referenced mesh ships, and the collision geometry merges per link
    files = [g.filename for link in m.links.values() for g in link.visuals + link.collisions
             if g.kind == 'mesh']
    assert files and all(ROBOTS_DIR in Path(f).parents for f in files)
    tip = link_mesh(m.links['link_3.0_tip'])
    assert tip is not None and 0.01 < tip.extents.max() < 0.04
    assert link_mesh(m.links['base_link']).vertices.shape[0] == 3 * 8   # three boxes


def test_fourier_right_is_a_five_finger_hand():
    m = shipped_urdf('fourier_right')
    tips = {f'R_{f}_tip_link' for f in ('thumb', 'index', 'middle', 'ring', 'pinky')}
    assert tips <= set(m.leaf_links)
    assert len(m.joint_names) == 12                    # 12 revolute joints (its name: 12dof)
    for name in SHIPPED_HANDS:
        hand = shipped_urdf(name)
        for link in hand.links.values():
            for g in link.visuals + link.collisions:
                assert g.kind != 'mesh' or Path(g.filename).is_file(), g.filename


def _scene_graph_poses(model, q: dict) -> dict:
    """Link poses composed by trimesh's SceneGraph from trimesh.transformations matrices."""
    graph = trimesh.scene.transforms.SceneGraph(base_frame=model.root)
    for j in model.joints:
        motion = np.eye(4)
        if j.type in ('revolute', 'continuous'):
            motion = trimesh.transformations.rotation_matrix(q.get(j.name, 0.0), j.axis)
        elif j.type == 'prismatic':
            motion = trimesh.transformations.translation_matrix(q.get(j.name, 0.0) * j.axis)
        graph.update(frame_from=j.parent, frame_to=j.child, matrix=j.origin @ motion)
    return {n: graph.get(n)[0] for n in model.link_names if n != model.root}


@pytest.mark.parametrize('name', sorted(SHIPPED_HANDS))
def test_shipped_hands_match_the_trimesh_scene_graph(name):
    m = shipped_urdf(name)
    fk = RobotKinematics(m, dtype=torch.float64)
    rng = np.random.default_rng(7)
    lim = m.joint_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(3, len(m.joint_names)))
    poses = fk(torch.tensor(q)).numpy()
    for b in range(3):
        ref = _scene_graph_poses(m, dict(zip(m.joint_names, q[b])))
        for link, T in ref.items():
            assert np.allclose(poses[b, fk.link_index(link)], T, atol=1e-10), (name, link)


# -- retargeting ------------------------------------------------------------------------------


@pytest.mark.parametrize('name', sorted(ROBOT_HANDS))
def test_spec_wrist_axes_follow_the_robot_convention(name):
    """Measured on the hand: at rest the fingertips lie along +z of the wrist frame, the thumb
    tip on +y of the pinky/ring side (a left hand: on -y, its y points to the little finger),
    and closing the fingers moves the tips to +x (palm side)."""
    rt = Retargeter(name, dtype=torch.float64)
    lim = rt.fk.limits
    closed = torch.where(lim[:, 1].abs() > lim[:, 0].abs(), lim[:, 1], lim[:, 0])[None] * 0.7
    rest, shut = rt.matched_points(rt.q_rest[None])[0], rt.matched_points(closed)[0]  # (K, 3) wrist frame
    tips = [i for i, (h, _, _) in enumerate(rt.spec.pairs)
            if h.endswith('_tip') and h != 'thumb_tip']
    thumb = [h for h, _, _ in rt.spec.pairs].index('thumb_tip')
    assert (rest[tips, 2] > 0.12).all()
    side = 1.0 if rt.spec.side == 'right' else -1.0
    assert side * rest[thumb, 1] > (side * rest[tips, 1]).max()
    assert (shut[tips, 0] > rest[tips, 0] + 0.03).all()
    assert 0.15 < rt.robot_length_m < 0.26


def test_retargeting_recovers_the_robots_own_keypoints():
    """Targets made by the robot itself (scale 1) are matched within a few millimetres, within
    the joint limits, and the base pose puts the robot wrist on the given wrist pose."""
    rt = Retargeter('allegro_right', dtype=torch.float64)
    lim = rt.fk.limits
    gen = torch.Generator().manual_seed(0)
    q_true = lim[:, 0] + (lim[:, 1] - lim[:, 0]) * (0.2 + 0.6 * torch.rand(4, 16, generator=gen,
                                                                               dtype=torch.float64))
    kw = torch.zeros(4, 21, 3, dtype=torch.float64)
    kw[:, rt.human_ids] = rt.matched_points(q_true)
    W = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
    W[:, :3, 3] = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    r = rt.retarget(kw, torch.full((4,), rt.robot_length_m), W, iterations=300)
    assert r.joint_names == rt.model.joint_names and r.q.shape == (4, 16)
    assert ((r.q >= lim[:, 0]) & (r.q <= lim[:, 1])).all()
    assert torch.allclose(r.scale, torch.ones(4, dtype=torch.float64))
    assert float(r.scaled_error_m.max()) < 0.005
    assert float(r.tip_error_m.max()) < 0.005                         # scale 1: same as the scaled error
    wrist = rt.fk(r.q, r.base_pose)[:, rt.fk.link_index('wrist')]
    assert torch.allclose(wrist[:, :3, 3], W[:, :3, 3], atol=1e-9)
    thumb = KEYPOINT_NAMES.index('thumb_tip')
    assert thumb in rt.human_ids.tolist()
    with pytest.raises(ValueError, match='hand_length_m'):
        rt.retarget(kw, torch.zeros(4), W)


@pytest.mark.parametrize('name', sorted(SHIPPED_HANDS))
def test_point_jacobian_matches_autograd(name):
    """The geometric Jacobian of points fixed on random links equals autograd's."""
    fk = RobotKinematics(shipped_urdf(name), dtype=torch.float64)
    gen = torch.Generator().manual_seed(1)
    links = torch.randint(0, len(fk.link_names), (40,), generator=gen)
    local = 0.02 * torch.randn(40, 3, generator=gen, dtype=torch.float64)
    q = torch.rand(1, fk.num_joints, generator=gen, dtype=torch.float64)

    def points(x):
        T = fk(x)[:, links]
        return (T[..., :3, :3] @ local[..., None])[..., 0] + T[..., :3, 3]      # (1, 40, 3)
    want = torch.autograd.functional.jacobian(lambda x: points(x)[0], q)[:, :, 0]   # (40, 3, J)
    got = fk.point_jacobian(fk(q), links, points(q))[0]
    assert torch.allclose(got, want, atol=1e-12)


def test_solver_reaches_a_reachable_target_within_the_limits(chain):
    """Levenberg-Marquardt on the 2-link chain: the tip reaches points made by the chain
    itself, and targets needing joints beyond the limits end within them."""
    from dcgrasp_ros.core.robot.solver import (LinkPoints, normal_equations, point_jacobian,
                                               point_rows, posed_points, solve)
    fk = RobotKinematics(chain, dtype=torch.float64)
    tip = LinkPoints(torch.tensor([fk.link_index('tip')]), torch.zeros(1, 3, dtype=torch.float64))
    q_true = torch.tensor([[0.7, -1.2, 0.0], [0.3, 0.45, 0.0]], dtype=torch.float64)
    target = posed_points(fk(q_true), tip)[0]                                   # (2, 1, 3)
    base = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)

    def lin(q, b):
        poses = fk(q, b)
        p, _ = posed_points(poses, tip)
        return normal_equations(*point_rows(p, point_jacobian(fk, poses, tip, p, False), target,
                                            torch.ones(1, dtype=torch.float64)))
    start = torch.tensor([[0.1, -0.3, 0.0]], dtype=torch.float64).repeat(2, 1)   # not singular
    out = solve(fk, start, base, lin, 50, tolerance=0.0)
    assert torch.allclose(posed_points(fk(out.q), tip)[0], target, atol=1e-6)
    far = target.clone()
    far[0, 0] = torch.tensor([0.0, 0.5, 0.1], dtype=torch.float64)           # needs elbow < -2.5
    far[1, 0] = torch.tensor([0.5, 0.0, 0.1], dtype=torch.float64)
    target.copy_(far)
    out = solve(fk, start, base, lin, 50)
    assert (out.q[:, 1] >= -2.5 - 1e-12).all() and (out.q[:, 1] <= 0.5 + 1e-12).all()
