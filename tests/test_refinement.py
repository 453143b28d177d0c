"""Grasp energy-based refinement (paper Sec. 3.3) on analytic objects with exact normals.

The known-good grasp: ``place_hand`` puts an open hand next to a sphere, then a light contact
optimisation (refinement against the placed profile pulled 1 cm towards the surface) closes it
onto the sphere. Perturbed copies of that grasp are refined against its own profile.
"""
import math

import numpy as np
import pytest
import torch

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.common.rotation import matrix_to_axis_angle
from dcgrasp_ros.core.hand.model import palm_normal
from dcgrasp_ros.core.hand.placement import place_hand, rotation_between
from dcgrasp_ros.core.hand.skin import SubsetSkin
from dcgrasp_ros.core.refinement import (LOSS_NAMES, GraspEnergy, RefinementConfig,
                                         collision_vertex_ids, penetration_depth, refine,
                                         robust_signed_distance)
from dcgrasp_ros.core.refinement.depenetrate import _tilt_forearm_up, curled, lift_above_plane, plane_clearance
from dcgrasp_ros.core.refinement.energy import vertex_depths
from dcgrasp_ros.core.refinement.neighbours import NearestNeighbours

RADIUS = 0.04
FAR = 1.0   # a target profile this far gives w_i = exp(-5000) = 0: L_ge switched off


def sphere_cloud(n=1024, radius=RADIUS, seed=0):
    """Fibonacci sphere: exact outward normals."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = math.pi * (1 + 5 ** 0.5) * i
    nrm = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    return (torch.tensor(radius * nrm, dtype=torch.float32),
            torch.tensor(nrm, dtype=torch.float32))


pytestmark = pytest.mark.usefixtures('one_thread')


@pytest.fixture(scope='module')
def sphere():
    return sphere_cloud()


@pytest.fixture(scope='module')
def good(hand, sphere):
    """A contact grasp on the sphere: (translation, pose, shape, profile, root distance)."""
    pts, nrm = sphere
    B = 4
    d = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 1.0, 1.0]])
    d = d / d.norm(dim=1, keepdim=True)
    beta = torch.zeros(B, 10)
    r = torch.full((B,), 0.075)
    t0, p0 = place_hand(hand, d, r, beta, pts, nrm)
    with torch.no_grad():
        prof0 = geometry.distance_profile(hand(t0, p0, beta).vertices, hand.profile_vertex_ids,
                                          pts, nrm)
    target = (prof0 - 0.01).clamp_min(0.0)
    res = refine(hand, t0, p0, beta, target, r, pts, nrm, RefinementConfig(iterations=80))
    with torch.no_grad():
        out = hand(res.translation, res.pose, beta)
        prof = geometry.distance_profile(out.vertices, hand.profile_vertex_ids, pts, nrm)
        rd = geometry.root_distance(out.joints[:, 0], pts)
    assert not bool(res.failed.any())
    return res.translation, res.pose, beta, prof, rd


def weighted_error(hand, t, p, beta, target, pts, nrm, delta=5000.0):
    with torch.no_grad():
        prof = geometry.distance_profile(hand(t, p, beta).vertices, hand.profile_vertex_ids,
                                         pts, nrm)
    w = torch.exp(-delta * target ** 2)
    return ((w * (prof - target) ** 2).sum(1) / (w.sum(1) + 1e-9)).sqrt()     # (B,) metres


def min_distance(hand, t, p, beta, pts):
    with torch.no_grad():
        v = hand(t, p, beta).vertices                                          # (B, S, 3)
        return torch.cdist(v, pts[None].expand(v.shape[0], -1, -1)).amin((1, 2))


def test_known_good_grasp_is_in_contact(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    assert bool((min_distance(hand, t, p, beta, pts) < 0.004).all())
    assert bool((penetration_depth(hand(t, p, beta).vertices, pts, nrm) < 0.004).all())


def test_skin_subset_matches_hand_forward(hand):
    g = torch.Generator().manual_seed(0)
    B = 3
    pose = hand.sample_pose(B, g)
    pose[:, 0] = torch.randn(B, 3, generator=g)
    t = 0.1 * torch.randn(B, 3, generator=g)
    beta = torch.randn(B, 10, generator=g)
    ids = torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, 256)])
    verts, nrm, root = SubsetSkin(hand, beta, ids)(t, pose)
    out = hand(t, pose, beta)
    assert torch.allclose(verts, out.vertices[:, ids], atol=1e-5)
    assert torch.allclose(root, out.joints[:, 0], atol=1e-6)
    cos = (nrm * out.normals[:, ids]).sum(-1)
    assert float(cos.median()) > 0.99 and float((cos > 0.7).float().mean()) > 0.9


def perturbed(good, g):
    """Noise on translation (5 mm) and local joints (0.1 rad); candidate 0 starts 15 mm deep
    inside the sphere (moved along the palm normal)."""
    t, p, beta, prof, rd = good
    t2 = t + 0.005 * torch.randn(t.shape, generator=g)
    p2 = p.clone()
    p2[:, 1:] += 0.1 * torch.randn(p2[:, 1:].shape, generator=g)
    return t2, p2


def test_recovers_perturbed_and_penetrating_grasps(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    g = torch.Generator().manual_seed(1)
    t2, p2 = perturbed(good, g)
    with torch.no_grad():
        n_palm = palm_normal(hand(t2, p2, beta).joints)
    t2[0] += 0.025 * n_palm[0]                     # palm normal points out of the palm: inwards
    cfg = RefinementConfig()
    pen0 = penetration_depth(hand(t2, p2, beta).vertices, pts, nrm)
    assert float(pen0[0]) > 0.01                   # really starts deep inside
    err0 = weighted_error(hand, t2, p2, beta, prof, pts, nrm)
    res = refine(hand, t2, p2, beta, prof, rd, pts, nrm, cfg)
    err1 = weighted_error(hand, res.translation, res.pose, beta, prof, pts, nrm)
    pen1 = penetration_depth(hand(res.translation, res.pose, beta).vertices, pts, nrm)
    assert torch.allclose(pen1, res.max_penetration_m, atol=1e-6)
    ok = ~res.failed
    assert bool(ok.all()), (pen1, res.failed)
    assert bool((pen1 <= cfg.tau_col + cfg.fail_margin_m).all())
    assert bool((err1 < err0).all()), (err0, err1)
    assert bool((min_distance(hand, res.translation, res.pose, beta, pts) < 0.005).all())
    for name in LOSS_NAMES:
        assert bool(torch.isfinite(res.losses[name]).all())
    assert bool((res.losses['total'] <= res.initial_losses['total'] + 1e-12).all())


def only(term, **kw):
    weights = dict(w_root=0.0, w_reg=0.0, w_col=0.0, w_limit=0.0)
    if term != 'ge':
        weights['w_' + term] = kw.pop('weight', 1.0)
    return RefinementConfig(iterations=kw.pop('iterations', 60), **weights, **kw)


def test_only_root_moves_r_to_target(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    target_r = rd + torch.tensor([0.02, -0.01, 0.015, 0.01])
    res = refine(hand, t, p, beta, torch.full_like(prof, FAR), target_r, pts, nrm, only('root'))
    with torch.no_grad():
        r1 = geometry.root_distance(hand(res.translation, res.pose, beta).joints[:, 0], pts)
    assert bool(((r1 - target_r).abs() < 0.002).all()), (r1, target_r)


def test_only_ge_lowers_weighted_profile_error(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    t2, p2 = perturbed(good, torch.Generator().manual_seed(2))
    err0 = weighted_error(hand, t2, p2, beta, prof, pts, nrm)
    res = refine(hand, t2, p2, beta, prof, rd, pts, nrm, only('ge'))
    err1 = weighted_error(hand, res.translation, res.pose, beta, prof, pts, nrm)
    assert bool((err1 < 0.7 * err0).all()), (err0, err1)


def test_only_col_removes_penetration(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    with torch.no_grad():
        n_palm = palm_normal(hand(t, p, beta).joints)
    t2 = t + 0.022 * n_palm
    pen0 = penetration_depth(hand(t2, p, beta).vertices, pts, nrm)
    cfg = only('col', depenetrate=False)            # the loss term alone, no rigid push-out
    res = refine(hand, t2, p, beta, torch.full_like(prof, FAR), rd, pts, nrm, cfg)
    assert bool((pen0 > 0.006).all()), pen0
    assert bool((res.max_penetration_m <= cfg.tau_col + cfg.fail_margin_m).all()), \
        res.max_penetration_m
    assert not bool(res.failed.any())


def test_only_limit_restores_joint_limits(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    anat = hand.to_anatomical(p)
    anat[:, 1:4, 0] = hand.joint_limits[1:4, 0, 1] + 0.3     # index beyond its flexion limits
    p_bad = hand.from_anatomical(anat)
    v0 = hand.joint_limit_violation(p_bad)
    res = refine(hand, t, p_bad, beta, torch.full_like(prof, FAR), rd, pts, nrm, only('limit'))
    v1 = hand.joint_limit_violation(res.pose)
    assert bool((v0 > 0.1).all()) and bool((v1 < 0.05 * v0).all()), (v0, v1)


def test_reg_keeps_local_joints_near_the_candidate(hand, sphere, good):
    """L_reg pulls the local joints towards theta_hat: with the same L_ge pull, the local
    drift is smaller with w_reg; the global orientation is not regularised."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    target = (prof - 0.01).clamp_min(0.0)
    free = refine(hand, t, p, beta, target, rd, pts, nrm, only('ge', iterations=40, tol=0.0))
    held = refine(hand, t, p, beta, target, rd, pts, nrm,
                  only('reg', weight=0.05, iterations=40, tol=0.0))
    drift_free = ((free.pose[:, 1:] - p[:, 1:]) ** 2).sum((1, 2))
    drift_held = ((held.pose[:, 1:] - p[:, 1:]) ** 2).sum((1, 2))
    assert bool((drift_held < 0.5 * drift_free).all()), (drift_free, drift_held)
    # the gradient of L_reg alone: 2 (theta - theta_hat) on joints 1..15, 0 on the root
    cfg = only('reg')
    energy = GraspEnergy(hand, beta, torch.full_like(prof, FAR), rd, p, pts, nrm, cfg,
                     torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, 64)]))
    q = (p + 0.05).requires_grad_(True)
    energy(t, q)['reg'].sum().backward()
    assert torch.allclose(q.grad[:, 1:], 2 * (q - p).detach()[:, 1:], atol=1e-5)
    assert float(q.grad[:, 0].abs().max()) == 0.0


@pytest.mark.parametrize('kind', ['plane', 'duplicates'])
def test_gradients_finite_on_degenerate_objects(hand, good, kind):
    t, p, beta, prof, rd = good
    if kind == 'plane':
        g = torch.linspace(-0.1, 0.1, 24)
        xx, yy = torch.meshgrid(g, g, indexing='ij')
        pts = torch.stack([xx.reshape(-1), yy.reshape(-1), torch.zeros(xx.numel())], 1)
        nrm = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(pts).contiguous()
    else:
        base_p, base_n = sphere_cloud(64)
        pts = torch.cat([base_p, base_p, base_p[:1].expand(32, 3)])   # duplicates
        nrm = torch.cat([base_n, base_n, base_n[:1].expand(32, 3)])
    # candidate 0 with its wrist exactly on an object point (r = 0: the sqrt's kink)
    with torch.no_grad():
        wrist = hand(t, p, beta).joints[:, 0]
    t2 = t.clone()
    t2[0] += pts[0] - wrist[0]
    cfg = RefinementConfig(iterations=5, min_iterations=0)
    energy = GraspEnergy(hand, beta, prof, rd, p, pts, nrm, cfg,
                     torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, 64)]))
    tv, pv = t2.clone().requires_grad_(True), p.clone().requires_grad_(True)
    energy(tv, pv)['total'].sum().backward()
    grads = torch.cat([tv.grad.flatten(), pv.grad.flatten()])
    # the loop sanitises gradients anyway; the energy itself must already be finite here
    assert bool(torch.isfinite(grads).all())
    res = refine(hand, t2, p, beta, prof, rd, pts, nrm, cfg)
    for x in (res.translation, res.pose, res.max_penetration_m, *res.losses.values()):
        assert bool(torch.isfinite(x).all())


def test_deterministic_for_a_seed(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    t2, p2 = perturbed(good, torch.Generator().manual_seed(3))
    cfg = RefinementConfig(iterations=15, max_object_points=256)
    a = refine(hand, t2, p2, beta, prof, rd, pts, nrm, cfg, torch.Generator().manual_seed(7))
    b = refine(hand, t2, p2, beta, prof, rd, pts, nrm, cfg, torch.Generator().manual_seed(7))
    assert torch.equal(a.translation, b.translation) and torch.equal(a.pose, b.pose)
    assert torch.equal(a.converged, b.converged)


def test_early_stopping_reports_convergence(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    res = refine(hand, t, p, beta, prof, rd, pts, nrm, RefinementConfig(iterations=200))
    assert bool(res.converged.all()) and res.iterations < 200
    assert bool((res.steps <= res.iterations).all())


def test_input_validation(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    bad_t = t.clone()
    bad_t[0, 0] = float('nan')
    with pytest.raises(ValueError, match='translation'):
        refine(hand, bad_t, p, beta, prof, rd, pts, nrm)
    with pytest.raises(ValueError, match='pose'):
        refine(hand, t, p[:2], beta, prof, rd, pts, nrm)
    with pytest.raises(ValueError, match='target_profile'):
        refine(hand, t, p, beta, prof[:, :10], rd, pts, nrm)
    with pytest.raises(ValueError, match='target_root_distance'):
        refine(hand, t, p, beta, prof, rd[:2], pts, nrm)
    with pytest.raises(ValueError, match='points'):
        refine(hand, t, p, beta, prof, rd, torch.zeros(0, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match='normals'):
        refine(hand, t, p, beta, prof, rd, pts, nrm[:5])
    with pytest.raises(ValueError, match='iterations'):
        RefinementConfig(iterations=-1)
    with pytest.raises(ValueError, match='tau_col'):
        RefinementConfig(tau_col=-0.001)


def thin_plate(spacing=0.01, thickness=0.003, half=0.05):
    """Two faces of a thin plate (z = 0 facing -z, z = thickness facing +z), each sampled on a
    grid, the top grid offset by half a spacing: a sparse cloud of a thin wall."""
    g = torch.arange(-half, half + 1e-9, spacing)
    xx, yy = torch.meshgrid(g, g, indexing='ij')
    bottom = torch.stack([xx.reshape(-1), yy.reshape(-1), torch.zeros(xx.numel())], 1)
    top = bottom + torch.tensor([spacing / 2, spacing / 2, thickness])
    pts = torch.cat([bottom, top])
    nrm = torch.cat([torch.tensor([[0.0, 0.0, -1.0]]).expand_as(bottom),
                     torch.tensor([[0.0, 0.0, 1.0]]).expand_as(top)])
    return pts, nrm


def test_robust_sign_on_a_thin_wall():
    """Just above the top face, over a gap of its sparse grid, the single nearest sample is on
    the bottom face: its normal says 'deep inside'. The k-neighbour rule says outside; a point
    really inside the wall stays inside."""
    pts, nrm = thin_plate()
    outside = torch.tensor([[[0.0, 0.0, 0.005]]])          # 2 mm above the top face
    inside = torch.tensor([[[0.005, 0.005, 0.0015]]])      # in the middle of the wall
    assert float(robust_signed_distance(outside, pts, nrm, k=1)) < -0.004
    assert float(robust_signed_distance(outside, pts, nrm, k=4)) > 0.0
    assert float(robust_signed_distance(inside, pts, nrm, k=4)) < 0.0
    assert float(penetration_depth(outside, pts, nrm, k=4)) == 0.0


def test_no_far_push_out_on_a_thin_wall(hand):
    """A hand resting on a sparse thin plate is not thrown away (the old rigid push-out did)."""
    pts, nrm = thin_plate(half=0.12)
    d = torch.tensor([[1.0, 0.0, 0.0]])
    beta = torch.zeros(1, 10)
    r = torch.tensor([0.06])
    t0, p0 = place_hand(hand, d, r, beta, pts + torch.tensor([0.0, 0.0, 0.0]), nrm)
    with torch.no_grad():
        prof = geometry.distance_profile(hand(t0, p0, beta).vertices, hand.profile_vertex_ids,
                                         pts, nrm)
    res = refine(hand, t0, p0, beta, (prof - 0.01).clamp_min(0.0), r, pts, nrm)
    assert float((res.translation - t0).norm()) < 0.02
    assert float(min_distance(hand, res.translation, res.pose, beta, pts)) < 0.01


def test_new_config_fields_validated():
    for kw in (dict(sign_neighbours=0), dict(nn_refresh=0), dict(joint_lr=0.0),
               dict(momentum=1.0), dict(cpu_threads=-1), dict(object_hand_radius_m=0.0),
               dict(w_ge=-1.0), dict(depenetrate='yes')):
        with pytest.raises(ValueError, match=next(iter(kw))):
            RefinementConfig(**kw)
    assert RefinementConfig().replace(w_ge=0.5).w_ge == 0.5


def test_thread_setting_restored(hand, sphere, good):
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    before = torch.get_num_threads()
    refine(hand, t, p, beta, prof, rd, pts, nrm, RefinementConfig(iterations=2, cpu_threads=2))
    assert torch.get_num_threads() == before


VIEW = (0.5, 0.0, 0.0)          # a sensor on +x: the observed cloud is the sphere's front half


def front_half(pts, nrm):
    seen = ((torch.tensor(VIEW) - pts) * nrm).sum(1) > 0
    return pts[seen], nrm[seen]


def test_hidden_side_grasp_kept_with_the_viewpoint(hand, sphere, good):
    """A grasp on the sphere's hidden back, refined against the observed front half: without
    the viewpoint, the back looks deep inside the observed surface and the hand is thrown
    off; with it (``w_hidden`` > 0), the back is unknown space of plausible thickness 2 R and
    the grasp stays where it was, clean against the full sphere."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    with torch.no_grad():
        roots = hand(t, p, beta).joints[:, 0]
    i = int(roots[:, 0].argmin())
    assert float(roots[i, 0]) < -0.03                       # the hand is on the hidden side
    sl = slice(i, i + 1)
    obs, obs_n = front_half(pts, nrm)
    out = {}
    cfg = RefinementConfig(w_hidden=20.0)
    for name, vp in (('view', VIEW), ('none', None)):
        res = refine(hand, t[sl], p[sl], beta[sl], prof[sl], rd[sl], obs, obs_n, cfg, viewpoint=vp)
        with torch.no_grad():
            verts = hand(res.translation, res.pose, beta[sl]).vertices
        out[name] = (float((res.translation - t[sl]).norm()), float(res.max_penetration_m[0]),
                     float(penetration_depth(verts, pts, nrm)[0]))
    moved, reported, true = out['view']
    assert moved < 0.01 and reported < 0.008 and true < 0.005, out
    assert out['none'][1] > 0.01 or out['none'][0] > 2 * moved, out  # the observed-only view


def test_contact_attraction_pulls_gaps_not_penetration(hand, sphere, good):
    """L_contact is the mean squared gap of the intended contacts (D_hat < contact_target_m):
    positive when the hand is lifted off the surface, zero when it is pressed in."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    cfg = RefinementConfig()
    ids = torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, cfg.num_collision_vertices)])
    energy = GraspEnergy(hand, beta, prof, rd, p, pts, nrm, cfg, ids)   # its own profile
    out = t / t.norm(dim=1, keepdim=True)
    lifted = energy(t + 0.005 * out, p)['contact']
    pressed = energy(t - 0.003 * out, p)['contact']
    far = GraspEnergy(hand, beta, torch.full_like(prof, FAR), rd, p, pts, nrm, cfg, ids)
    assert bool((lifted > 1e-6).all()) and bool((pressed < 0.1 * lifted).all()), (lifted, pressed)
    assert bool((far(t + 0.005 * out, p)['contact'] == 0).all())   # no intended contact: off


def test_polish_checks_the_vertices_the_loop_missed(hand):
    """A small ball through the back of the hand, far from every profile vertex: the loop
    checks only the profile vertices here (no collision vertices, no object -> hand term, no
    target), so it leaves the hand 15 mm deep; the polish adds the vertices found deep in the
    full hand and gets them out (polish off: they stay in)."""
    beta = torch.zeros(1, 10)
    t0, p0 = torch.zeros(1, 3), torch.zeros(1, 16, 3)
    with torch.no_grad():
        v = hand(t0, p0, beta).vertices[0]                           # (S, 3)
    prof_v = v[hand.profile_vertex_ids]
    far = torch.cdist(v, prof_v).amin(1)                             # distance to the profile
    centre = v[int(far.argmax())]
    assert float(far.max()) > 0.02                                   # the ball misses them
    pts, nrm = sphere_cloud(n=512, radius=0.015)
    pts = pts + centre
    cfg = RefinementConfig(num_collision_vertices=0, object_hand_radius_m=1e-4, depenetrate=False,
                           w_root=0.0, w_contact=0.0)
    target = torch.full((1, hand.profile_vertex_ids.numel()), FAR)
    r = torch.tensor([0.05])
    off = refine(hand, t0, p0, beta, target, r, pts, nrm, cfg.replace(polish_iterations=0))
    on = refine(hand, t0, p0, beta, target, r, pts, nrm, cfg.replace(polish_iterations=30))
    assert float(off.max_penetration_m[0]) > 0.01 and bool(off.failed[0])
    assert float(on.max_penetration_m[0]) < 0.8 * float(off.max_penetration_m[0]), \
        (off.max_penetration_m, on.max_penetration_m)
    assert on.iterations > off.iterations
    pen = penetration_depth(hand(on.translation, on.pose, beta).vertices, pts, nrm, k=4)
    assert torch.allclose(pen, on.max_penetration_m, atol=1e-6)


def test_vertex_depths_per_vertex(sphere):
    pts, nrm = sphere
    q = torch.tensor([[[0.0, 0.0, RADIUS - 0.01], [0.0, 0.0, RADIUS + 0.01], [0.0, 0.0, 1.0]]])
    d = vertex_depths(q, pts, nrm, NearestNeighbours(pts), 4)
    assert d.shape == (1, 3)
    assert float(d[0, 0]) == pytest.approx(0.01, abs=1e-3)
    assert float(d[0, 1]) == 0.0 and float(d[0, 2]) == 0.0      # outside / outside the box
    assert float(vertex_depths(q, pts, nrm, NearestNeighbours(pts), 4,
                               skip=torch.tensor([[True, False, False]]))[0, 0]) == 0.0


def table_energy(hand, sphere, good):
    """(config, plane, GraspEnergy) of the good grasps with the sphere resting on z = -R."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    plane = torch.tensor([0.0, 0.0, 1.0, RADIUS])
    cfg = RefinementConfig()
    ids = torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, cfg.num_collision_vertices)])
    return cfg, plane, GraspEnergy(hand, beta, prof, rd, p, pts, nrm, cfg, ids, plane)


def test_starts_below_the_table_are_lifted_or_tilted_up(hand, sphere, good):
    """The sphere rests on the plane z = -R; the grasp from below (candidate 2) has its hand
    and forearm under the table: lift_above_plane gives a start whose full hand and forearm
    capsule clear it, at a lower L_opt; candidates above the table are left alone."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    cfg, plane, energy = table_energy(hand, sphere, good)
    total0 = energy(t, p, refresh=True, terms=False)
    below = plane_clearance(energy, t, p)
    assert float(below[2]) > 0.02                                   # really under the table
    t2, p2, total2 = lift_above_plane(energy, t, p, total0)
    after = plane_clearance(energy, t2, p2)
    assert float(after[2]) < 1e-6 and float(total2[2]) < float(total0[2]), (after, total0, total2)
    assert torch.allclose(total2, energy(t2, p2, refresh=True, terms=False), rtol=1e-4, atol=1e-9)
    clear = below == 0
    assert torch.equal(t2[clear], t[clear]) and torch.equal(p2[clear], p[clear])
    # through refine: the result of the grasp from below stays above the table
    res = refine(hand, t, p, beta, prof, rd, pts, nrm, cfg, support_plane=plane)
    off = refine(hand, t, p, beta, prof, rd, pts, nrm, cfg.replace(plane_lift=False),
                 support_plane=plane)
    assert float(plane_clearance(energy, res.translation, res.pose)[2]) < 0.005
    assert float(res.max_penetration_m[2]) <= float(off.max_penetration_m[2]) + 1e-4


def test_curled_raises_every_finger_flexion_within_the_limits(hand):
    p = hand.named_pose('relaxed', 2).clone()
    p[:, 0] = torch.tensor([0.3, -0.2, 0.1])
    c = curled(hand, p, 0.5)
    a0, a1 = hand.to_anatomical(p), hand.to_anatomical(c)
    lim = hand.joint_limits
    assert torch.equal(c[:, 0], p[:, 0])                                # global orientation kept
    assert torch.allclose(a1[:, 1:, 0], torch.minimum(a0[:, 1:, 0] + 0.5, lim[1:, 0, 1][None]),
                          atol=1e-5)
    assert torch.allclose(a1[:, 1:, 1:], a0[:, 1:, 1:], atol=1e-5)      # abduction, twist kept
    assert float(hand.joint_limit_violation(curled(hand, p, 1.5)).max()) < 1e-10


def pointing_down(hand, height):
    """A flat hand whose forearm axis (wrist -> middle knuckle) points straight down, wrist at
    ``(0, 0, height)``: (translation (1, 3), pose (1, 16, 3))."""
    beta = torch.zeros(1, 10)
    j = hand.rest_joints(beta)[0]                                       # (16, 3)
    down = torch.tensor([[0.0, 0.0, -1.0]], dtype=j.dtype)
    R = rotation_between((j[4] - j[0])[None], down)[0]
    pose = hand.named_pose('flat', 1).clone()
    pose[0, 0] = matrix_to_axis_angle(R)
    t = torch.tensor([0.0, 0.0, height], dtype=j.dtype) - R @ j[0]
    return t[None], pose


def test_a_hand_reaching_below_the_table_curls_its_fingers_instead_of_lifting_its_wrist(hand):
    """A flat hand pointing down with its fingertips 3 cm through the table and its wrist at
    the requested root distance from a low slab beside it: lifted rigidly, the wrist leaves
    the request by the whole depth; with ``plane_curl_rad`` the curled trial clears the table
    with the wrist lower and a lower L_opt (the single view's root weight; the curl pays
    L_reg, so a shallow reach is still lifted)."""
    beta = torch.zeros(1, 10)
    t, p = pointing_down(hand, 0.0)
    with torch.no_grad():
        low = float(hand(t, p, beta).vertices[0, :, 2].min())
    t = t + torch.tensor([0.0, 0.0, -low - 0.03])                        # tips 3 cm below z = 0
    g = np.mgrid[0.10:0.16:0.005, -0.03:0.03:0.005].reshape(2, -1).T     # a slab beside the hand
    pts = torch.tensor(np.c_[g, np.full(len(g), 0.01)], dtype=torch.float32)
    nrm = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(pts).contiguous()
    plane = torch.tensor([0.0, 0.0, 1.0, 0.0])
    with torch.no_grad():
        root = hand(t, p, beta).joints[:, 0]
    rd = torch.cdist(root, pts).amin(1)
    prof = torch.full((1, hand.num_profile_vertices), FAR)
    wrist = {}
    for curl in (0.0, 1.2):
        cfg = RefinementConfig(plane_curl_rad=curl).for_single_view()
        ids = torch.cat([hand.profile_vertex_ids, collision_vertex_ids(hand, cfg.num_collision_vertices)])
        energy = GraspEnergy(hand, beta, prof, rd, p, pts, nrm, cfg, ids, plane)
        total0 = energy(t, p, refresh=True, terms=False)
        assert float(plane_clearance(energy, t, p)[0]) > 0.029
        t2, p2, total2 = lift_above_plane(energy, t, p, total0)
        assert float(plane_clearance(energy, t2, p2)[0]) < 1e-6 and float(total2[0]) < float(total0[0])
        with torch.no_grad():
            wrist[curl] = (float(hand(t2, p2, beta).joints[0, 0, 2]), float(total2[0]))
    assert wrist[1.2][0] < wrist[0.0][0] - 0.005, wrist                # at least 5 mm less lift
    assert wrist[1.2][1] < wrist[0.0][1], wrist


def test_tilt_keeps_the_contacts_and_levels_the_forearm(hand, sphere, good):
    """The rotation trial is rigid about the intended contacts' centroid and leaves the
    forearm axis at most horizontal."""
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    cfg, plane, energy = table_energy(hand, sphere, good)
    rows = torch.arange(t.shape[0])
    t2, g2 = _tilt_forearm_up(energy, rows, t, p)
    p2 = p.clone()
    p2[:, 0] = g2
    a0 = energy.forearm_axis(p)
    a2 = energy.forearm_axis(p2)
    assert bool((a2[:, 2] <= 1e-5).all()), a2
    up = a0[:, 2] <= 0                                               # already level: unchanged
    assert torch.allclose(a2[up], a0[up], atol=1e-5)
    with torch.no_grad():
        v0, v2 = hand(t, p, beta).vertices, hand(t2, p2, beta).vertices
    k = hand.profile_vertex_ids.numel()
    w = energy.w_contact[:, :, None]
    w = torch.where(w.sum(1, keepdim=True) > 0, w, torch.ones_like(w))
    c0 = (w * v0[:, hand.profile_vertex_ids]).sum(1) / w.sum(1)
    c2 = (w * v2[:, hand.profile_vertex_ids]).sum(1) / w.sum(1)
    assert k > 0 and torch.allclose(c0, c2, atol=1e-5)
    d0 = torch.cdist(v0, v0)                                         # rigid: distances kept
    assert float((torch.cdist(v2, v2) - d0).abs().max()) < 1e-4


def test_only_dir_turns_the_hand_to_the_requested_direction(hand, sphere, good):
    """L_dir (w_dir, issue 14) rotates the hand onto a requested direction 15 deg away; with
    w_dir 0 or without a direction the refinement is the paper's."""
    from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix
    from dcgrasp_ros.core.hand.model import hand_direction
    from dcgrasp_ros.core.refinement.energy import rest_direction
    pts, nrm = sphere
    t, p, beta, prof, rd = good
    with torch.no_grad():
        d0 = hand_direction(hand(t, p, beta).vertices, hand)
    # the rest direction rotated by the global orientation is the posed hand's, within degrees
    approx = (axis_angle_to_matrix(p[:, 0]) @ rest_direction(hand, beta)[..., None])[..., 0]
    assert float(torch.rad2deg(torch.acos((approx * d0).sum(-1).clamp(-1, 1))).max()) < 5.0
    axis = torch.linalg.cross(d0, torch.tensor([[0.3, -0.5, 0.8]]).expand_as(d0))
    axis = axis / axis.norm(dim=1, keepdim=True)
    want = (axis_angle_to_matrix(axis * math.radians(15.0)) @ d0[..., None])[..., 0]

    def angle(res):
        with torch.no_grad():
            d = hand_direction(hand(res.translation, res.pose, beta).vertices, hand)
        return torch.rad2deg(torch.acos((d * want).sum(-1).clamp(-1, 1)))
    far = torch.full_like(prof, FAR)
    turned = refine(hand, t, p, beta, far, rd, pts, nrm, only('dir', weight=1.0, w_contact=0.0),
                    target_direction=want)
    assert float(angle(turned).max()) < 3.0, angle(turned)
    off = refine(hand, t, p, beta, far, rd, pts, nrm, only('dir', weight=0.0, w_contact=0.0),
                 target_direction=want)
    plain = refine(hand, t, p, beta, far, rd, pts, nrm, only('dir', weight=0.0, w_contact=0.0))
    assert torch.equal(off.pose, plain.pose) and float(angle(plain).min()) > 10.0
    assert float(turned.losses['dir'].max()) < 0.01 and float(plain.losses['dir'].abs().max()) == 0.0
    with pytest.raises(ValueError, match='target_direction'):
        refine(hand, t, p, beta, far, rd, pts, nrm, target_direction=torch.zeros(4, 3))
