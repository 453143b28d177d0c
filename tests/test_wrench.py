"""Wrench-space stability (core/data/wrench.py): known answers on a unit sphere."""
import numpy as np
import pytest
import torch

from dcgrasp_ros.core.metrics.wrench import (friction_cone_edges, sphere_directions, wrench_quality,
                                          wrench_residual)


def _patch(centre_dir, n=7, spread=0.15):
    """Points (n, 3) of a small patch on the unit sphere around ``centre_dir`` and their
    outward normals (the points themselves)."""
    c = np.asarray(centre_dir, float) / np.linalg.norm(centre_dir)
    rng = np.random.default_rng(0)
    p = c + spread * rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p


def _quality(patches, mu=0.5):
    pts = torch.as_tensor(np.concatenate(patches))[None]
    return float(wrench_quality(pts, pts.clone(), torch.ones(pts.shape[:2], dtype=torch.bool),
                                torch.zeros(3, dtype=torch.float64), rho=1.0, mu=mu)[0])


def test_cone_edges_push_inwards_with_the_friction_slope():
    n = torch.tensor([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]], dtype=torch.float64)
    e = friction_cone_edges(n, 0.5, 8)                                   # (2, 8, 3)
    normal_part = (e * n[:, None]).sum(-1)
    np.testing.assert_allclose(normal_part.numpy(), -1.0, atol=1e-12)
    tangential = (e + n[:, None]).norm(dim=-1)
    np.testing.assert_allclose(tangential.numpy(), 0.5, atol=1e-12)


def test_opposed_patches_hold_and_one_sided_contacts_do_not():
    opposed = _quality([_patch([1, 0, 0]), _patch([-1, 0, 0])])
    three = _quality([_patch([1, 0, 0]), _patch([-0.5, 0.87, 0]), _patch([-0.5, -0.87, 0])])
    one_side = _quality([_patch([1, 0, 0]), _patch([0.9, 0.44, 0])])
    single = _quality([_patch([0, 0, 1])])
    assert opposed > 0 and three > 0
    assert one_side < 0 and single < 0
    assert _quality([_patch([1, 0, 0]), _patch([-1, 0, 0])], mu=0.0) <= 1e-9   # no friction: no closure


def test_no_contact_is_minus_one_and_mask_is_respected():
    pts = torch.as_tensor(np.concatenate([_patch([1, 0, 0]), _patch([-1, 0, 0])]))[None]
    none = torch.zeros(pts.shape[:2], dtype=torch.bool)
    assert float(wrench_quality(pts, pts, none, torch.zeros(3, dtype=torch.float64), 1.0)[0]) == -1.0
    half = none.clone()
    half[:, :7] = True                                                   # one patch only
    assert float(wrench_quality(pts, pts, half, torch.zeros(3, dtype=torch.float64), 1.0)[0]) < 0


def test_residual_balances_antipodal_contacts_and_sees_offset_torques():
    p = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]], dtype=torch.float64)
    w = torch.ones(1, 2, dtype=torch.float64)
    force, torque = wrench_residual(p, p, w, torch.zeros(3, dtype=torch.float64), 1.0)
    assert float(force[0]) < 1e-20 and float(torque[0]) < 1e-20
    # opposite normals at offset points: no net force, a couple
    q = torch.tensor([[[0.1, 0.0, 1.0], [-0.1, 0.0, -1.0]]], dtype=torch.float64)
    n = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]], dtype=torch.float64)
    force, torque = wrench_residual(q, n, w, torch.zeros(3, dtype=torch.float64), 1.0)
    assert float(force[0]) < 1e-20 and float(torque[0]) == pytest.approx(0.01)


def test_directions_and_bad_input():
    d = sphere_directions(10)
    assert d.shape == (22, 6)
    np.testing.assert_allclose(d.norm(dim=1).numpy(), 1.0)
    p = torch.zeros(1, 2, 3)
    with pytest.raises(ValueError, match='rho'):
        wrench_quality(p, p + 1, torch.ones(1, 2, dtype=torch.bool), torch.zeros(3), 0.0)
    with pytest.raises(ValueError, match='mask'):
        wrench_quality(p, p + 1, torch.ones(1, 3, dtype=torch.bool), torch.zeros(3), 1.0)
    with pytest.raises(ValueError, match='num_edges'):
        friction_cone_edges(p + 1, 0.5, 0)
