"""What a single view tells about space (``geometry.visibility``): free space, the observed
surface, unknown space, and the plausible thickness behind the observed surface."""
import numpy as np
import pytest

from dcgrasp_ros.core.geometry.visibility import ViewRays, centre_depth
from shapes import fibonacci_sphere

VIEW = np.array([0.5, 0.0, 0.0])        # the sensor on +x, 0.5 m from the sphere's centre
R = 0.04


def front_half(n=4000):
    """The sphere's points the sensor sees (their normal faces it) and their normals."""
    pts, nrm = fibonacci_sphere(n, R)
    seen = ((VIEW - pts) * nrm).sum(1) > 0.05 * np.linalg.norm(VIEW - pts, axis=1)
    return pts[seen], nrm[seen]


@pytest.fixture(scope='module')
def rays():
    return ViewRays(front_half()[0], VIEW)


def test_free_observed_and_unknown_space(rays):
    q = np.array([[0.2, 0.0, 0.0],          # between the sensor and the surface: free
                  [R - 0.001, 0.0, 0.0],    # on the observed surface
                  [0.0, 0.0, 0.0],          # the centre: behind the surface, unknown
                  [0.0, 0.0, 0.1]])         # beside the silhouette: free
    hit, t = rays.depth_behind(q)
    assert hit.tolist() == [True, True, True, False]
    assert t[0] < -0.1 and abs(t[1]) < 0.003 and abs(t[2] - R) < 0.003
    assert rays.free(q).tolist() == [True, False, False, True]
    assert rays.unknown(q).tolist() == [False, False, True, False]


def test_plausible_thickness_and_hidden_depth(rays):
    """The sphere mirrored about its centre plane: about 2 R thick on the axis, the centre
    R deep, nothing inside beyond the plausible back."""
    hit, front, thick = rays.lookup(np.array([[0.0, 0.0, 0.0]]))
    assert hit[0] and abs(thick[0] - 2 * R) < 0.006, thick
    depth = rays.hidden_depth(np.array([[0.0, 0.0, 0.0], [-R + 0.002, 0.0, 0.0],
                                        [-R - 0.02, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    assert abs(depth[0] - R) < 0.006 and depth[1] < 0.008, depth
    assert depth[2] == 0.0 and depth[3] == 0.0


def test_centre_depth_of_a_cylinder_and_a_flat_face():
    """Circles fitted to horizontal slices find a cylinder's axis from its visible front half;
    a flat face seen face-on gives its own depth (a thin slab)."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.45 * np.pi, 0.45 * np.pi, 3000)        # the front half, towards +x
    z = rng.uniform(-0.05, 0.05, 3000)
    cyl = np.stack([0.03 * np.cos(a), 0.03 * np.sin(a), z], 1)
    rays = ViewRays(cyl, VIEW, support_plane=[0.0, 0.0, 1.0, 0.06])
    assert abs(rays.mirror_offset - 0.0) < 0.004, rays.mirror_offset   # <p, -x> of the axis
    face = np.stack([np.full(3000, 0.02), rng.uniform(-0.05, 0.05, 3000), z], 1)
    flat = ViewRays(face, VIEW, support_plane=[0.0, 0.0, 1.0, 0.06])
    assert abs(centre_depth(flat, face, flat.mirror_normal) - (-0.02)) < 0.002


def test_centre_depth_weights_slices_by_their_points_whatever_their_order():
    """The median over the slices counts each slice by its number of points: a cylinder's
    lower two thirds (axis at x = 0) outweigh a narrower upper third whose axis is 2 cm nearer
    the sensor, in whatever order the cloud lists its points (a depth camera's rows)."""
    rng = np.random.default_rng(1)

    def half_cylinder(n, radius, axis_x, z_lo, z_hi):
        a = rng.uniform(-0.45 * np.pi, 0.45 * np.pi, n)
        return np.stack([axis_x + radius * np.cos(a), radius * np.sin(a), rng.uniform(z_lo, z_hi, n)], 1)

    cloud = np.concatenate([half_cylinder(2000, 0.03, 0.0, -0.05, 0.0),
                            half_cylinder(1000, 0.015, 0.02, 0.0, 0.025)])
    for pts in (cloud, cloud[::-1], cloud[rng.permutation(len(cloud))]):
        rays = ViewRays(pts, VIEW, support_plane=[0.0, 0.0, 1.0, 0.06])
        assert abs(rays.mirror_offset - 0.0) < 0.004, rays.mirror_offset


def test_table_ends_the_rays():
    """With a support plane, no ray is plausibly inside the object below the table; without
    it, rays near the bottom go on to the mirrored back."""
    pts, _ = front_half()
    table = np.array([0.0, 0.0, 1.0, 0.01])                    # z = -0.01, normal up
    above = pts[pts[:, 2] > -0.01]
    eye = VIEW + np.array([0.0, 0.0, 0.3])
    q = above[above[:, 2] < 0.0] * 0.99                       # just behind the lower front
    for plane, below in ((table, False), (None, True)):
        rays = ViewRays(above, eye, support_plane=plane, min_thickness_m=1e-4)
        hit, front, thick = rays.lookup(q)
        u = (q - eye) / np.linalg.norm(q - eye, axis=1, keepdims=True)
        end = eye + (front + thick)[:, None] * u
        assert hit.all()
        assert bool((end[:, 2] < -0.0101).any()) == below, end[:, 2].min()


def test_input_validation():
    pts, _ = front_half()
    with pytest.raises(ValueError, match='viewpoint'):
        ViewRays(pts, [0.0, 0.0])
    with pytest.raises(ValueError, match='at least 8'):
        ViewRays(pts[:3], VIEW)
    with pytest.raises(ValueError, match='coincides'):
        ViewRays(pts, pts[0])
    with pytest.raises(ValueError, match='thickness'):
        ViewRays(pts, VIEW, min_thickness_m=0.2, max_thickness_m=0.1)


def cylinder_front(n=3000, seed=0):
    """The front half of a cylinder (radius 3 cm, axis z through the origin) seen from +x, and
    its outward normals."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.45 * np.pi, 0.45 * np.pi, n)
    z = rng.uniform(-0.05, 0.05, n)
    return (np.stack([0.03 * np.cos(a), 0.03 * np.sin(a), z], 1),
            np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1))


def test_centre_depth_of_a_sphere_seen_from_above():
    """A camera looking down at 45 deg on a sphere resting on a table: the slices follow the
    table normal, not the tilted image vertical, so the centre's depth along the horizontal
    mirror normal is the sphere's (the image-vertical slices put it 1.6-3.1 cm too deep on
    the evaluation apple)."""
    view = np.array([0.35, 0.0, 0.35])                         # 45 deg above, on +x
    pts, nrm = fibonacci_sphere(6000, R)
    seen = ((view - pts) * nrm).sum(1) > 0.05 * np.linalg.norm(view - pts, axis=1)
    table = [0.0, 0.0, 1.0, R]                                 # the sphere rests on z = -R
    rays = ViewRays(pts[seen], view, support_plane=table)
    np.testing.assert_allclose(rays.mirror_normal, [-1.0, 0.0, 0.0], atol=0.05)
    assert abs(rays.mirror_offset - 0.0) < 0.003, rays.mirror_offset
    back, _ = rays.back_surface(nrm[seen])
    assert len(back) > 0.3 * seen.sum()                        # the hidden back is completed
    assert np.percentile(np.abs(np.linalg.norm(back, axis=1) - R), 90) < 0.006


def test_back_surface_completes_a_cylinder_seen_from_one_side():
    """The mirrored front is the hidden half of the cylinder, normals outward; a margin moves
    it further from the sensor (thicker, never thinner)."""
    pts, nrm = cylinder_front()
    rays = ViewRays(pts, VIEW, support_plane=[0.0, 0.0, 1.0, 0.06])
    back, back_n = rays.back_surface(nrm)
    assert len(back) > 0.5 * len(pts)
    assert (back[:, 0] < 0.004).all()                                  # behind the axis
    radial = np.linalg.norm(back[:, :2], axis=1)
    assert abs(np.median(radial) - 0.03) < 0.003, np.median(radial)
    assert ((back_n[:, :2] * back[:, :2]).sum(1) > 0).all()            # outward, away from +x
    np.testing.assert_allclose(np.linalg.norm(back_n, axis=1), 1.0, atol=1e-9)
    thick, _ = rays.back_surface(nrm, margin_m=0.003)
    assert np.median(thick[:, 0]) < np.median(back[:, 0]) - 0.004     # 2 x 3 mm further back
    with pytest.raises(ValueError, match='margin_m'):
        rays.back_surface(nrm, margin_m=-0.001)


def test_a_translated_view_answers_the_same_in_the_new_frame():
    pts, _ = cylinder_front()
    rays = ViewRays(pts, VIEW, support_plane=[0.0, 0.0, 1.0, 0.06])
    t = np.array([0.1, -0.2, 0.3])
    moved = rays.translated(t)
    q = np.array([[0.2, 0.0, 0.0], [0.029, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.1],
                  [-0.025, 0.0, -0.055], [0.0, 0.01, -0.07]])
    for a, b in zip(rays.lookup(q), moved.lookup(q + t)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(rays.hidden_depth(q), moved.hidden_depth(q + t), atol=1e-12)
    np.testing.assert_allclose(moved.back_points, rays.back_points + t)
    np.testing.assert_array_equal(rays.nearest_back(q), moved.nearest_back(q + t))
    assert abs(moved.plane @ np.r_[q[0] + t, 1.0] - rays.plane @ np.r_[q[0], 1.0]) < 1e-12
    np.testing.assert_array_equal(rays.points, pts)                  # the original unchanged


@pytest.mark.parametrize('name, elevation', [('torus', 25.0), ('apple', 40.0)])
def test_centre_depth_of_evaluation_objects_seen_by_the_virtual_camera(name, elevation):
    """The single-view protocol's camera on the table scene: the centre plane's depth is the
    object's (its bounding-box centre) within 3 mm. The apple from 40 deg was 16 mm too deep
    with image-vertical slices; the ring lying flat was 16 mm too shallow until only the
    slices' front envelope was fitted (the inside of its far wall, seen through the hole)."""
    from dcgrasp_ros.core.evaluation import single_view as sv
    cfg = sv.SingleViewConfig(objects=(name,))
    scene = sv.make_scene(cfg, name)
    view = next(v for v in cfg.conditions[0].views if v.elevation_deg == elevation)
    vi = sv.view_input(cfg, scene, view)
    rays = ViewRays(vi.points, vi.viewpoint, support_plane=vi.plane)
    to_input = np.linalg.inv(vi.to_object)
    centre = to_input[:3, :3] @ scene.cloud.mesh.bounds.mean(0) + to_input[:3, 3]
    assert abs(rays.mirror_offset - centre @ rays.mirror_normal) < 0.003, (rays.mirror_offset,
                                                                          centre @ rays.mirror_normal)
