"""Honest self-reported metrics of single views (``metrics.quality.hidden_measures``) and the
best-grasp choice that prefers observed contacts (``pipeline.selection.select_best``)."""
from dataclasses import replace

import numpy as np
import torch

from dcgrasp_ros.core.geometry.visibility import ViewRays
from dcgrasp_ros.core.metrics.quality import GraspQuality, hidden_measures
from dcgrasp_ros.core.pipeline.selection import select_best
from shapes import fibonacci_sphere

VIEW = np.array([0.5, 0.0, 0.0])


def view():
    pts, nrm = fibonacci_sphere(4000, 0.04)
    seen = ((VIEW - pts) * nrm).sum(1) > 0
    return ViewRays(pts[seen], VIEW)


def test_contacts_on_the_hidden_side_are_marked_and_bounded():
    """Two 'hands' of 3 vertices: one touching the observed front, one touching the hidden
    back (x = -R) and one 1.5 cm behind the front, inside the sphere."""
    rays = view()
    front = torch.tensor([[[0.041, 0.0, 0.0], [0.04, 0.005, 0.0], [0.2, 0.0, 0.0]]])
    back = torch.tensor([[[-0.041, 0.0, 0.0], [-0.041, 0.004, 0.0], [0.025, 0.0, 0.0]]])
    verts = torch.cat([front, back]).double()                          # (2, 3, 3)
    dist = torch.tensor([[0.001, 0.001, 0.16], [0.08, 0.08, 0.015]], dtype=torch.float64)
    plausible = torch.tensor([0.0, 0.015], dtype=torch.float64)
    out = hidden_measures(verts, dist, plausible, rays, 0.004)
    share = out['unobserved_contact_share']
    assert float(share[0]) == 0.0 and float(share[1]) == 1.0, share
    bound = out['penetration_bound_m']
    assert float(bound[0]) == 0.0 and 0.014 < float(bound[1]) < 0.09, bound
    assert out['penetration_uncertain'].tolist() == [False, False]     # depth already > 1 cm
    low = hidden_measures(verts, dist, torch.zeros(2, dtype=torch.float64), rays, 0.004)
    assert low['penetration_uncertain'].tolist() == [False, True]      # bound > 1 cm, plausible 0


def test_complete_clouds_report_nothing_hidden():
    verts = torch.zeros(2, 5, 3)
    out = hidden_measures(verts, torch.zeros(2, 5), torch.tensor([0.0, 0.003]), None, 0.004)
    assert out['unobserved_contact_share'].tolist() == [0.0, 0.0]
    assert torch.allclose(out['penetration_bound_m'], torch.tensor([0.0, 0.003]))
    assert out['penetration_uncertain'].tolist() == [False, False]


def quality(**kw):
    base = GraspQuality(max_penetration_m=0.0, in_contact=True, contact_ratio=0.1,
                        root_distance_m=0.08, root_distance_error_m=0.0, angle_error_deg=1.0,
                        profile_error_m=0.001, init_max_penetration_m=0.0,
                        init_profile_error_m=0.0, init_root_distance_error_m=0.0,
                        init_angle_error_deg=0.0, failed=False, converged=True)
    return replace(base, **kw)


def test_selection_prefers_certain_grasps_with_observed_contacts():
    uncertain = quality(penetration_uncertain=True, profile_error_m=0.0001)
    hidden = quality(unobserved_contact_share=0.8, profile_error_m=0.0005)
    seen = quality(unobserved_contact_share=0.1, profile_error_m=0.002)
    assert select_best([uncertain, hidden, seen], 0.002) == 2
    assert select_best([uncertain, hidden], 0.002) == 1
    deep = quality(max_penetration_m=0.01)
    assert select_best([deep, uncertain], 0.002) == 1                 # penetration first
    assert select_best([quality(), quality(profile_error_m=0.0001)], 0.002) == 1


def test_a_slightly_deeper_certain_grasp_beats_an_uncertain_one():
    """Within UNCERTAIN_TOLERANCE_M (2 mm) of extra depth beyond tau_col, the grasp whose depth is
    certain is published (an uncertain grasp's true depth may be much larger); beyond it, or
    below the table, the penetration still decides."""
    from dcgrasp_ros.core.pipeline.selection import UNCERTAIN_TOLERANCE_M
    uncertain = quality(max_penetration_m=0.0, penetration_uncertain=True)
    near = quality(max_penetration_m=0.002 + UNCERTAIN_TOLERANCE_M - 0.0005)
    far = quality(max_penetration_m=0.002 + UNCERTAIN_TOLERANCE_M + 0.0005)
    assert select_best([uncertain, near], 0.002) == 1
    assert select_best([uncertain, far], 0.002) == 0
    assert select_best([uncertain, far, near], 0.002) == 2
    assert select_best([uncertain, near], 0.002, table_clearance=[0.01, -0.02]) == 0
    assert select_best([uncertain, quality(penetration_uncertain=True, profile_error_m=0.0)], 0.002) == 1


def test_a_grasp_whose_depth_bound_exceeds_5_mm_is_chosen_like_an_uncertain_one():
    """The single-view protocol's torus from 55 deg: the grasp that looked 0.8 mm deep with a
    7 mm bound was truly 7.2 mm deep; the one at 1.6 mm with a 1.6 mm bound (within
    UNCERTAIN_TOLERANCE_M of extra depth beyond tau_col) is published instead. A complete
    cloud's bound is its depth: the order by penetration is unchanged."""
    from dcgrasp_ros.core.pipeline.selection import RISKY_BOUND_M
    risky = quality(max_penetration_m=0.0008, penetration_bound_m=RISKY_BOUND_M + 0.002)
    safe = quality(max_penetration_m=0.0016, penetration_bound_m=0.0016, profile_error_m=0.01)
    assert select_best([risky, safe], 0.001) == 1
    assert select_best([risky, quality(max_penetration_m=0.0045, penetration_bound_m=0.0045)],
                       0.001) == 0                                     # 3.7 mm deeper: not taken
    complete = [quality(max_penetration_m=d, penetration_bound_m=d) for d in (0.006, 0.007)]
    assert select_best(complete, 0.001) == 0
