"""Scene views (core.training.scene_views): the corpus objects' single views rendered again and
encoded by the pipeline's own preprocessing, so that training sees what a single-view request
becomes. Objects on a table are rendered on their plane with the camera above it, their codes
carry the table patch, a training on them records it, and the pipeline then encodes single
views with the table; views of other settings or corpora are refused."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.data.corpus import FAMILIES, PRESETS, build_corpus, load_corpus, object_seed
from dcgrasp_ros.core.data.training_objects import sample_training_object
from dcgrasp_ros.core.data.views import ViewConfig, render_scene_views
from dcgrasp_ros.core.diffusion.checkpoint import load_checkpoint
from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.pipeline.candidates import DiffusionCandidates, encode_cloud
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import request_cloud
from dcgrasp_ros.core.training import preset_config, train
from dcgrasp_ros.core.training.scene_views import VIEW_SEED_TAG, build_scene_views, with_scene_views

pytestmark = pytest.mark.usefixtures('one_thread')
PATCH = {'radius_m': 0.15, 'spacing_m': 0.005}
VIEWS = ViewConfig(num_views=2, face_on_views=1)


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    """A two-object v3 corpus, the first on a table, the second (forced) without, and its
    scene views."""
    root = tmp_path_factory.mktemp('scene_views')
    preset = replace(PRESETS['v3'], name='tiny_v3_views', num_objects=2, candidates_per_object=24,
                     batch_size=24, objects_per_shard=1, iterations=40, sim_per_object=0,
                     views_per_object=2, families=('cylinder', 'capsule'), table_share=1.0)
    build_corpus(root / 'c', preset=preset, seed=4, progress=False)
    shard = root / 'c' / 'shard_0001.npz'                      # the second object: no table
    z = dict(np.load(shard))
    z['object_plane'] = np.full_like(z['object_plane'], np.nan)
    np.savez(shard, **z)
    build_scene_views(root / 'c', root / 'v', view_config=VIEWS, table_patch=PATCH, progress=False,
                      log=lambda s: None)
    return root, load_corpus(root / 'c')


def test_table_views_look_down_on_the_plane_and_keep_the_object_frame():
    """On its plane the object's lowest point touches the table, every elevated camera is above
    it, and the face-on camera sits at the height of the centre."""
    obj = sample_training_object(np.random.default_rng(3), 'rounded_box')
    n = np.array([1.0, 0.0, 0.0])
    plane = np.r_[n, -float((obj.points @ n).min())]
    views = render_scene_views(obj.mesh, plane, np.random.default_rng(0), ViewConfig(num_views=3))
    centre_h = 0.5 * float((obj.points @ n).max() + (obj.points @ n).min()) + plane[3]
    for i, (points, eye) in enumerate(views):
        assert points.shape[0] > 100
        h = points @ n + plane[3]
        assert h.min() > -0.012 and h.max() < float((obj.points @ n).max() + plane[3]) + 0.012
        eye_h = float(eye @ n + plane[3])
        assert eye_h > 0.15 if i < 2 else abs(eye_h - centre_h) < 0.01


def test_scene_views_are_the_pipelines_encoding(tiny):
    """A stored code is the pipeline's request_cloud + encode_cloud of the re-rendered view:
    with the plane and the patch for the table object, without either for the other."""
    root, c = tiny
    man = json.loads((root / 'v' / 'manifest.json').read_text())
    assert man['complete'] and man['table_patch'] == PATCH and man['num_views'] == 2
    z = np.load(root / 'v' / 'shard_0000.npz')
    assert z['object_view_bps'].shape == (1, 2, 4096) and z['object_view_valid'].all()
    seed = int(json.loads((root / 'c' / 'manifest.json').read_text())['seed'])
    gi = int(c.object_global_index[0])
    s = object_seed(seed, gi)
    obj = sample_training_object(np.random.default_rng(s), FAMILIES[int(c.object_family[0])])
    rng = np.random.default_rng([s, VIEW_SEED_TAG])
    points, eye = render_scene_views(obj.mesh, c.object_plane[0].astype(np.float64), rng, VIEWS)[0]
    req = GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.08, viewpoint=eye.tolist(),
                       support_plane=c.object_plane[0].tolist())
    cloud, scene = request_cloud(points, None, req, PipelineConfig(checkpoint='none'),
                                 int(rng.integers(0, 2 ** 62)), torch.float32, torch.device('cpu'))
    assert cloud.single_view and cloud.support_plane is not None and scene.dropped_points > 0
    code = encode_cloud(BasisPointSet(4096, 0.15, 0), cloud, dict(PATCH, views=True))[0].numpy()
    np.testing.assert_allclose(z['object_view_bps'][0, 0], code, atol=1e-6)
    np.testing.assert_allclose(z['object_view_centre'][0, 0], cloud.centre, atol=1e-6)
    other = np.load(root / 'v' / 'shard_0001.npz')['object_view_bps'][0, 0]
    assert not np.allclose(other, 0.0)


def test_training_on_scene_views_records_views_and_the_pipeline_follows(tiny, tmp_path):
    root, c = tiny
    swapped = with_scene_views(c, root / 'v', PATCH)
    assert swapped.object_view_bps.shape == (2, 2, 4096) and swapped.object_view_valid.all()
    with pytest.raises(ValueError, match='table_patch'):
        with_scene_views(c, root / 'v', None)
    with pytest.raises(ValueError, match='built for corpus'):
        with_scene_views(replace(c, manifest=dict(c.manifest, signature='other')), root / 'v', PATCH)
    cfg = preset_config('tiny', steps=2, batch_size=8, log_every=1, checkpoint_every=10, val_fraction=0.0,
                        warmup_steps=1, table_codes=True, view_share=0.5, scene_views=str(root / 'v'))
    train(cfg, c, tmp_path / 'run', resume=False, progress=False)
    assert load_checkpoint(tmp_path / 'run' / 'final').bps_params['table_patch'] == dict(PATCH, views=True)
    hand = load_hand_model()
    src = DiffusionCandidates.from_checkpoint(tmp_path / 'run' / 'final', hand, torch.device('cpu'),
                                              PipelineConfig())
    pts = torch.as_tensor(c.object_points[0], dtype=hand.dtype)
    from dcgrasp_ros.core.pipeline.preprocess import ObjectCloud
    view = ObjectCloud(points=pts, normals=pts, centre=np.zeros(3), fps_ordered=False,
                       support_plane=c.object_plane[0].astype(np.float64), single_view=True)
    alone = replace(view, support_plane=None)
    assert not torch.allclose(src.encode(view), src.encode(alone))      # the view gets the table
