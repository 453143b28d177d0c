"""The peers' metrics on cases with known answers: GraspTTA's and HALO's intersection volumes
of two overlapping boxes, GraspTTA's contact at known gaps, GraspTTA's simulation protocol
(resting on a support vs free fall), and the benchmark's peers table and summaries."""
import numpy as np
import pytest
import trimesh

from dcgrasp_ros.core.evaluation import records
from dcgrasp_ros.core.evaluation.markdown import peers_markdown
from dcgrasp_ros.core.metrics import grasp as M
from dcgrasp_ros.core.metrics import volume as V
from dcgrasp_ros.core.metrics.config import VHACD_PARAMS
from dcgrasp_ros.core.metrics.simulation import SimObject


def box_context(extents, centre=(0.0, 0.0, 0.0), n=3000):
    mesh = trimesh.creation.box(extents)
    mesh.apply_translation(centre)
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=0)
    return M.ObjectContext(pts, mesh.face_normals[fid], mesh)


def hand_box(extents, centre):
    mesh = trimesh.creation.box(extents)
    mesh.apply_translation(centre)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


# ------------------------------------------------------------------ HALO: 1 mm grid volume
@pytest.mark.parametrize('overlap', [0.0105, 0.0203, 0.0405])
def test_halo_volume_of_two_cubes(overlap):
    """Two 5 cm cubes overlapping by ``overlap`` along x: the overlap is 5 x 5 x overlap cm^3;
    the 1 mm grid counts it to within one sample layer per face."""
    obj = box_context((0.05, 0.05, 0.05))
    hv, hf = hand_box((0.05, 0.05, 0.05), (0.05 - overlap, 0.0021, -0.0013))
    # the hand's corners lie inside the object, so HALO's early exit does not apply
    got = V.halo_volume_cm3(hv, hf, obj)
    exact = 0.05 * (0.05 - 0.0021) * overlap * 1e6
    layer = 2 * (0.05 * 0.05 + 0.05 * overlap + 0.05 * overlap) * 0.001 * 1e6   # one sample layer
    assert abs(got - exact) <= layer
    # coarse-to-fine equals testing every sample of HALO's grid
    ob = obj.bounds()
    lo, hi = np.maximum(hv.min(0), ob[0]), np.minimum(hv.max(0), ob[1])
    pts = np.stack(np.meshgrid(*V.halo_grid(lo, hi, 0.001), indexing='ij'), -1).reshape(-1, 3)
    hand = V.hand_distance(hv, hf)
    brute = ((obj.signed_distance(pts) < 0) & (hand(pts)[0] < 0)).sum() * 1e-3
    assert got == pytest.approx(brute, abs=1e-9)


def test_halo_volume_zero_without_a_hand_vertex_inside():
    """HALO returns 0 when no hand vertex is inside the object, even if the boxes overlap."""
    obj = box_context((0.05, 0.05, 0.05))
    # a long thin hand box crossing the object: its 8 corners are all outside
    hv, hf = hand_box((0.2, 0.01, 0.01), (0.0, 0.0, 0.0))
    assert (obj.signed_distance(hv) > 0).all()
    assert V.halo_volume_cm3(hv, hf, obj) == 0.0
    far_v, far_f = hand_box((0.02, 0.02, 0.02), (0.5, 0.0, 0.0))
    assert V.halo_volume_cm3(far_v, far_f, obj) == 0.0


def test_halo_grid_follows_uniform_box_sampling():
    axes = V.halo_grid(np.array([0.0, 0.0, 0.0]), np.array([0.0100, 0.0049, 0.0]), 0.001)
    assert [len(a) for a in axes] == [13, 7, 3]
    assert axes[0][0] == pytest.approx(-0.001) and np.diff(axes[0]) == pytest.approx(0.001)


# ------------------------------------------------------------- GraspTTA: 5 mm surface voxels
def test_grasptta_volume_counts_surface_voxels_inside_the_hand():
    """A 10 cm cube's surface voxels (5 mm, centres on multiples of 5 mm) inside a hand box
    that covers the slab x in [0.0426, 0.0574] of the +x face: the face layer x = 0.045 and
    0.05 ... count the voxel centres by hand."""
    obj = box_context((0.1, 0.1, 0.1))
    centres = V.surface_voxel_centres(obj, 0.005)
    assert np.allclose(np.round(centres / 0.005) * 0.005, centres)
    hv, hf = hand_box((0.0148, 0.0302, 0.0302), (0.05, 0.0, 0.0))
    inside = ((centres > hv.min(0)) & (centres < hv.max(0))).all(1).sum()
    got = V.grasptta_volume_cm3(hv, hf, obj)
    assert inside > 0
    assert got == pytest.approx(inside * 0.125, abs=1e-9)
    # it is a surface measure: a hand deep inside the cube, away from the surface, gives 0
    dv, df = hand_box((0.02, 0.02, 0.02), (0.0, 0.0, 0.0))
    assert V.grasptta_volume_cm3(dv, df, obj) == 0.0
    # 2 cm cube inside: 8 cm^3; HALO's grid starts one pitch below the overlap's lower corner, so
    # its samples lie on the three lower faces, counted or not by rounding: one layer, 1.2 cm^3
    assert V.halo_volume_cm3(dv, df, obj) == pytest.approx(8.0, abs=1.25)


# ------------------------------------------------------------------------ GraspTTA: contact
@pytest.mark.parametrize('gap, expected', [(-0.002, 100.0), (0.003, 100.0), (0.0049, 100.0),
                                           (0.0052, 0.0), (0.02, 0.0)])
def test_grasptta_contact_at_known_gap(gap, expected):
    """No hand model needed: a box 'hand' whose nearest face is ``gap`` from the object's +x
    face (negative: inside); in contact iff some vertex is inside or within 5 mm."""
    obj = box_context((0.05, 0.05, 0.05))
    hv, hf = hand_box((0.02, 0.02, 0.02), (0.025 + 0.01 + gap, 0.0, 0.0))
    m, = M.evaluate_grasps(hv, hf, obj, config=M.MetricsConfig(compute_volume=False))
    assert m.contact_grasptta_pct == expected
    assert m.iv_grasptta_cm3 is None and m.sim_displacement_cm is None    # opt-in


def test_peer_volumes_through_evaluate_grasps():
    obj = box_context((0.05, 0.05, 0.05))
    hv, hf = hand_box((0.05, 0.05, 0.05), (0.03, 0.0021, -0.0013))
    m, = M.evaluate_grasps(hv, hf, obj, config=M.MetricsConfig(compute_volume=False, peer_volumes=True))
    assert m.iv_halo_cm3 == pytest.approx(V.halo_volume_cm3(hv, hf, obj))
    assert m.iv_grasptta_cm3 == pytest.approx(V.grasptta_volume_cm3(hv, hf, obj))
    assert m.iv_grasptta_cm3 > 0


# ----------------------------------------------------------------------- simulation protocol
def test_default_simulation_settings_are_grasptta():
    c = M.MetricsConfig()
    assert (c.sim_steps, c.sim_dt, c.sim_solver_iterations, c.sim_gravity) == (35, 1 / 240, 150, 9.8)
    assert (c.sim_friction, c.sim_hand_restitution, c.sim_object_restitution) == (3.0, 0.0, 0.5)
    assert (c.sim_object_mass, c.sim_failed_cm, c.sim_decomposition) == (1.0, 10.0, 'vhacd')
    assert VHACD_PARAMS == {'resolution': 1000, 'concavity': 0.001, 'alpha': 0.05, 'beta': 0.0,
                            'planeDownsampling': 4, 'convexhullDownsampling': 4, 'pca': 0, 'mode': 0,
                            'maxNumVerticesPerCH': 64, 'minVolumePerCH': 0.0001}
    with pytest.raises(ValueError, match='sim_solver_iterations'):
        M.MetricsConfig(sim_solver_iterations=0)


@pytest.mark.slow
@pytest.mark.skipif(not M.pybullet_available(), reason='pybullet not installed')
def test_simulation_rest_fall_and_failure():
    """V-HACD cube of 4 cm: resting on a static slab it stays (< 5 mm); with no support it falls
    freely for 35 steps of 1/240 s: 0.5 g t^2 = 10.4 cm (a drop); a failed decomposition
    counts as 10 cm."""
    cfg = M.MetricsConfig(simulate=True, compute_volume=False)
    obj = box_context((0.04, 0.04, 0.04), n=500)
    support = trimesh.creation.box((0.2, 0.2, 0.02))
    support.apply_translation([0, 0, -0.02 - 0.01])                     # top face touches the cube
    rest = M.simulate_grasp(support.vertices, support.faces, obj, cfg)
    assert not rest.failed and rest.displacement_cm < 0.5              # V-HACD hull settles < 5 mm
    far_v, far_f = hand_box((0.02, 0.02, 0.02), (0.5, 0.0, 0.0))
    fall = M.simulate_grasp(far_v, far_f, obj, cfg)
    t = cfg.sim_steps * cfg.sim_dt
    assert fall.displacement_cm == pytest.approx(0.5 * 9.8 * t * t * 100.0, rel=0.03)
    assert fall.displacement_cm > 10.0
    m, = M.evaluate_grasps(far_v, far_f, obj, config=cfg)
    assert m.sim_drop_5cm_pct == 100.0 and m.sim_displacement_cm == pytest.approx(fall.displacement_cm)
    m, = M.evaluate_grasps(support.vertices, support.faces, obj, config=cfg)
    assert m.sim_drop_5cm_pct == 0.0
    broken = box_context((0.04, 0.04, 0.04), n=500)
    broken.cached(('sim_object', 'vhacd'), lambda: SimObject(np.zeros(3), error="test"))
    bad = M.simulate_grasp(support.vertices, support.faces, broken, cfg)
    assert bad.failed and bad.displacement_cm == 10.0


# ------------------------------------------------------------------ benchmark records/table
def _record(row, cell, **metrics):
    return {'row': row, 'cell': cell, 'request': 0, 'study': 'scales', **metrics}


def test_summaries_medians_and_the_peers_table():
    recs = [_record('GE-opt', ('a',), sim_displacement_cm=d, sim_drop_5cm_pct=100.0 * (d > 5),
                    iv_grasptta_cm3=1.0, iv_halo_cm3=0.5, contact_grasptta_pct=100.0)
            for d in (1.0, 2.0, 9.0)]
    s = records.summarize_records(recs)
    assert s['sim_displacement_cm']['median'] == 2.0 and s['sim_displacement_cm']['mean'] == 4.0
    assert s['sim_drop_5cm_pct']['mean'] == pytest.approx(100 / 3) and 'median' not in s['sim_drop_5cm_pct']
    assert set(records.PEER_METRIC_KEYS) == {'iv_grasptta_cm3', 'iv_halo_cm3', 'contact_grasptta_pct',
                                              'sim_drop_5cm_pct'}
    assert not set(records.PEER_METRIC_KEYS) & set(records.EXTRA_METRIC_KEYS)
    result = {'config': {'training_like': ['mug'], 'unseen': [], 'scales_training_like': [1.0],
                         'scales_unseen': [], 'num_points': 2048, 'expensive_per_request': 8,
                         'samples_per_request': 8},
              'quality': {'tables': {'peers': {'GE-opt': s}}}}
    paper = {'peers': {'source': 'src', 'rows': {'GrabNet': {'paper': 'p', 'iv_grasptta_cm3': {'mean': 15.5},
                                                             'sim_displacement_cm': {'mean': 2.34}}}}}
    text = peers_markdown(result, paper)
    ours = next(line for line in text.splitlines() if line.startswith('| Ours (GE-opt)'))
    assert '| 1.00 (0.00) | 0.50 (0.00) | 100.00 (0.00) | 4.00 (3.56) | 2.00 | 33.33 (0.00) | 3 |' in ours
    assert '| GrabNet | published | 15.50 | n/a | n/a | 2.34 |' in text


def test_set_parses_pipeline_fields():
    """``--set FIELD=VALUE`` (dcgrasp benchmark, bench_peer_metrics.py): numbers parsed, text
    kept, unknown fields refused by name."""
    from dcgrasp_ros.core.evaluation.pipelines import parse_pipeline_overrides
    assert parse_pipeline_overrides(['candidate_pool_scope=all', 'candidate_pool=3', 'eta=0.5']) == (
        ('candidate_pool_scope', 'all'), ('candidate_pool', 3), ('eta', 0.5))
    assert parse_pipeline_overrides(['refinement.tau_col=0.001', 'refinement.depenetrate=False']) == (
        ('refinement.tau_col', 0.001), ('refinement.depenetrate', False))
    with pytest.raises(ValueError, match='candidate_pool_scope'):
        parse_pipeline_overrides(['candidate_pool_scop=all'])
    with pytest.raises(ValueError, match='refinement.tau_col'):
        parse_pipeline_overrides(['refinement.tau=0.001'])


def test_set_reaches_the_refinement_config():
    """``refinement.FIELD`` overrides land in the pipeline's RefinementConfig, the others in
    the PipelineConfig, and the preset's iteration override still applies."""
    from dataclasses import replace
    from dcgrasp_ros.core.evaluation.pipelines import make_pipeline_config, parse_pipeline_overrides
    from dcgrasp_ros.core.evaluation.plan import BenchmarkConfig
    bench = replace(BenchmarkConfig(), pipeline_overrides=parse_pipeline_overrides(
        ['refinement.tau_col=0.001', 'refinement.w_col=40', 'candidate_pool=3']))
    notes = []
    cfg = make_pipeline_config(None, 'cpu', bench, notes=notes)
    assert (cfg.refinement.tau_col, cfg.refinement.w_col, cfg.candidate_pool) == (0.001, 40, 3)
    assert notes == []


def test_an_object_point_counts_inside_the_hand_only_where_its_winding_number_agrees():
    """A refined hand of the single-view protocol (the doorknob's far side from 55 deg; every
    hand vertex outside the object) whose closest face puts one doorknob point 12 mm inside
    the hand, where the hand's fingers press into each other: the point's winding number is 0,
    so the benchmark's penetration does not count it (it had made the published grasp 12.3 mm
    deep)."""
    from dcgrasp_ros.core import geometry
    from dcgrasp_ros.core.hand.model import load_hand_model
    from dcgrasp_ros.core.metrics.context import ObjectContext
    from pathlib import Path
    data = np.load(Path(__file__).parent / 'data' / 'self_touching_hand.npz')
    v, p = data['hand_vertices'].astype(np.float64), data['point']
    f = load_hand_model().faces.cpu().numpy()
    assert V.hand_distance(v, f)(p)[0][0] < -0.01                       # the closest face's sign
    assert abs(geometry.winding_number(v, f, p)[0]) < 0.1
    obj = ObjectContext(p, np.tile([0.0, 0.0, 1.0], (len(p), 1)))
    depths, _ = V.object_points_in_hand(v, f, obj)
    assert depths.size == 0
    # points 2 mm under the hand's surface, where the winding number says inside, still count
    n = geometry.vertex_normals(v, f)
    inner = (v - 0.002 * n)[::10]
    inner = inner[geometry.winding_number(v, f, inner) > 0.5]
    assert len(inner) > 50
    depths, _ = V.object_points_in_hand(v, f, ObjectContext(inner, np.tile([0.0, 0.0, 1.0], (len(inner), 1))))
    assert depths.size >= 0.9 * len(inner) and np.median(depths) == pytest.approx(0.002, abs=5e-4)


def test_the_intersection_volumes_count_only_where_the_hand_winds_round():
    """The self-touching hand of the test above, and a 6 mm ball in the hand's false inside:
    space whose closest hand face says "inside" (17.6 mm deep) but whose winding number is 0,
    where the fingers press into each other (the point with most such 2 mm grid neighbours;
    0.17 % of the hand's bounding box is so). No ball point is truly inside the hand, so all
    three volumes are 0; by the closest face alone HALO's counted it. A ball truly under the
    palm's surface keeps its volume."""
    from dcgrasp_ros.core import geometry
    from dcgrasp_ros.core.hand.model import load_hand_model
    from pathlib import Path
    data = np.load(Path(__file__).parent / 'data' / 'self_touching_hand.npz')
    v = data['hand_vertices'].astype(np.float64)
    f = load_hand_model().faces.cpu().numpy()
    hand = V.hand_distance(v, f)

    def ball(centre, radius):
        mesh = trimesh.creation.icosphere(3, radius)
        mesh.apply_translation(centre)
        pts, idx = trimesh.sample.sample_surface(mesh, 2000, seed=0)
        return M.ObjectContext(pts, mesh.face_normals[idx], mesh)

    centre = np.array([0.0149, -0.0425, -0.0271])
    d, inside = V.inside_hand(v, f, hand, centre[None])
    assert d[0] < -0.015 and not inside[0] and geometry.winding_number(v, f, centre[None])[0] < 0.5
    obj = ball(centre, 0.006)                                          # clear of the hand's surface
    sd = np.full(len(v), -1.0)                                         # HALO: computed anyway
    box = np.maximum(v.min(0), obj.bounds()[0]), np.minimum(v.max(0), obj.bounds()[1])
    closest_face_only = V.inside_both(V.halo_grid(*box, 0.001),
                                      [obj.signed_distance, lambda q: hand(q)[0]], 0.001)
    assert closest_face_only > 10                                      # what HALO's had counted
    assert V.halo_volume_cm3(v, f, obj, 0.001, hand, sd) == 0.0
    assert V.intersection_volume_cm3(v, f, obj, 0.002, hand) == 0.0
    assert V.grasptta_volume_cm3(v, f, obj, 0.002, hand) == 0.0
    # a ball under the palm's surface, where the hand truly is: its volume counts
    deep = np.array([0.0168, -0.0485, 0.0103])                         # 4 mm under the surface
    r = 0.9 * float(abs(hand(deep[None])[0][0]))
    assert geometry.winding_number(v, f, deep[None])[0] > 0.5 and r > 0.003
    obj = ball(deep, r)
    assert V.halo_volume_cm3(v, f, obj, 0.001, hand, sd) == pytest.approx(4 / 3 * np.pi * r ** 3 * 1e6, rel=0.15)
    assert V.intersection_volume_cm3(v, f, obj, 0.001, hand) > 0.0
