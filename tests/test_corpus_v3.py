"""Corpus v3 (issue 13, table scenes; issue 14, contact-richer grasps): objects standing on a
support plane get grasps whose hand and forearm stay above it and whose directions never come
from under it, the plane is stored per object, whole-finger closing widens the closing pull,
and the v1/v2 presets keep their signatures (the v3 fields are left out at their defaults).
Training with table codes encodes those objects with a patch of their table, and a pipeline
with such a checkpoint encodes a request's support plane the same way."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.data import corpus as corpus_mod
from dcgrasp_ros.core.data.corpus import PRESETS, build_corpus, load_corpus, support_plane
from dcgrasp_ros.core.data.grasp_types import GRASP_TYPES
from dcgrasp_ros.core.data.proxies import HandProxies
from dcgrasp_ros.core.data.synthesis import GraspSynthesizer, SynthesisConfig
from dcgrasp_ros.core.data.training_objects import sample_training_object
from dcgrasp_ros.core.diffusion.checkpoint import load_checkpoint
from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.geometry.plane import forearm_axis, hand_forearm_clearance, table_patch
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.pipeline.candidates import DiffusionCandidates
from dcgrasp_ros.core.pipeline.config import PipelineConfig
from dcgrasp_ros.core.pipeline.preprocess import ObjectCloud
from dcgrasp_ros.core.training import preset_config, train
from dcgrasp_ros.core.training.arrays import with_table_codes


@pytest.fixture(scope='module')
def hand():
    return load_hand_model()


def test_v3_fields_stay_out_of_older_signatures():
    base = SynthesisConfig().signature_repr()
    for field, value in (('close_whole_fingers', True), ('w_table', 1.0), ('max_up_direction', 0.5),
                         ('max_below_table_m', 0.01)):
        assert field not in base
        assert f'{field}={value!r}' in SynthesisConfig(**{field: value}).signature_repr()
    v3 = PRESETS['v3']
    assert v3.table_share == 0.5 and dict(v3.synthesis)['close_whole_fingers'] is True
    sigs = {n: corpus_mod._signature(PRESETS[n], 0, 'h', corpus_mod._synthesis_config(PRESETS[n]))
            for n in ('default', 'v2', 'v3', 'v4')}
    assert len(set(sigs.values())) == 4
    v4 = PRESETS['v4']                    # v3's tables with v2's grasps: only the tables differ
    assert v4.synthesis == PRESETS['v2'].synthesis and v4.table_share == v3.table_share
    assert replace(v4, name='v2', table_share=0.0) == PRESETS['v2']


def test_support_plane_puts_the_lowest_point_on_it():
    obj = sample_training_object(np.random.default_rng(3), 'slab')
    flat = 0
    for seed in range(40):
        plane = support_plane(obj.points, obj.extent, 1.0, np.random.default_rng(seed))
        n, d = plane[:3], plane[3]
        assert np.isclose(np.linalg.norm(n), 1.0) and np.count_nonzero(n) == 1
        h = obj.points @ n + d
        assert h.min() == pytest.approx(0.0, abs=1e-6) and h.max() > 0.0
        flat += int(np.argmax(np.abs(n)) == int(np.argmin(obj.extent)))
    assert 15 <= flat <= 40                      # FLAT_SHARE lie flat, the others on any face
    assert support_plane(obj.points, obj.extent, 0.0, np.random.default_rng(0)) is None


def test_directions_never_come_from_under_the_plane(hand):
    syn = GraspSynthesizer(hand, SynthesisConfig())
    plane = torch.tensor([0.0, 0.0, 1.0, 0.05], dtype=hand.dtype)
    free = syn.sample_controls(400, torch.Generator().manual_seed(0))
    table = syn.sample_controls(400, torch.Generator().manual_seed(0), plane)
    up_free, up_table = free['direction'][:, 2], table['direction'][:, 2]
    assert (up_free > 0.5).any()
    assert float(up_table.max()) <= SynthesisConfig().max_up_direction + 1e-6
    kept = up_free <= SynthesisConfig().max_up_direction           # the same draws otherwise
    assert torch.equal(free['direction'][kept], table['direction'][kept])
    assert torch.equal(free['root_distance'], table['root_distance'])
    assert torch.equal(free['beta'], table['beta'])


def test_whole_finger_closing_widens_the_pull(hand):
    pads = HandProxies(hand, 60)
    whole = HandProxies(hand, 60, close_whole_fingers=True)
    wrap = GRASP_TYPES.index('power_wrap')
    a, b = pads.type_close_mask[wrap] > 0, whole.type_close_mask[wrap] > 0
    assert bool((a <= b).all()) and int(b.sum()) > int(a.sum()) + 10


def test_a_table_object_keeps_hand_and_forearm_above_the_plane(hand, tmp_path):
    """A tiny v3 build where every object stands on a table: the plane is stored, each kept
    grasp's measured clearance (hand vertices and forearm capsule) is within the filter's 5 mm,
    and its direction does not come from under the table."""
    preset = replace(PRESETS['v3'], name='tiny_v3', num_objects=2, candidates_per_object=24,
                     batch_size=24, objects_per_shard=1, iterations=60, sim_per_object=0,
                     views_per_object=0, families=('cylinder', 'rounded_box'), table_share=1.0)
    man = build_corpus(tmp_path, preset=preset, seed=2, progress=False)
    c = load_corpus(tmp_path)
    assert man['complete'] and len(c) > 0
    assert c.object_plane.shape == (2, 4) and np.isfinite(c.object_plane).all()
    cfg = corpus_mod._synthesis_config(preset)
    plane = c.object_plane[c.object_index]                                   # (N, 4)
    with torch.no_grad():
        out = hand(torch.as_tensor(c.translation, dtype=hand.dtype),
                   torch.as_tensor(c.pose, dtype=hand.dtype), torch.as_tensor(c.shape, dtype=hand.dtype))
    for i in range(len(c)):
        p = torch.as_tensor(plane[i], dtype=hand.dtype)
        clear = hand_forearm_clearance(out.vertices[i:i + 1], out.joints[i:i + 1, 0],
                                       forearm_axis(out.joints[i:i + 1]), p,
                                       cfg.forearm_length_m, cfg.forearm_radius_m)
        assert float(clear) >= -cfg.max_below_table_m - 1e-4
        assert float(clear) == pytest.approx(float(c.quality['table_clearance_m'][i]), abs=1e-4)
        assert float(c.direction[i] @ plane[i, :3]) <= cfg.max_up_direction + 0.05
    assert 'below_table' in man['rejections']


def test_older_shards_load_with_nan_planes(tmp_path):
    preset = replace(PRESETS['smoke'], num_objects=1, candidates_per_object=8, batch_size=8,
                     iterations=20)
    build_corpus(tmp_path, preset=preset, seed=0, progress=False)
    c = load_corpus(tmp_path)
    assert c.object_plane.shape == (1, 4) and np.isnan(c.object_plane).all()
    assert np.isnan(c.quality['table_clearance_m']).all()


def test_table_patch_lies_on_the_plane():
    n = np.array([0.3, -0.4, 0.866])
    n /= np.linalg.norm(n)
    plane = np.r_[n, 0.07]
    grid = table_patch(plane, 0.15, 0.005)
    assert grid.dtype == np.float32 and 2500 < len(grid) < 3000
    np.testing.assert_allclose(grid @ n + 0.07, 0.0, atol=1e-6)
    foot = -0.07 * n
    assert np.linalg.norm(grid - foot, axis=1).max() <= 0.15 + 1e-6
    gaps = np.sort(np.linalg.norm(grid[1:] - grid[0], axis=1))
    assert gaps[0] == pytest.approx(0.005, abs=1e-6)
    np.testing.assert_array_equal(grid, table_patch(plane, 0.15, 0.005))   # a fixed function of n


def test_table_codes_train_and_encode_the_plane(tmp_path, hand):
    """Training with table codes re-encodes only the objects on a table (with the patch) and
    drops their single views; the checkpoint records the patch, and the pipeline's candidate
    source then encodes a request's plane with the cloud, and nothing more without one or (as
    no training view had a table) for a single view."""
    preset = replace(PRESETS['v3'], name='tiny_v3', num_objects=2, candidates_per_object=24,
                     batch_size=24, objects_per_shard=1, iterations=40, sim_per_object=0,
                     views_per_object=2, families=('cylinder', 'capsule'), table_share=1.0)
    build_corpus(tmp_path / 'c', preset=preset, seed=4, progress=False)
    c = load_corpus(tmp_path / 'c')
    assert len(c) > 0
    planes = c.object_plane.copy()
    planes[1] = np.nan                                              # the second object: no table
    c = replace(c, object_plane=planes)
    patch = {'radius_m': 0.15, 'spacing_m': 0.005}
    t, count = with_table_codes(c, patch)
    assert count == 1
    assert not np.allclose(t.object_bps[0], c.object_bps[0])
    np.testing.assert_array_equal(t.object_bps[1], c.object_bps[1])
    assert not t.object_view_valid[0].any() and (t.object_view_valid[1] == c.object_view_valid[1]).all()
    bps = BasisPointSet()
    expect = bps.encode(np.concatenate([c.object_points[0], table_patch(planes[0], 0.15, 0.005)]))[0]
    np.testing.assert_allclose(t.object_bps[0], expect.numpy(), atol=1e-6)

    cfg = preset_config('tiny', steps=2, batch_size=8, log_every=1, checkpoint_every=10, val_fraction=0.0,
                        warmup_steps=1, table_codes=True)
    train(cfg, c, tmp_path / 'run', resume=False, progress=False)
    ckpt = load_checkpoint(tmp_path / 'run' / 'final')
    assert ckpt.bps_params['table_patch'] == patch
    src = DiffusionCandidates.from_checkpoint(tmp_path / 'run' / 'final', hand, torch.device('cpu'),
                                              PipelineConfig())
    pts = torch.as_tensor(c.object_points[0], dtype=hand.dtype)
    free = ObjectCloud(points=pts, normals=pts, centre=np.zeros(3), fps_ordered=False)
    on_table = replace(free, support_plane=planes[0].astype(np.float64))
    torch.testing.assert_close(src.encode(free)[0], torch.as_tensor(c.object_bps[0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(src.encode(on_table)[0], torch.as_tensor(t.object_bps[0]), atol=1e-6, rtol=0)
    # its training saw no single view with a table, so a view on a table is encoded without it
    view = replace(on_table, single_view=True)
    torch.testing.assert_close(src.encode(view)[0], torch.as_tensor(c.object_bps[0]), atol=1e-6, rtol=0)
    src.table_codes = dict(patch, views=True)                     # a checkpoint whose views had it
    torch.testing.assert_close(src.encode(view)[0], torch.as_tensor(t.object_bps[0]), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match='table_codes'):
        train(cfg, replace(c, object_plane=np.full_like(planes, np.nan)), tmp_path / 'none',
              resume=False, progress=False)
