"""The virtual depth camera (core.geometry.camera): known answers."""
import numpy as np
import pytest
import trimesh

from dcgrasp_ros.core.geometry.camera import (Intrinsics, look_at, orbit_pose, plane_in_camera,
                                                render_view)


def _square(z, half=2.0):
    """A square of side 2*half in the plane z = const, facing -z (towards the origin)."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return trimesh.Trimesh(v, [[0, 2, 1], [0, 3, 2]], process=False)


def test_plane_at_known_depth_fills_the_image():
    view = render_view(_square(0.5), np.eye(4), np.random.default_rng(0), table_plane_world=None)
    intr = Intrinsics()
    assert view.organised.shape == (240, 320, 3)
    assert view.points.shape == (240 * 320, 3) and np.isfinite(view.organised).all()
    np.testing.assert_allclose(view.points[:, 2], 0.5, atol=1e-9)
    # the image corner's ray: x / z = (0.5 - W / 2) / f
    corner = view.organised[0, 0]
    assert corner[0] / corner[2] == pytest.approx((0.5 - 160) / intr.focal_px, rel=1e-9)
    assert corner[1] / corner[2] == pytest.approx((0.5 - 120) / intr.focal_px, rel=1e-9)
    # 60 deg horizontal field of view
    half = np.degrees(np.arctan(view.organised[120, -1, 0] / 0.5))
    assert 29.5 < half < 30.0


def test_nothing_behind_the_camera_and_holes_are_nan():
    view = render_view(_square(-0.5), np.eye(4), np.random.default_rng(0), table_plane_world=None)
    assert view.points.shape == (0, 3) and np.isnan(view.organised).all()
    small = render_view(_square(0.5, half=0.05), np.eye(4), np.random.default_rng(0), table_plane_world=None)
    hit = np.isfinite(small.organised[..., 2])
    assert 0 < hit.sum() < hit.size
    assert small.points.shape[0] == hit.sum()
    np.testing.assert_allclose(np.abs(small.points[:, :2]).max(), 0.05, atol=2e-3)


def test_sphere_shows_its_visible_hemisphere_only():
    r, centre = 0.05, np.array([0.0, 0.0, 0.05])
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    sphere.apply_translation(centre)
    pose = orbit_pose(centre, 0.5, 40.0, 30.0)
    view = render_view(sphere, pose, np.random.default_rng(0), table_plane_world=None)
    world = view.to_world(view.points)
    eye = pose[:3, 3]
    np.testing.assert_allclose(np.linalg.norm(world - centre, axis=1), r, atol=2e-4)
    # every return faces the camera: no point from the back side
    outward = (world - centre) / r
    to_eye = eye - world
    to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
    assert ((outward * to_eye).sum(1) > -1e-3).all()
    assert ((world - centre) @ ((eye - centre) / np.linalg.norm(eye - centre)) > 0).all()
    # the silhouette's area in pixels: a disc of angular radius asin(r / D)
    f = view.intrinsics.focal_px
    expected = np.pi * (f * np.tan(np.arcsin(r / 0.5))) ** 2
    assert view.points.shape[0] == pytest.approx(expected, rel=0.03)


def test_depth_noise_is_gaussian_along_the_ray():
    sigma = 0.003
    view = render_view(_square(0.5), np.eye(4), np.random.default_rng(1), noise_m=sigma, table_plane_world=None)
    rays = Intrinsics().rays().reshape(-1, 3)
    true_t = 0.5 / rays[:, 2]
    t = np.linalg.norm(view.points, axis=1)
    err = t - true_t
    n = err.size
    assert abs(err.mean()) < 4 * sigma / np.sqrt(n)
    assert err.std() == pytest.approx(sigma, rel=0.02)
    # the noise moves points along their own ray only
    np.testing.assert_allclose(np.cross(view.points / t[:, None], rays), 0.0, atol=1e-12)
    # and is reproducible from the generator
    again = render_view(_square(0.5), np.eye(4), np.random.default_rng(1), noise_m=sigma, table_plane_world=None)
    np.testing.assert_array_equal(again.points, view.points)


def test_table_occludes_and_leaves_a_share_of_points_around_the_object():
    box = trimesh.creation.box(extents=(0.06, 0.08, 0.10))
    box.apply_translation([0.0, 0.0, 0.05])                 # standing on z = 0
    pose = orbit_pose([0.0, 0.0, 0.05], 0.5, 40.0, 0.0)
    clean = render_view(box, pose, np.random.default_rng(0))
    assert not clean.is_table.any()
    view = render_view(box, pose, np.random.default_rng(0), table_fraction=0.05)
    n_obj = int((~view.is_table).sum())
    assert n_obj == clean.points.shape[0]
    assert view.is_table.sum() == round(0.05 * n_obj)
    h = view.points @ view.table_plane[:3] + view.table_plane[3]          # height above the table
    np.testing.assert_allclose(h[view.is_table], 0.0, atol=1e-9)
    assert (h[~view.is_table] > -1e-9).all()                             # nothing below the table
    world = view.to_world(view.points[view.is_table])
    assert (np.abs(world[:, 0]) <= 0.03 + 0.03 + 1e-9).all() and (np.abs(world[:, 1]) <= 0.04 + 0.03 + 1e-9).all()
    # the hidden faces of the box (bottom, back) give no points
    obj = view.to_world(view.points[~view.is_table])
    assert obj[:, 2].min() > -1e-9 and obj[:, 0].min() > -0.03 + 1e-6


def test_frames_and_plane():
    pose = look_at([0.5, 0.0, 0.3], [0.0, 0.0, 0.0])
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], -np.array([0.5, 0.0, 0.3]) / np.linalg.norm([0.5, 0.0, 0.3]))
    assert R[:, 1] @ [0.0, 0.0, 1.0] < 0                   # image y points down in the world
    assert R[:, 0] @ [0.0, 1.0, 0.0] > 0.99                # looking along -x, right is +y
    plane = plane_in_camera((0.0, 0.0, 1.0, 0.0), pose)
    assert plane[3] == pytest.approx(0.3)                  # the camera is 0.3 m above the table
    assert np.linalg.norm(plane[:3]) == pytest.approx(1.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='noise_m'):
        render_view(_square(0.5), np.eye(4), np.random.default_rng(0), noise_m=-1.0)
    with pytest.raises(ValueError, match='table_fraction'):
        render_view(_square(0.5), np.eye(4), np.random.default_rng(0), table_fraction=0.1, table_plane_world=None)
    with pytest.raises(ValueError, match='width'):
        Intrinsics(width=0)
    with pytest.raises(ValueError, match='elevation_deg'):
        orbit_pose([0, 0, 0], 0.5, 95.0, 0.0)
