"""Candidate sources of the pipeline: the protocol seam, the placement and diffusion sources."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.pipeline.candidates import (Candidates, DiffusionCandidates, PlacementCandidates,
                                                  ProfileConsistencyEnergy, contact_target)
from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.preprocess import draw_controls, prepare_cloud
from dcgrasp_ros.core.refinement.config import RefinementConfig
from shapes import fibonacci_sphere as sphere  # noqa: E402

pytestmark = pytest.mark.usefixtures('one_thread')


@pytest.fixture(scope='module')
def pipe():
    return GraspPipeline(PipelineConfig(checkpoint='none', refinement=RefinementConfig(iterations=10),
                                        max_points=512))


def _inputs(pipe, n=3, seed=4):
    pts, nrm = sphere()
    req = GraspRequest(direction=(0.0, 0.0, 1.0), root_distance=0.08, num_samples=n, seed=seed)
    cloud = prepare_cloud(pts + 0.3, nrm, 512, seed, pipe.hand.dtype, pipe.device)
    return pts, nrm, req, cloud, draw_controls(req, seed, pipe.hand.dtype, pipe.device)


class Recording:
    """A CandidateSource of its own: placement candidates, translated 1 cm along +x."""

    name = 'recording'

    def __init__(self, inner):
        self.inner, self.config, self.given = inner, inner.config, []

    def candidates(self, cloud, controls, generator, progress=None):
        c = self.inner.candidates(cloud, controls, generator)
        c = Candidates(c.translation + torch.tensor([0.01, 0.0, 0.0]), c.pose, c.target_profile)
        self.given.append(c)
        return c


def test_the_pipeline_refines_what_its_source_gives():
    pipe = GraspPipeline(PipelineConfig(checkpoint='none', refinement=RefinementConfig(iterations=10),
                                        max_points=512, candidate_pool=1))      # no pool: all N
    pts, nrm, req, _, _ = _inputs(pipe)
    offset = np.array([0.3, -0.1, 0.2])
    source, pipe.source = pipe.source, Recording(pipe.source)
    try:
        res = pipe.generate(pts + offset, nrm, req)
        given = pipe.source.given[-1]
    finally:
        pipe.source = source
    assert res.generator == 'recording'
    # candidates come back in the caller's frame (undoing the centring at the bbox centre)
    moved = pts + offset
    centre = 0.5 * (moved.min(0) + moved.max(0))
    np.testing.assert_allclose(res.init_translation, given.translation.numpy() + centre, atol=1e-6)
    np.testing.assert_allclose(res.init_pose, given.pose.numpy(), atol=1e-7)
    np.testing.assert_allclose(res.distance_profile, given.target_profile.numpy(), atol=1e-7)


def test_placement_target_is_its_own_profile_pulled_to_contact(pipe):
    _, _, _, cloud, controls = _inputs(pipe)
    src = PlacementCandidates(pipe.hand, pipe.config)
    c = src.candidates(cloud, controls, torch.Generator().manual_seed(0))
    k = pipe.hand.num_profile_vertices
    assert c.translation.shape == (3, 3) and c.pose.shape == (3, 16, 3) and c.target_profile.shape == (3, k)
    assert bool((c.target_profile >= 0).all())
    again = contact_target(pipe.hand, c.translation, c.pose, controls.shape, cloud, 0.0)
    off = pipe.config.placement_contact_offset_m
    torch.testing.assert_close(c.target_profile, (again - off).clamp_min(0.0))


def test_profile_consistency_energy_prefers_the_measured_profile(pipe):
    _, _, _, cloud, controls = _inputs(pipe)
    c = PlacementCandidates(pipe.hand, pipe.config).candidates(cloud, controls, torch.Generator().manual_seed(1))
    from dcgrasp_ros.core.common.rotation import axis_angle_to_rot6d
    rot6d = axis_angle_to_rot6d(c.pose)
    energy = ProfileConsistencyEnergy(pipe.hand, controls.shape, cloud)
    with torch.no_grad():
        measured = contact_target(pipe.hand, c.translation, c.pose, controls.shape, cloud, 0.0)
        e_match = energy(measured, c.translation, rot6d)
        e_off = energy(measured + 0.02, c.translation, rot6d)
        e_base = energy(None, c.translation, rot6d)
    assert e_match.shape == (3,) and bool(torch.isfinite(e_base).all())
    assert bool((e_match < e_off).all())


def test_shipped_weights_give_a_diffusion_source():
    p = GraspPipeline(PipelineConfig(refinement=RefinementConfig(iterations=5)))
    if p.checkpoint_path is None:
        pytest.skip('no shipped weights')
    assert isinstance(p.source, DiffusionCandidates) and p.generator_name == 'diffusion'
    assert p.sampler is p.source.sampler
    _, _, _, cloud, controls = _inputs(p, n=2)
    c = p.source.candidates(cloud, controls, torch.Generator().manual_seed(0))
    assert c.translation.dtype == p.hand.dtype and c.target_profile.shape == (2, p.hand.num_profile_vertices)
    assert bool((c.target_profile >= 0).all())
    # update_config reaches the source
    p.update_config(PipelineConfig(refinement=RefinementConfig(iterations=5), ddim_steps=3))
    assert p.source.config.ddim_steps == 3


class Fixed:
    """A CandidateSource whose candidates are given: it records how many it was asked for."""

    name = 'fixed'

    def __init__(self, cand, config):
        self.cand, self.config, self.asked = cand, config, []

    def candidates(self, cloud, controls, generator, progress=None):
        n = controls.direction.shape[0]
        self.asked.append(n)
        c = self.cand
        return Candidates(c.translation[:n], c.pose[:n], c.target_profile[:n])


def _doubled(pipe, n: int, deep: int):
    """(cloud, controls, placement candidates, translations (2n, 3), poses (2n, 16, 3)): the n
    placement candidates of ``_inputs`` twice, candidate ``deep`` moved into the sphere (its
    vertex mean at the sphere's centre)."""
    _, _, _, cloud, controls = _inputs(pipe, n=n)
    place = PlacementCandidates(pipe.hand, pipe.config).candidates(cloud, controls,
                                                                   torch.Generator())
    t = torch.cat([place.translation, place.translation]).clone()
    pose = torch.cat([place.pose, place.pose])
    with torch.no_grad():
        t[deep] -= pipe.hand(t[deep:deep + 1], pose[deep:deep + 1],
                             controls.shape[:1]).vertices[0].mean(0)
    return cloud, controls, place, t, pose


def test_the_pool_refines_the_candidates_above_the_table_and_least_deep(pipe):
    """Six candidates, three asked for: 0 and 2 reach through the table, 1 lies in the
    object; with pool 2 the clear, shallow 3, 4, 5 are chosen (in their order); pool 1 or no
    plane: the first three as they come."""
    from dcgrasp_ros.core.pipeline.candidates import pooled_candidates
    cloud, controls, place, t, pose = _doubled(pipe, 3, deep=1)              # (6, 3) translations
    hand = pipe.hand
    t[[0, 2], 2] -= 0.6                                                      # through the table
    src = Fixed(Candidates(t, pose, torch.cat([place.target_profile] * 2)), pipe.config)
    plane = np.array([0.0, 0.0, 1.0, 0.45])                                  # z = -0.45
    rc = pipe.config.refinement
    on_table = replace(cloud, support_plane=plane)
    got = pooled_candidates(src, hand, on_table, controls, torch.Generator(), 2, -0.005,
                            rc.forearm_length_m, 0.0, rc.tau_col)
    assert src.asked == [6]
    np.testing.assert_allclose(got.translation.numpy(), t[[3, 4, 5]].numpy())
    for pool, c in ((1, on_table), (2, cloud)):
        same = pooled_candidates(src, hand, c, controls, torch.Generator(), pool, -0.005,
                                 rc.forearm_length_m, 0.0, rc.tau_col)
        np.testing.assert_allclose(same.translation.numpy(), t[:3].numpy())
    assert src.asked == [6, 3, 3]


def test_the_pool_ties_a_shallow_reach_through_the_table_within_one_step(pipe):
    """Four candidates, two asked for: 0 and 1 lie in the object, 2 and 3 reach 3 mm and 8 mm
    below the table (past min_clearance_m) but not into the object. In steps of 0.1 mm the
    two clear, deep ones are refined; in steps of 1 cm all four tie on the table and the two
    shallow ones win."""
    from dcgrasp_ros.core.pipeline.candidates import pooled_candidates
    from dcgrasp_ros.core.pipeline.scene import table_clearances
    cloud, controls, place, t, pose = _doubled(pipe, 2, deep=0)              # (4, 3) translations
    with torch.no_grad():
        t[1] -= pipe.hand(t[1:2], pose[1:2], controls.shape[:1]).vertices[0].mean(0)   # 1 deep too
    hand, rc = pipe.hand, pipe.config.refinement
    with torch.no_grad():
        out = hand(t, pose, torch.cat([controls.shape] * 2))
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    low = table_clearances(out.vertices, out.joints, plane, rc.forearm_length_m, 0.0)   # (4,) m
    plane[3] = 0.01 - float(low[:2].min())                                  # 0, 1 1 cm clear
    for i, past in ((2, 0.003), (3, 0.008)):                                 # 2, 3 past -5 mm
        t[i, 2] += -0.005 - past - plane[3] - float(low[i])
    with torch.no_grad():
        out = hand(t, pose, torch.cat([controls.shape] * 2))
    below = -0.005 - table_clearances(out.vertices, out.joints, plane, rc.forearm_length_m, 0.0)
    np.testing.assert_allclose(below[2:], [0.003, 0.008], atol=2e-4)
    assert bool((below[:2] < 0).all())                                      # 0, 1 clear the table
    src = Fixed(Candidates(t, pose, torch.cat([place.target_profile] * 2)), pipe.config)
    on_table = replace(cloud, support_plane=plane)
    args = (src, hand, on_table, controls, torch.Generator(), 2, -0.005, rc.forearm_length_m,
            0.0, rc.tau_col)
    fine = pooled_candidates(*args, table_step_m=1e-4)
    np.testing.assert_allclose(fine.translation.numpy(), t[[0, 1]].numpy())
    coarse = pooled_candidates(*args, table_step_m=0.01)
    np.testing.assert_allclose(coarse.translation.numpy(), t[[2, 3]].numpy())


def test_the_pool_of_complete_clouds_and_the_wrench_ranking(pipe):
    """scope 'all' pools without a plane too. rank 'wrench': a candidate more than 1 cm deep goes
    last, and one with no intended contact (its target profile nowhere below 1 cm: epsilon -1)
    after those whose intended contacts hold."""
    from dcgrasp_ros.core.pipeline.candidates import pooled_candidates
    cloud, controls, place, t, pose = _doubled(pipe, 2, deep=0)              # (4, 3) translations
    hand = pipe.hand
    target = torch.cat([place.target_profile] * 2).clone()
    target[1] = 0.05                                                        # no intended contact
    target[2:] = 0.0                                                        # every vertex a contact
    src = Fixed(Candidates(t, pose, target), pipe.config)
    rc = pipe.config.refinement
    args = (src, hand, cloud, controls, torch.Generator(), 2, -0.005, rc.forearm_length_m,
            0.0, rc.tau_col)
    untouched = pooled_candidates(*args)                                    # support_plane scope
    np.testing.assert_allclose(untouched.translation.numpy(), t[:2].numpy())
    got = pooled_candidates(*args, scope='all', rank='wrench')
    assert src.asked == [2, 4]
    assert bool((got.target_profile == 0.0).all())                           # 2 and 3 kept
    deep_first = pooled_candidates(*args, scope='all', rank='depth')
    assert tuple(np.round(t[0].numpy(), 9)) not in {tuple(np.round(x, 9)) for x in
                                                     deep_first.translation.numpy()}
    with pytest.raises(ValueError, match='scope'):
        pooled_candidates(*args, scope='everything')


def test_requests_with_a_table_draw_the_table_pool():
    """A request with a support plane draws candidate_pool_table x N candidates, one without
    candidate_pool x N (the pipeline's own source, counted)."""
    cfg = PipelineConfig(checkpoint='none', refinement=RefinementConfig(iterations=2),
                         max_points=512, candidate_pool=2, candidate_pool_table=3)
    pipe = GraspPipeline(cfg)
    pts, nrm, req, _, _ = _inputs(pipe, n=2)
    asked = []
    inner = pipe.source

    class Counting:
        name, config = 'counting', inner.config

        def candidates(self, cloud, controls, generator, progress=None):
            asked.append(controls.direction.shape[0])
            seen.append((cloud.support_plane is not None, cloud.single_view))
            return inner.candidates(cloud, controls, generator, progress)
    seen = []
    pipe.source = Counting()
    pipe.generate(pts, nrm, req)
    below = float(pts[:, 2].min()) - 0.001                                   # a table under it
    table = GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.08, num_samples=2, seed=4,
                         support_plane=[0, 0, 1, -below])
    pipe.generate(pts, nrm, table)
    pipe.generate(pts, None, replace(table, viewpoint=(0.0, -0.5, 0.3)))     # a view: no normals
    assert asked == [4, 6, 6]
    assert seen == [(False, False), (True, False), (True, True)]             # what encode sees
    with pytest.raises(ValueError, match='candidate_pool_table'):
        PipelineConfig(candidate_pool_table=0)
