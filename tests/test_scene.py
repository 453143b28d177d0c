"""The viewpoint of a request (issue 13, core.pipeline.scene): estimated normals face the sensor."""
import numpy as np
import pytest

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.pipeline.config import GraspRequest
from dcgrasp_ros.core.pipeline.scene import orient_towards, prepare_scene


def face_on_box_face(rng, n=1500, distance=0.5, sigma=0.0015):
    """A depth camera at the origin looking along +z at a 10 x 8 cm box face 0.5 m away."""
    xy = rng.uniform([-0.05, -0.04], [0.05, 0.04], size=(n, 2))
    z = distance + rng.normal(0.0, sigma, n)
    return np.c_[xy, z]


def test_a_face_on_box_face_gets_normals_pointing_to_the_camera():
    pts = face_on_box_face(np.random.default_rng(0))
    _, nrm, scene = prepare_scene(pts, None, GraspRequest(viewpoint=[0.0, 0.0, 0.0]), 0.005, 0)
    facing = ((np.zeros(3) - pts) * nrm).sum(1) > 0
    assert facing.all(), f'{(~facing).mean():.1%} of the normals point into the box'
    assert np.median(nrm[:, 2]) < -0.9                      # towards the camera: -z (noisy PCA)
    assert scene.plane is None and scene.mode == 'none'
    np.testing.assert_array_equal(scene.viewpoint, [0.0, 0.0, 0.0])


def test_without_a_viewpoint_the_face_has_no_known_side():
    """The case that failed silently: the divergence rule of estimate_normals has no inside to
    use on a flat patch, so its sign does not depend on where the camera is."""
    pts = face_on_box_face(np.random.default_rng(0))
    plain = geometry.estimate_normals(pts)
    shifted = geometry.estimate_normals(pts + [0.0, 0.0, -1.0])      # camera now "behind"
    assert abs(np.sign(np.median(plain[:, 2]))) == 1
    assert np.sign(np.median(plain[:, 2])) == np.sign(np.median(shifted[:, 2]))


def test_orient_towards_flips_only_the_normals_facing_away():
    """A normal pointing straight away from the sensor is flipped; one facing it is kept."""
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    nrm = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    out = orient_towards(pts, nrm, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(out, [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    np.testing.assert_array_equal(nrm[0], [0.0, 0.0, 1.0])          # input unchanged


def test_orient_towards_negates_a_reversed_oblique_normal_and_reflects_a_grazing_one():
    """A wall seen at 35 deg from its normal whose estimate points into it is negated (a
    reflection about the view ray would have left it 70 deg off); a normal facing away by only
    6 deg past grazing is reflected, so its tangential part is kept."""
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])              # ray to the sensor: -z
    a, g = np.radians(35.0), np.radians(6.0)
    true = np.array([np.sin(a), 0.0, -np.cos(a)])                     # faces the sensor
    grazing = np.array([np.cos(g), 0.0, np.sin(g)])                   # cos with the ray -0.10
    out = orient_towards(pts, np.stack([-true, grazing]), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(out[0], true, atol=1e-12)
    np.testing.assert_allclose(out[1], [np.cos(g), 0.0, -np.sin(g)], atol=1e-12)


def test_a_cylinder_seen_from_above_gets_its_normals_the_right_way():
    """The single-view protocol's can seen from 40 deg (the view whose minimum-spanning-tree
    orientation came out reversed on part of its wall): at most 5 % of the estimated normals
    point into the true mesh (19 % before the reversed ones were negated)."""
    from scipy.spatial import cKDTree

    from dcgrasp_ros.core.evaluation import single_view as sv
    cfg = sv.SingleViewConfig(objects=('can',))
    scene = sv.make_scene(cfg, 'can')
    view = sv.view_input(cfg, scene, sv.ViewSpec(40.0))
    req = GraspRequest(viewpoint=[0.0, 0.0, 0.0], support_plane=view.plane)
    pts, nrm, _ = prepare_scene(view.points, None, req, 0.005, 0)
    mesh = scene.cloud.mesh
    surface, face = mesh.sample(50000, return_index=True)
    _, j = cKDTree(surface).query(sv.apply(view.to_object, pts))
    true = mesh.face_normals[face][j] @ view.to_object[:3, :3]       # in the camera frame
    wrong = float(((nrm * true).sum(1) < 0).mean())
    assert wrong <= 0.05, wrong


def test_given_normals_are_kept_with_a_viewpoint():
    """A complete cloud with outward normals (its far side faces away from the sensor) is not
    turned inside out by a viewpoint."""
    rng = np.random.default_rng(1)
    n = rng.normal(size=(800, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pts = 0.04 * n + [0.0, 0.0, 0.5]
    _, nrm, _ = prepare_scene(pts, n, GraspRequest(viewpoint=[0.0, 0.0, 0.0]), 0.005, 0)
    np.testing.assert_allclose(nrm, n, atol=1e-12)


def test_the_request_checks_the_viewpoint():
    assert GraspRequest().viewpoint is None
    np.testing.assert_array_equal(GraspRequest(viewpoint=(0.1, 0.2, 0.3)).viewpoint, [0.1, 0.2, 0.3])
    for bad in ([0.0, 1.0], [np.nan, 0.0, 0.0], 'origin'):
        with pytest.raises(ValueError, match='GraspRequest.viewpoint'):
            GraspRequest(viewpoint=bad)


def test_node_viewpoint_modes():
    from dcgrasp_ros.params import build_settings
    assert build_settings({}).viewpoint_mode == 'frame_origin'
    np.testing.assert_array_equal(build_settings({}).default_viewpoint(), [0.0, 0.0, 0.0])
    assert build_settings({'viewpoint_mode': 'none'}).default_viewpoint() is None
    fixed = build_settings({'viewpoint_mode': 'fixed', 'viewpoint': [0.1, -0.2, 0.3]})
    np.testing.assert_array_equal(fixed.default_viewpoint(), [0.1, -0.2, 0.3])
    with pytest.raises(ValueError, match='viewpoint_mode'):
        build_settings({'viewpoint_mode': 'camera'})
    with pytest.raises(ValueError, match='viewpoint'):
        build_settings({'viewpoint': [1.0, 2.0]})


def front_of_a_can(rng, n=3000, radius=0.033, height=0.10, camera=(0.0, 0.0, 0.2)):
    """A can standing on the table z = 0 at x = 0.5 m, what a camera at ``camera`` sees of it
    (sigma 1.5 mm), and the full surface."""
    a = rng.uniform(0.0, 2.0 * np.pi, 8 * n)
    z = rng.uniform(0.0, height, 8 * n)
    full = np.stack([0.5 + radius * np.cos(a), radius * np.sin(a), z], 1)
    seen = ((np.asarray(camera) - full) * np.stack([np.cos(a), np.sin(a), 0 * a], 1)).sum(1) > 0
    return full[seen][:n] + rng.normal(0.0, 0.0015, (n, 3)), full


def test_complete_view_adds_the_hidden_back_and_keeps_the_observed_view():
    from dataclasses import replace
    import torch
    from dcgrasp_ros.core.pipeline.scene import complete_view, scene_view
    camera = np.array([0.0, 0.0, 0.2])
    obs, _ = front_of_a_can(np.random.default_rng(0), camera=camera)
    req = GraspRequest(viewpoint=camera, support_plane=[0.0, 0.0, 1.0, 0.0])
    pts, nrm, scene = prepare_scene(obs, None, req, 0.005, 0)
    out, out_n, done = complete_view(pts, nrm, scene, 0.003)
    added = out[len(pts):]
    assert done.completed_points == len(added) > 0.3 * len(pts)
    np.testing.assert_array_equal(out[:len(pts)], pts)
    assert (added[:, 0] > 0.5).mean() > 0.95                        # behind the can's axis
    radial = np.linalg.norm(added[:, :2] - [0.5, 0.0], axis=1)
    assert abs(np.median(radial) - 0.033) < 0.006, np.median(radial)
    assert (((added - camera) * out_n[len(pts):]).sum(1) > 0).mean() > 0.95   # face away
    # the metrics' view is the observed one, moved into the pipeline's centred frame
    centre = 0.5 * (out.min(0) + out.max(0))
    view = scene_view(done, torch.as_tensor(out - centre), centre, None)
    np.testing.assert_allclose(view.points, pts - centre)
    np.testing.assert_allclose(view.viewpoint, camera - centre)
    # a complete cloud comes back as it is
    same = complete_view(pts, nrm, replace(scene, single_view=False), 0.003)
    assert same[0] is pts and same[2].rays is None


def test_completion_keeps_the_root_distance_of_a_camera_side_grasp():
    """Without the hidden back, fingers wrapping round the can lay behind its front shell and
    looked deep inside: the refinement threw the hand back towards the camera (issue 13). With
    the mirrored back the wrist stays nearer the requested 5 cm to the true can (12 grasps, the
    candidate pool off to compare the completion alone)."""
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline
    camera = np.array([0.0, 0.0, 0.2])
    obs, _ = front_of_a_can(np.random.default_rng(0), camera=camera)
    error = {}
    for mode in ('none', 'mirror'):
        pipe = GraspPipeline(PipelineConfig(view_completion=mode, candidate_pool=1, candidate_pool_table=1))
        errs = []
        for seed in (1, 2, 3):
            req = GraspRequest(direction=(1.0, 0.0, -0.3), root_distance=0.05, num_samples=4,
                               seed=seed, viewpoint=camera, support_plane=[0.0, 0.0, 1.0, 0.0])
            res = pipe.generate(obs, None, req)
            true_r = np.linalg.norm(res.root[:, :2] - [0.5, 0.0], axis=1) - 0.033
            errs.extend(np.abs(true_r - 0.05))
        error[mode] = float(np.median(errs))
    # median of 12: 1.6 vs 4.8 cm with the corpus-v1 weights, 2.2 vs 4.1 cm with corpus v2
    assert error['mirror'] < 0.025 and error['none'] > 0.035 and error['mirror'] < 0.6 * error['none'], error
    with pytest.raises(ValueError, match='view_completion'):
        PipelineConfig(view_completion='convex_hull')


def test_a_single_view_is_refined_with_its_own_steps_and_root_weight(monkeypatch):
    """A request with a viewpoint is refined with ``single_view_iterations`` and
    ``single_view_w_root`` (issue 13: its wrists ended too far from the object); a complete
    cloud, and a warm-up's short run, keep ``iterations`` and ``w_root``."""
    from dcgrasp_ros.core.pipeline import grasp_pipeline
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    seen = []
    real = grasp_pipeline.refine

    def spy(*args, config, **kwargs):
        seen.append((config.iterations, config.w_root, kwargs.get('viewpoint') is not None))
        return real(*args, config=config, **kwargs)

    monkeypatch.setattr(grasp_pipeline, 'refine', spy)
    rcfg = RefinementConfig(iterations=3, w_root=6.0, single_view_iterations=5, single_view_w_root=12.0,
                            min_iterations=0)
    assert rcfg.for_single_view().iterations == 5 and rcfg.for_single_view().w_root == 12.0
    pipe = grasp_pipeline.GraspPipeline(PipelineConfig(refinement=rcfg, candidate_pool=1, candidate_pool_table=1))
    camera = np.array([0.0, 0.0, 0.2])
    obs, full = front_of_a_can(np.random.default_rng(0), camera=camera)
    req = dict(direction=(1.0, 0.0, -0.3), root_distance=0.05, num_samples=2, seed=1)
    pipe.generate(obs, None, GraspRequest(viewpoint=camera, **req))
    pipe.generate(full[:3000], None, GraspRequest(**req))
    pipe.generate(obs, None, GraspRequest(viewpoint=camera, **req), _refine_iterations=2)
    # (the first request is preceded by the pipeline's own warm-up, a short run)
    assert seen[-3:] == [(5, 12.0, True), (3, 6.0, False), (2, 6.0, True)], seen


def test_a_noisy_view_is_smoothed_along_its_rays_before_its_normals():
    """The single-view protocol's can from 40 deg with sigma 3 mm of depth noise: with the
    pipeline's two smoothing iterations its points lie much closer to the true mesh and fewer
    of their estimated normals point into it than without (1.99 -> 0.84 mm RMS, 4.4 -> 0.8 %
    wrong signs over the protocol's views)."""
    from scipy.spatial import cKDTree

    from dcgrasp_ros.core.evaluation import single_view as sv
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    cfg = sv.SingleViewConfig(objects=('can',))
    scene = sv.make_scene(cfg, 'can')
    view = sv.view_input(cfg, scene, sv.ViewSpec(40.0, noise_m=0.003))
    req = GraspRequest(viewpoint=[0.0, 0.0, 0.0], support_plane=view.plane)
    mesh = scene.cloud.mesh
    surface, face = mesh.sample(100000, return_index=True)
    tree = cKDTree(surface)
    rms, wrong = [], []
    for iterations in (0, PipelineConfig().view_denoise_iterations):
        pts, nrm, _ = prepare_scene(view.points, None, req, 0.005, 0, 2048, iterations)
        d, j = tree.query(sv.apply(view.to_object, pts))
        true = mesh.face_normals[face][j] @ view.to_object[:3, :3]   # in the camera frame
        rms.append(float(np.sqrt(np.mean(d ** 2))))
        wrong.append(float(((nrm * true).sum(1) < 0).mean()))
    assert rms[1] < 0.7 * rms[0], rms
    assert wrong[1] < wrong[0], wrong
