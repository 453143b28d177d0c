"""Smoke corpus: determinism, filter thresholds re-measured with the metrics module, stored
conditions consistent with the stored pose, loader round trip, format version check."""
import json
import os

import numpy as np
import pytest
import torch

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.metrics import grasp as metrics
from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.data.corpus import (CORPUS_FORMAT_VERSION, GRASP_TYPES, build_corpus,
                                     load_corpus, shard_path)
from dcgrasp_ros.core.hand.model import hand_direction, load_hand_model
from dcgrasp_ros.core.data.synthesis import FilterThresholds


@pytest.fixture(scope='module')
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp('corpus_a')
    man = build_corpus(out, preset='smoke', seed=3, progress=False)
    return out, man, load_corpus(out)


@pytest.fixture(scope='module')
def hand():
    return load_hand_model()


def test_manifest_and_shapes(built, hand):
    out, man, c = built
    assert man['format_version'] == CORPUS_FORMAT_VERSION and man['complete']
    assert man['num_samples'] == len(c) > 0
    assert man['hand_id'] == hand.hand_id and man['k'] == hand.num_profile_vertices
    n, k = len(c), hand.num_profile_vertices
    assert c.bps.shape == (n, 4096) and c.bps.dtype == np.float32
    assert c.object_bps.shape[0] == c.object_points.shape[0]
    assert c.shape.shape == (n, 10) and c.direction.shape == (n, 3)
    assert c.root_distance.shape == (n,) and c.translation.shape == (n, 3)
    assert c.pose.shape == (n, 16, 3) and c.rot6d.shape == (n, 16, 6)
    assert c.distance_profile.shape == (n, k)
    assert c.grasp_type.min() >= 0 and c.grasp_type.max() < len(GRASP_TYPES)
    np.testing.assert_array_equal(c.sample_bps(np.arange(n)), c.bps)
    enc = BasisPointSet(4096).encode(c.object_points[0])[0].numpy()
    np.testing.assert_allclose(c.object_bps[0], enc, atol=1e-6)
    assert set(man['acceptance_per_type']) == set(GRASP_TYPES)


def test_deterministic_for_a_seed(built, tmp_path):
    _, _, a = built
    build_corpus(tmp_path, preset='smoke', seed=3, progress=False)
    b = load_corpus(tmp_path)
    for name in ('shape', 'direction', 'root_distance', 'translation', 'pose', 'rot6d',
                 'distance_profile', 'grasp_type', 'object_id', 'object_bps'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _hand_outputs(c, hand):
    with torch.no_grad():
        return hand(torch.as_tensor(c.translation), torch.as_tensor(c.pose),
                    torch.as_tensor(c.shape))


def test_samples_pass_the_filter_when_remeasured(built, hand):
    _, _, c = built
    th = FilterThresholds()
    out = _hand_outputs(c, hand)
    faces = hand.faces.numpy()
    for o in np.unique(c.object_index):
        rows = np.nonzero(c.object_index == o)[0]
        ctx = metrics.ObjectContext(c.object_points[o], c.object_normals[o])
        ms = metrics.evaluate_grasps(out.vertices[rows].numpy(), faces, ctx,
                                     config=metrics.MetricsConfig(compute_volume=False))
        for m in ms:
            assert m.max_pen_mm / 1000.0 <= th.max_penetration_m + 1e-6, m
            assert m.min_distance_mm / 1000.0 < th.contact_m, m
            assert m.fcon_5mm_pct == 100.0
    jv = hand.joint_limit_violation(torch.as_tensor(c.pose))
    assert float(jv.max()) <= th.max_joint_violation
    assert (c.quality['max_penetration_m'] <= th.max_penetration_m).all()


def test_stored_conditions_match_the_pose(built, hand):
    _, _, c = built
    out = _hand_outputs(c, hand)
    d = hand_direction(out.vertices, hand).numpy()
    np.testing.assert_allclose(d, c.direction, atol=1e-5)
    for o in np.unique(c.object_index):
        rows = np.nonzero(c.object_index == o)[0]
        pts = torch.as_tensor(c.object_points[o])
        r = geometry.root_distance(out.joints[rows, 0], pts).numpy()
        np.testing.assert_allclose(r, c.root_distance[rows], atol=1e-5)
        prof = geometry.distance_profile(out.vertices[rows], hand.profile_vertex_ids, pts,
                                         torch.as_tensor(c.object_normals[o])).numpy()
        np.testing.assert_allclose(prof, c.distance_profile[rows], atol=1e-5)
    from dcgrasp_ros.core.common.rotation import axis_angle_to_rot6d
    np.testing.assert_allclose(axis_angle_to_rot6d(torch.as_tensor(c.pose)).numpy(), c.rot6d,
                               atol=1e-5)


def test_resume_skips_finished_shards(built):
    out, man, _ = built
    path = shard_path(out, 0)
    before = os.stat(path).st_mtime_ns
    again = build_corpus(out, preset='smoke', seed=3, progress=False)
    assert os.stat(path).st_mtime_ns == before
    assert again['num_samples'] == man['num_samples']


def test_dataset_alias_and_candidate_override(tmp_path):
    """`dcgrasp dataset` (the issue's name) runs the corpus command; the candidate count per
    object can be overridden and is validated with the field's name and range."""
    from dcgrasp_ros import cli
    assert cli.main(['dataset', '--out', str(tmp_path), '--preset', 'smoke', '--objects', '1',
                     '--candidates-per-object', '5']) == 0
    man = json.loads((tmp_path / 'manifest.json').read_text())
    assert man['preset']['candidates_per_object'] == 5 and man['attempts'] == 5
    assert man['num_objects'] == 1
    with pytest.raises(ValueError, match=r'candidates_per_object: 0 outside \[1, 4096\]'):
        build_corpus(tmp_path / 'x', preset='smoke', candidates_per_object=0)


def test_format_version_is_checked(built, tmp_path):
    out, _, _ = built
    for name in os.listdir(out):
        (tmp_path / name).write_bytes((out / name).read_bytes())
    man = json.loads((tmp_path / 'manifest.json').read_text())
    man['format_version'] = CORPUS_FORMAT_VERSION + 1
    (tmp_path / 'manifest.json').write_text(json.dumps(man))
    with pytest.raises(ValueError, match='format_version'):
        load_corpus(tmp_path)
    with pytest.raises(ValueError, match='preset'):
        build_corpus(tmp_path, preset='huge')


def test_capsule_distance_matches_direct_form():
    """The matmul expansion of the point-segment distance equals the direct one (float32,
    object scale), for per-candidate and shared point sets, with finite gradients."""
    from dcgrasp_ros.core.data.proxies import capsule_distance
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(4, 300, 3, generator=g) * 0.05 + 0.1
    starts = torch.randn(4, 19, 3, generator=g) * 0.05 + 0.1
    ends = starts + torch.randn(4, 19, 3, generator=g) * 0.02
    ab = ends - starts
    ap = pts[:, None] - starts[:, :, None]
    t = ((ap * ab[:, :, None]).sum(-1) / (ab * ab).sum(-1)[..., None]).clamp(0.0, 1.0)
    ref = (ap - t[..., None] * ab[:, :, None]).norm(dim=-1)
    assert torch.allclose(capsule_distance(pts, starts, ends), ref, atol=2e-6)
    shared = capsule_distance(pts[0], starts, ends)
    ref0 = ((pts[0][None, None] - starts[:, :, None]) - ((
        ((pts[0][None, None] - starts[:, :, None]) * ab[:, :, None]).sum(-1)
        / (ab * ab).sum(-1)[..., None]).clamp(0.0, 1.0))[..., None] * ab[:, :, None]
            ).norm(dim=-1)
    assert torch.allclose(shared, ref0, atol=2e-6)
    p = pts.clone().requires_grad_(True)
    capsule_distance(p, starts, ends).sum().backward()
    assert torch.isfinite(p.grad).all()


def test_report_keeps_its_hand_written_tail_and_names_its_own_directories(built, tmp_path):
    from dcgrasp_ros.core.evaluation.corpus_report import KEEP_MARKER, write_report
    out, man, c = built
    md = tmp_path / 'README.md'
    md.write_text(f'# old generated text\n\n{KEEP_MARKER}\n\n## Notes by hand\nkept.\n')
    text = write_report(out, tmp_path, gallery_size=1, sim_subset=0).read_text()
    assert 'old generated text' not in text
    assert text.rstrip().endswith('## Notes by hand\nkept.')
    assert text.count(KEEP_MARKER) == 1
    assert f'--out {out} ' in text and f'--report {tmp_path}`' in text
    assert write_report(out, tmp_path, gallery_size=1, sim_subset=0).read_text() == text


def test_report_has_acceptance_distributions_gallery_and_simulation(built, tmp_path):
    from dcgrasp_ros.core.evaluation.corpus_report import write_report
    out, man, c = built
    md = write_report(out, tmp_path, gallery_size=2, sim_subset=2).read_text()
    for heading in ('## Acceptance per grasp type', '## Acceptance per object family',
                    '## Distributions of accepted grasps', '## Gallery'):
        assert heading in md
    assert f'grasps: **{man["num_samples"]}**' in md
    assert (tmp_path / 'gallery.png').stat().st_size > 1000
    assert (tmp_path / 'histograms.png').stat().st_size > 1000
    summary = json.loads((tmp_path / 'manifest_summary.json').read_text())
    from dcgrasp_ros.core.metrics import grasp as metrics
    if metrics.pybullet_available():
        assert summary['simulation']['n'] == 2 and '## Simulated stability' in md
        assert summary['simulation']['per_type']['all']['median'] >= 0.0
