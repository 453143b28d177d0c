"""Corpus v2 (issue 14, grasps that hold; issue 13, single views): the v1 presets keep their
signatures, a tiny v2 build keeps only holding grasp types that pass the force-closure filter,
stores the achieved root distance, per-object view codes and a simulated subsample."""
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.data import corpus as corpus_mod
from dcgrasp_ros.core.data.corpus import PRESETS, build_corpus, load_corpus
from dcgrasp_ros.core.data.synthesis import GRASP_TYPES, STABLE_TYPES, SynthesisConfig
from dcgrasp_ros.core.hand.model import load_hand_model
from dcgrasp_ros.core.metrics.simulation import pybullet_available

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def hand():
    return load_hand_model()


@pytest.fixture(scope='module')
def tiny_v2(tmp_path_factory):
    out = tmp_path_factory.mktemp('corpus_v2')
    preset = replace(PRESETS['v2'], name='tiny_v2', num_objects=2, candidates_per_object=24,
                     batch_size=24, objects_per_shard=1, iterations=60, sim_per_object=1,
                     sim_every=1, views_per_object=2, families=('cylinder', 'rounded_box'))
    man = build_corpus(out, preset=preset, seed=1, progress=False)
    return out, man, load_corpus(out)


def test_v1_presets_keep_their_signature(hand):
    """The v1 default corpus (docs/corpus) keeps its signature (the v2 fields are left out at
    their defaults), and the shipped weights name the v2 corpus (docs/corpus/v2) they were
    trained on."""
    v1_summary = json.loads((REPO / 'docs/corpus/manifest_summary.json').read_text())
    v2_summary = json.loads((REPO / 'docs/corpus/v2/manifest_summary.json').read_text())
    p = PRESETS['default']
    sig = corpus_mod._signature(p, 0, hand.hand_id, corpus_mod._synthesis_config(p))
    assert v1_summary['signature'] == sig
    assert 'w_torque' not in SynthesisConfig().signature_repr()
    assert 'w_torque=1.0' in SynthesisConfig(w_torque=1.0).signature_repr()
    v2 = PRESETS['v2']
    sig2 = corpus_mod._signature(v2, 0, hand.hand_id, corpus_mod._synthesis_config(v2))
    assert sig2 != sig and v2_summary['signature'] == sig2
    for name in ('dcgrasp', 'baseline'):
        cfg = json.loads((REPO / f'dcgrasp_ros/weights/{name}/config.json').read_text())
        assert cfg['training_data_version'] == f'corpus-v1-{sig2}', name


def test_v2_keeps_holding_types_with_force_closure(tiny_v2):
    _, man, c = tiny_v2
    assert len(c) > 0 and man['complete']
    names = [GRASP_TYPES[t] for t in np.unique(c.grasp_type)]
    assert set(names) <= set(STABLE_TYPES)
    assert man['acceptance_per_type']['poke']['attempts'] == 0
    assert man['acceptance_per_type']['touch']['attempts'] == 0
    assert (c.quality['wrench_quality'] >= 0).all()
    assert (c.quality['num_contact_vertices'] >= 1).all()
    assert 'weak_wrench' in man['rejections']
    assert man['quality_per_type']['all']['grasps'] == len(c)


def test_v2_root_distance_label_is_the_achieved_one(tiny_v2, hand):
    _, _, c = tiny_v2
    dt = hand.dtype
    with torch.no_grad():
        out = hand(torch.as_tensor(c.translation, dtype=dt), torch.as_tensor(c.pose, dtype=dt),
                   torch.as_tensor(c.shape, dtype=dt))
    for i in range(len(c)):
        pts = torch.as_tensor(c.object_points[c.object_index[i]], dtype=dt)
        r = float(geometry.root_distance(out.joints[i:i + 1, 0], pts)[0])
        assert r == pytest.approx(float(c.root_distance[i]), abs=2e-4)
    np.testing.assert_allclose(np.abs(c.root_distance - c.target_root_distance),
                               c.quality['root_error_m'], atol=2e-4)


def test_v2_stores_views_and_a_simulated_subsample(tiny_v2):
    _, man, c = tiny_v2
    O = c.object_points.shape[0]
    assert c.object_view_bps.shape == (O, 2, 4096) and c.object_view_centre.shape == (O, 2, 3)
    assert c.object_view_valid.all()
    # a view's centre is inside the object's bounding box; its code differs from the full one
    lo, hi = c.object_points.min(1), c.object_points.max(1)
    assert ((c.object_view_centre >= lo[:, None] - 1e-3) & (c.object_view_centre <= hi[:, None] + 1e-3)).all()
    assert np.abs(c.object_view_bps - c.object_bps[:, None]).mean() > 1e-3
    sim = c.quality['sim_displacement_cm']
    if pybullet_available():
        per_obj = [np.isfinite(sim[c.object_index == o]).sum() for o in range(O)]
        assert all(n == min(1, (c.object_index == o).sum()) for o, n in enumerate(per_obj))
        assert man['quality_per_type']['all']['simulated'] == int(np.isfinite(sim).sum())


def test_v1_shards_load_without_the_v2_arrays(tmp_path):
    man = build_corpus(tmp_path, preset='smoke', seed=2, num_objects=1, progress=False)
    c = load_corpus(tmp_path)
    assert c.object_view_bps is None
    assert man['quality_per_type']['all']['simulated'] == 0
    assert c.quality['sim_displacement_cm'].shape == (len(c),)
    assert np.isnan(c.quality['sim_displacement_cm']).all()
