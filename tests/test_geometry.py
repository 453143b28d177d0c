"""Geometry core: signed distances, profiles, normals, downsampling, cleaning, grid SDF."""

import numpy as np
import pytest
import torch

from dcgrasp_ros.core import geometry as g


def sphere_cloud(n, radius=0.05, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * radius, u


def box_cloud(n, half=(0.04, 0.03, 0.02), seed=0):
    rng = np.random.default_rng(seed)
    half = np.asarray(half)
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]] * 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    pts = rng.uniform(-1, 1, size=(n, 3)) * half
    nrm = np.zeros((n, 3))
    axis = face % 3
    sign = np.where(face < 3, 1.0, -1.0)
    pts[np.arange(n), axis] = sign * half[axis]
    nrm[np.arange(n), axis] = sign
    return pts, nrm


def torus_cloud(n, major=0.05, minor=0.02, seed=0):
    rng = np.random.default_rng(seed)
    # rejection sampling for a uniform-area distribution
    u = rng.uniform(0, 2 * np.pi, size=4 * n)
    v = rng.uniform(0, 2 * np.pi, size=4 * n)
    keep = rng.uniform(0, 1, size=4 * n) < (major + minor * np.cos(v)) / (major + minor)
    u, v = u[keep][:n], v[keep][:n]
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    centre = np.stack([major * np.cos(u), major * np.sin(u), np.zeros_like(u)], axis=1)
    return centre + minor * nrm, nrm


# ---------------------------------------------------------------- signed distance
def test_signed_distance_sphere_known_values():
    pts, nrm = sphere_cloud(20000, radius=0.05)
    pts_t = torch.tensor(pts, dtype=torch.float32)
    nrm_t = torch.tensor(nrm, dtype=torch.float32)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(2, 300, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    radii = rng.uniform(0.03, 0.08, size=(2, 300, 1))
    query = torch.tensor(dirs * radii, dtype=torch.float32)            # (2, 300, 3)
    dist, idx = g.signed_distance(query, pts_t, nrm_t)
    expected = torch.tensor(radii[..., 0] - 0.05, dtype=torch.float32)
    assert dist.shape == (2, 300) and idx.shape == (2, 300) and idx.dtype == torch.long
    # dense sphere: error bounded by the sampling spacing (second order)
    assert torch.allclose(dist, expected, atol=1.5e-3)
    assert bool((dist[expected < -2e-3] < 0).all()) and bool((dist[expected > 2e-3] > 0).all())


def test_signed_distance_matches_brute_force_and_shared_vs_batched():
    gen = torch.Generator().manual_seed(0)
    pts = torch.randn(2, 500, 3, generator=gen)
    nrm = torch.nn.functional.normalize(torch.randn(2, 500, 3, generator=gen), dim=-1)
    q = torch.randn(2, 3000, 3, generator=gen)
    dist, idx = g.signed_distance(q, pts, nrm)
    ref_idx = torch.cdist(q, pts).argmin(-1)
    assert torch.equal(idx, ref_idx)
    # shared (P, 3) cloud equals the batched one
    d0, _ = g.signed_distance(q, pts[0], nrm[0])
    d1, _ = g.signed_distance(q, pts[0].expand(2, -1, -1), nrm[0].expand(2, -1, -1))
    assert torch.allclose(d0, d1)
    # unbatched query
    d2, i2 = g.signed_distance(q[0], pts[0], nrm[0])
    assert d2.shape == (3000,) and torch.allclose(d2, d0[0])


def test_nearest_neighbor_kdtree_path_equals_the_pairwise_one():
    """From 2^20 query-point pairs on the CPU a k-d tree answers (the BPS encoding's size):
    the same nearest points and squared distances as the pairwise computation."""
    from dcgrasp_ros.core.geometry import distance
    gen = torch.Generator().manual_seed(3)
    pts = torch.randn(2, 2048, 3, generator=gen) * 0.05
    q = torch.randn(2, 4096, 3, generator=gen) * 0.08
    assert q.shape[1] * pts.shape[1] >= distance._KDTREE_MIN_PAIRS
    idx, d2 = g.nearest_neighbor(q, pts)
    ref = torch.cdist(q.double(), pts.double())
    assert torch.equal(idx, ref.argmin(-1))
    assert torch.allclose(d2.double(), ref.min(-1).values ** 2, atol=1e-9)
    small_idx, small_d2 = g.nearest_neighbor(q[:, :200], pts)          # the pairwise path
    assert torch.equal(small_idx, idx[:, :200]) and torch.allclose(small_d2, d2[:, :200], atol=1e-7)


def test_signed_distance_gradcheck_float64():
    gen = torch.Generator().manual_seed(3)
    pts = torch.randn(2, 12, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    nrm = torch.nn.functional.normalize(torch.randn(2, 12, 3, generator=gen, dtype=torch.float64), dim=-1)
    nrm.requires_grad_(True)
    q = torch.randn(2, 6, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b, c: g.signed_distance(a, b, c)[0], (q, pts, nrm),
                                    eps=1e-6, atol=1e-5)
    root = torch.randn(2, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r, p: g.root_distance(r, p), (root, pts), eps=1e-6, atol=1e-5)


def test_signed_distance_bad_input():
    pts = torch.randn(100, 3)
    with pytest.raises(ValueError, match='query'):
        g.signed_distance(torch.randn(2, 5, 2), pts, pts)
    with pytest.raises(ValueError, match='non-finite'):
        g.signed_distance(torch.full((1, 5, 3), float('nan')), pts, pts)
    with pytest.raises(ValueError, match='batch size'):
        g.signed_distance(torch.randn(2, 5, 3), torch.randn(3, 100, 3), torch.randn(3, 100, 3))
    with pytest.raises(ValueError, match='empty'):
        g.signed_distance(torch.randn(1, 5, 3), torch.zeros(0, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match='torch.Tensor'):
        g.signed_distance(np.zeros((1, 5, 3)), pts, pts)


def test_distance_profile_and_root_distance():
    pts, nrm = sphere_cloud(5000, radius=0.05)
    pts_t = torch.tensor(pts, dtype=torch.float32)
    nrm_t = torch.tensor(nrm, dtype=torch.float32)
    verts = torch.tensor([[[0.07, 0, 0], [0, 0.04, 0], [0, 0, 0.2]]], dtype=torch.float32)
    prof = g.distance_profile(verts, torch.tensor([2, 0]), pts_t, nrm_t)
    assert prof.shape == (1, 2)
    assert torch.allclose(prof, torch.tensor([[0.15, 0.02]]), atol=2e-3)
    r = g.root_distance(torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]), pts_t)
    assert torch.allclose(r, torch.tensor([0.05, 0.05]), atol=2e-3)
    with pytest.raises(ValueError, match='profile_ids'):
        g.distance_profile(verts, torch.tensor([5]), pts_t, nrm_t)


# ---------------------------------------------------------------- normals
@pytest.mark.parametrize('shape', ['sphere', 'box', 'torus', 'slab'])
def test_estimate_normals_analytic(shape):
    if shape == 'sphere':
        pts, ref = sphere_cloud(2048)
    elif shape == 'box':
        pts, ref = box_cloud(3000)
    elif shape == 'torus':
        pts, ref = torus_cloud(3000)
    else:   # smartphone-like thin slab: orientation must not leak across the 8 mm wall
        pts, ref = box_cloud(2048, half=(0.075, 0.036, 0.004))
    est = g.estimate_normals(pts, k=16)
    cos = (est * ref).sum(1)
    assert est.shape == pts.shape
    assert np.allclose(np.linalg.norm(est, axis=1), 1.0, atol=1e-5)
    # the slab's 8 mm rim is a few points wide, so PCA blends across its edges there
    assert np.abs(cos).mean() > (0.9 if shape == 'slab' else 0.95)
    assert (cos > 0).mean() > 0.97, f'{shape}: only {(cos > 0).mean():.3f} oriented outward'


def test_estimate_normals_viewpoint():
    pts, ref = sphere_cloud(2048)
    front = pts[pts[:, 2] > 0.01]                      # a single view from +z
    est = g.estimate_normals(front, viewpoint=np.array([0.0, 0.0, 1.0]))
    assert (est[:, 2] > 0).mean() > 0.97


# ---------------------------------------------------------------- downsampling
def test_downsample_fps_bounds_determinism_and_coverage():
    pts, nrm = sphere_cloud(10000)
    a, an = g.downsample(pts, nrm, 500, method='fps', generator=np.random.default_rng(7))
    b, bn = g.downsample(pts, nrm, 500, method='fps', generator=np.random.default_rng(7))
    assert a.shape == (500, 3) and an.shape == (500, 3)
    assert np.array_equal(a, b) and np.array_equal(an, bn)
    # real points with their own normals
    assert np.allclose(np.linalg.norm(an, axis=1), 1) and np.allclose(a / 0.05, an, atol=1e-6)
    # FPS covers the sphere: every original point lies near a sample
    from scipy.spatial import cKDTree
    cover, _ = cKDTree(a).query(pts)
    assert cover.max() < 0.012
    # torch generator and torch tensors are accepted and returned
    t, tn = g.downsample(torch.tensor(pts), None, 100, generator=torch.Generator().manual_seed(0))
    assert isinstance(t, torch.Tensor) and t.shape == (100, 3) and tn is None
    # small clouds come back unchanged
    s, _ = g.downsample(pts[:50], None, 100)
    assert np.array_equal(s, pts[:50].astype(s.dtype))


def test_downsample_voxel_bounds():
    pts, nrm = box_cloud(20000)
    v, vn = g.downsample(pts, nrm, 1000, method='voxel')
    assert 500 < v.shape[0] <= 1000 and vn.shape == v.shape
    with pytest.raises(ValueError, match='method'):
        g.downsample(pts, None, 10, method='random')
    with pytest.raises(ValueError, match='max_points'):
        g.downsample(pts, None, 0)


def test_downsample_million_points_spreads_real_points():
    """A 1 M point cloud goes through the voxel pre-reduction and FPS (about 2 s on one core):
    the result is 2048 distinct input points that cover the sphere evenly."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(0)
    big = rng.normal(size=(1_000_000, 3)).astype(np.float32)
    big /= np.linalg.norm(big, axis=1, keepdims=True)
    out, _ = g.downsample(big, None, 2048, method='fps', generator=rng)
    assert out.shape == (2048, 3) and len(np.unique(out, axis=0)) == 2048
    assert np.isin(out.view('V12'), big.view('V12')).all()              # real input points
    tree = cKDTree(out)
    cover, _ = tree.query(big[::50])
    assert cover.max() < 0.1        # 2048 even samples of the unit sphere: spacing ~0.08
    gap, _ = tree.query(out, k=2)
    assert gap[:, 1].min() > 0.03   # and no two samples crowd together


# ---------------------------------------------------------------- cleaning
def test_clean_cloud_drops_and_refuses():
    pts, nrm = sphere_cloud(100)
    pts[3] = np.nan
    nrm[5] = np.inf
    nrm[7] = 0.0
    p, n = g.clean_cloud(pts.astype(np.float32), nrm * 2.0)
    assert p.shape == (97, 3) and n.shape == (97, 3) and p.dtype == np.float32
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    tp, tn = g.clean_cloud(torch.tensor(pts), None)
    assert isinstance(tp, torch.Tensor) and tp.shape == (99, 3) and tn is None
    with pytest.raises(ValueError, match='at least 32'):
        g.clean_cloud(pts[:31])
    with pytest.raises(ValueError, match='all equal'):
        g.clean_cloud(np.ones((100, 3)))
    line = np.linspace(0, 1, 100)[:, None] * np.array([[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match='collinear'):
        g.clean_cloud(line + 1e-9 * np.random.default_rng(0).normal(size=line.shape))
    with pytest.raises(ValueError, match='shape'):
        g.clean_cloud(np.zeros((100, 2)))
    with pytest.raises(ValueError, match='empty'):
        g.clean_cloud(np.zeros((0, 3)))
    plane = np.random.default_rng(0).uniform(size=(100, 3)) * np.array([1.0, 1.0, 0.0])
    assert g.clean_cloud(plane)[0].shape == (100, 3)      # planar clouds are accepted


def test_vertex_normals_one_rule_for_numpy_and_torch():
    # a closed tetrahedron, faces wound counter-clockwise from outside
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    n_np = g.vertex_normals(v, f)
    assert n_np.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(n_np, axis=1), 1.0, atol=1e-12)
    # outward: every normal points away from the centroid
    assert ((n_np * (v - v.mean(0))).sum(1) > 0).all()
    np.testing.assert_allclose(n_np[0], -np.ones(3) / np.sqrt(3), atol=1e-12)
    # torch, batched, with torch faces: the same numbers, and gradients flow
    vt = torch.tensor(np.stack([v, 2 * v + 1]), requires_grad=True)
    n_t = g.vertex_normals(vt, torch.as_tensor(f))
    assert n_t.shape == (2, 4, 3)
    np.testing.assert_allclose(n_t[0].detach().numpy(), n_np, atol=1e-12)
    np.testing.assert_allclose(n_t[1].detach().numpy(), n_np, atol=1e-12)   # scale/shift invariant
    np.testing.assert_allclose(g.vertex_normals(vt.detach().numpy(), f), n_t.detach().numpy(),
                               atol=1e-12)
    n_t.sum().backward()
    assert torch.isfinite(vt.grad).all()
    # a vertex on no face gets the zero vector, not NaN
    n_free = g.vertex_normals(np.vstack([v, [[5.0, 5.0, 5.0]]]), f)
    assert np.array_equal(n_free[4], np.zeros(3))


# ---------------------------------------------------------------- big clouds (issue 13)
def _fps_reference(points, num, start):
    """Farthest point sampling written plainly (the definition), float64."""
    pts = np.asarray(points, dtype=np.float64)
    best = np.full(len(pts), np.inf)
    out = [start]
    for _ in range(num - 1):
        d = ((pts - pts[out[-1]]) ** 2).sum(axis=1)
        best = np.minimum(best, d)
        out.append(int(best.argmax()))
    return np.array(out)


@pytest.mark.parametrize('n,num', [(300, 64), (5000, 700)])
def test_farthest_point_indices_match_the_definition(n, num):
    pts, _ = box_cloud(n, seed=n)
    got = g.farthest_point_indices(pts.astype(np.float32), num, start=7)
    assert np.array_equal(got, _fps_reference(pts.astype(np.float32), num, 7))


def test_farthest_point_sampling_over_its_radius_table_matches_the_definition(monkeypatch):
    """After ``P // 16`` samples FPS updates only the points within the largest remaining
    distance (its radius table): the samples stay those of the definition, bit for bit, on a
    box, on a cloud where every point is there three times (zero distances), and on a dense
    cluster beside a sparse cloud (where the bound on its pairs refuses the table)."""
    from dcgrasp_ros.core.geometry import cloud as gc
    built = []
    real = gc._fps_radius_table
    monkeypatch.setattr(gc, '_fps_radius_table',
                        lambda *a: built.append(real(*a)) or built[-1])
    rng = np.random.default_rng(5)
    box, _ = box_cloud(4096, seed=2)
    triple = np.repeat(rng.normal(size=(1400, 3)) * 0.05, 3, axis=0)
    cluster = np.concatenate([rng.normal(size=(3000, 3)) * 1e-4, rng.normal(size=(1200, 3)) * 0.1])
    tables = []
    for pts, num in ((box, 2048), (triple.astype(np.float32), 2000), (cluster, 1500)):
        built.clear()
        got = g.farthest_point_indices(pts, num, start=11)
        assert np.array_equal(got, _fps_reference(pts, num, 11))
        tables.append([t is not None for t in built])
    assert tables == [[True],                     # the box: the table from P // 16 samples on
                      [False, True],              # triples: refused at first, used from 2 P // 16
                      [False, False, False]]      # the cluster's pairs: refused each time
    copies = np.repeat(rng.normal(size=(64, 3)), 32, axis=0)        # all sampled after 64
    assert np.array_equal(g.farthest_point_indices(copies, 1024, start=3),
                          _fps_reference(copies, 1024, 3))


def test_smallest_eigenpairs_sym3_agree_with_eigh():
    """The closed-form 3 x 3 eigen solution of the normals' PCA against ``np.linalg.eigh`` on
    neighbourhoods of a noisy box, and on the degenerate scatters (a line, an exact plane,
    a round blob, all points equal) where it hands over to ``eigh``."""
    from dcgrasp_ros.core.geometry.cloud import smallest_eigenpairs_sym3
    rng = np.random.default_rng(3)
    pts, _ = box_cloud(3000, seed=1)
    pts = pts + rng.normal(scale=5e-4, size=pts.shape)
    nbr = g.neighbour_indices(pts, 16)
    neigh = pts[nbr] - pts[nbr].mean(axis=1, keepdims=True)           # (P, 17, 3)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    odd = np.zeros((4, 17, 3))
    odd[0, :, 0] = rng.normal(size=17)                                 # a line
    odd[1, :, :2] = rng.normal(size=(17, 2))                           # an exact plane
    odd[2] = rng.normal(size=(17, 3))                                  # a round blob
    odd = (odd @ rot.T) * 0.01                                         # [3]: all zero
    neigh = np.concatenate([neigh, odd - odd.mean(axis=1, keepdims=True)])
    cov = np.matmul(neigh.transpose(0, 2, 1), neigh)
    vals, vec = smallest_eigenpairs_sym3(cov)
    w, v = np.linalg.eigh(cov)
    scale = w[:, 2:].max()
    assert np.abs(vals - w).max() < 1e-12 * scale
    assert np.allclose(np.linalg.norm(vec, axis=1), 1.0)
    residual = np.einsum('pij,pj->pi', cov, vec) - vals[:, :1] * vec
    assert np.abs(residual).max() < 1e-12 * scale                      # an eigenvector
    plane_like = w[:, 1] > 1e-3 * w[:, 2]                              # normal defined
    assert np.abs((vec * v[:, :, 0]).sum(axis=1))[plane_like].min() > 1.0 - 1e-12
    assert abs(vec[-3] @ rot[:, 2]) > 1.0 - 1e-12                      # the plane's normal


def test_clean_cloud_organised_rows_and_partial_nan():
    """(H, W, 3) input is flattened row-major; a row with any NaN is dropped, also when its
    other coordinates are finite and far (not refused: the row is not a point)."""
    pts, nrm = sphere_cloud(6 * 40)
    grid = pts.reshape(6, 40, 3).astype(np.float32)
    grid[0, :5] = np.nan                                 # holes: whole pixels
    grid[2, 3, 1] = np.nan                               # one coordinate missing
    grid[3, 4] = (np.nan, 5e3, 1.0)                      # far x... but not a point
    p, n = g.clean_cloud(grid, nrm.reshape(6, 40, 3))
    flat = grid.reshape(-1, 3)
    keep = np.isfinite(flat).all(axis=1)
    assert p.dtype == np.float32 and np.array_equal(p, flat[keep])
    assert np.allclose(n, nrm[keep]) and keep.sum() == 240 - 7
    far = pts.copy()
    far[3] = (2e3, 0.0, 0.0)
    with pytest.raises(ValueError, match='1 of 240 finite points have a coordinate beyond'):
        g.clean_cloud(far)
    with pytest.raises(ValueError, match='shape'):
        g.clean_cloud(np.zeros((4, 5, 2)))


def test_clean_cloud_refuses_a_big_collinear_cloud():
    t = np.random.default_rng(1).uniform(size=(300_000, 1))
    line = (t * np.array([[0.1, 0.2, 0.05]])).astype(np.float32) + 0.3
    with pytest.raises(ValueError, match='collinear'):
        g.clean_cloud(line)
    line[:, 2] += np.random.default_rng(2).uniform(size=300_000).astype(np.float32) * 0.02
    assert g.clean_cloud(line)[0].shape == (300_000, 3)    # a strip is a plane: accepted


def test_presample_indices_bound_and_even_cover():
    from scipy.spatial import cKDTree
    from dcgrasp_ros.core.geometry.cloud import presample_indices
    pts, _ = sphere_cloud(200_000, seed=3)
    idx = presample_indices(pts, 4096)
    assert 0.85 * 4096 <= len(idx) <= 4096
    assert np.array_equal(idx, np.unique(idx))                          # sorted, distinct rows
    assert np.array_equal(idx, presample_indices(pts, 4096))            # deterministic
    gap = cKDTree(pts[idx]).query(pts)[0].max()
    rand = np.random.default_rng(0).choice(len(pts), len(idx), replace=False)
    assert gap < 0.8 * cKDTree(pts[rand]).query(pts)[0].max()         # evener than random
    assert gap < 2.0 * np.sqrt(4 * np.pi * 0.05 ** 2 / len(idx))        # about one spacing
    assert np.array_equal(presample_indices(pts[:100], 4096), np.arange(100))
    with pytest.raises(ValueError, match='target'):
        presample_indices(pts, 8)


def test_estimate_normals_with_a_denser_support():
    """Normals at sparse points with PCA neighbourhoods in the dense cloud they came from:
    outward and as close to the truth as normals estimated on the dense cloud itself."""
    dense, truth = sphere_cloud(8000, seed=4)
    idx = g.farthest_point_indices(dense, 1000, start=0)
    est = g.estimate_normals(dense[idx], support=dense)
    assert (est * truth[idx]).sum(axis=1).min() > 0.98          # outward, within 11 degrees
    err_support = np.abs(1 - (est * truth[idx]).sum(axis=1)).mean()
    err_dense = np.abs(1 - (g.estimate_normals(dense)[idx] * truth[idx]).sum(axis=1)).mean()
    assert err_support <= 1.05 * err_dense                      # the same neighbourhoods
    with pytest.raises(ValueError, match='support'):
        g.estimate_normals(dense[idx], support=dense[:500])


def _noisy_depth_view_of_a_plane(sigma, seed=0):
    """A tilted wall 0.5 m in front of a camera at the origin, seen as a 60 x 60 depth image
    (rays through a grid), with Gaussian depth noise ``sigma`` along each ray: (points (P, 3),
    unit rays (P, 3), the wall's unit normal, its offset d of <n, p> = d)."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(-0.08, 0.08, 60), np.linspace(-0.08, 0.08, 60))
    ray = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    n = np.array([np.sin(0.4), 0.0, -np.cos(0.4)])                  # faces the camera, 23 deg
    d = -0.5 * np.cos(0.4)
    t = d / (ray @ n) + rng.normal(0.0, sigma, ray.shape[0])        # depth along the ray
    return ray * t[:, None], ray, n, d


def test_denoise_along_rays_moves_noisy_depths_onto_the_surface_along_their_rays():
    """Depth noise lies along the view ray: the smoothed points stay on their own rays (the
    pixel grid is kept) and end much closer to the true wall."""
    pts, ray, n, d = _noisy_depth_view_of_a_plane(0.003)
    out = g.denoise_along_rays(pts, np.zeros(3))
    before = np.sqrt(np.mean((pts @ n - d) ** 2))
    after = np.sqrt(np.mean((out @ n - d) ** 2))
    assert after < 0.5 * before, (before, after)              # 2.8 -> 1.3 mm
    np.testing.assert_allclose(out / np.linalg.norm(out, axis=1, keepdims=True), ray, atol=1e-9)
    assert np.abs(np.linalg.norm(out - pts, axis=1)).max() <= 0.01 + 1e-12   # max_move_m
    np.testing.assert_array_equal(g.denoise_along_rays(pts, np.zeros(3), iterations=0), pts)


def test_denoise_along_rays_leaves_a_wire_and_refuses_bad_input():
    """A neighbourhood that is nearly a line has no plane to move onto: a thin wire's points
    stay where they are. A bad k or a non-finite cloud is refused, naming it."""
    rng = np.random.default_rng(1)
    wire = np.stack([np.linspace(-0.05, 0.05, 200), np.zeros(200), np.full(200, 0.5)], axis=1)
    wire += rng.normal(0.0, 1e-4, wire.shape)
    np.testing.assert_array_equal(g.denoise_along_rays(wire, np.zeros(3)), wire)
    with pytest.raises(ValueError, match='k must be'):
        g.denoise_along_rays(wire, np.zeros(3), k=2)
    wire[3, 1] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        g.denoise_along_rays(wire, np.zeros(3))


def test_estimate_normals_and_the_smoothing_share_one_neighbour_search():
    """Neighbour indices passed in are used as they are: those of the points themselves give
    the same normals and the same smoothing as the functions' own k-d tree search; a table of
    the wrong shape is refused."""
    pts, _, _, _ = _noisy_depth_view_of_a_plane(0.0015)
    nbr = g.neighbour_indices(pts, 16)
    assert nbr.shape == (pts.shape[0], 17) and (nbr[:, 0] == np.arange(pts.shape[0])).all()
    np.testing.assert_array_equal(g.estimate_normals(pts, viewpoint=np.zeros(3), neighbours=nbr),
                                  g.estimate_normals(pts, viewpoint=np.zeros(3)))
    np.testing.assert_array_equal(g.denoise_along_rays(pts, np.zeros(3), neighbours=nbr),
                                  g.denoise_along_rays(pts, np.zeros(3)))
    with pytest.raises(ValueError, match='neighbours must have shape'):
        g.estimate_normals(pts, neighbours=nbr[:, :5])
    with pytest.raises(ValueError, match='neighbours must have shape'):
        g.denoise_along_rays(pts, np.zeros(3), neighbours=nbr[:, :5])
