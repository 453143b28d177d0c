"""Single-view renders of corpus objects (core/data/views.py): the points lie on the object in
its own frame, face-on views see the large face, and the codes are encoded as the pipeline
encodes a request cloud (FPS, bounding-box centre, BPS)."""
import numpy as np
import pytest
import trimesh

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.data.views import ViewConfig, encode_views, object_view_codes, render_object_views
from dcgrasp_ros.core.geometry import MeshDistance
from dcgrasp_ros.core.geometry.bps import BasisPointSet


@pytest.fixture(scope='module')
def slab():
    return trimesh.creation.box(extents=(0.02, 0.12, 0.08))            # thin along x


def test_view_points_lie_on_the_object_in_its_frame(slab):
    cfg = ViewConfig(num_views=3, face_on_views=1, noise_range_m=(0.0, 0.0), table_fraction_range=(0.0, 0.0))
    views = render_object_views(slab, np.random.default_rng(0), cfg)
    assert len(views) == 3
    dist = MeshDistance(slab)
    for v in views:
        assert v.shape[0] > 200
        assert np.abs(dist(v)[0]).max() < 1e-6
    # face-on: the camera looks along the thin axis, so nearly all points are on one large face
    x = views[2][:, 0]
    on_face = np.isclose(np.abs(x), 0.01, atol=1e-6)
    assert on_face.mean() > 0.9 and len(np.unique(np.sign(x[on_face]))) == 1
    # an elevated view of an upright object never sees its bottom face (it stands on the table)
    for v in views[:2]:
        assert not np.isclose(v[:, 2], -0.04, atol=1e-6).any()


def test_noise_and_table_leftovers(slab):
    cfg = ViewConfig(num_views=1, face_on_views=0, noise_range_m=(0.003, 0.003),
                     table_fraction_range=(0.05, 0.05))
    v = render_object_views(slab, np.random.default_rng(1), cfg)[0]
    d = np.abs(MeshDistance(slab)(v)[0])
    table = np.isclose(v[:, 2], -0.04, atol=0.012) & (d > 0.012)   # on the table plane, off the object
    assert 0.0 < table.mean() < 0.1
    assert 0.001 < np.median(d[~table]) < 0.006                      # sigma 3 mm along the ray


def test_codes_are_the_pipelines_encoding_and_views_reproducible(slab):
    bps = BasisPointSet(256)
    cfg = ViewConfig(num_views=2, face_on_views=1, max_points=128)
    codes, centres, valid = object_view_codes(slab, bps, np.random.default_rng(5), cfg)
    again = object_view_codes(slab, bps, np.random.default_rng(5), cfg)
    np.testing.assert_array_equal(codes, again[0])
    assert codes.shape == (2, 256) and centres.shape == (2, 3) and valid.all()
    views = render_object_views(slab, np.random.default_rng(5), cfg)
    rng = np.random.default_rng(7)
    c2, cen2, _ = encode_views(views, bps, 128, rng)
    pts, _ = geometry.downsample(views[0], None, 128, method='fps', generator=np.random.default_rng(7))
    c = 0.5 * (pts.min(0) + pts.max(0))
    np.testing.assert_allclose(cen2[0], c, atol=1e-6)
    np.testing.assert_allclose(c2[0], bps.encode((pts - c).astype(np.float32))[0].numpy(), atol=1e-6)


def test_empty_view_is_invalid_and_config_is_checked():
    codes, centres, valid = encode_views([np.zeros((3, 3))], BasisPointSet(16), 64, np.random.default_rng(0))
    assert not valid[0] and not codes.any()
    with pytest.raises(ValueError, match='face_on_views'):
        ViewConfig(num_views=2, face_on_views=3)
    with pytest.raises(ValueError, match='noise_range_m'):
        ViewConfig(noise_range_m=(0.004, 0.001))
