"""Choosing the published (best) grasp of a request among its N refined grasps."""
from __future__ import annotations

import math

from dcgrasp_ros.core.metrics.quality import GraspQuality

__all__ = ['select_best', 'UNCERTAIN_TOLERANCE_M', 'RISKY_BOUND_M']

UNCERTAIN_TOLERANCE_M = 0.002
"""A grasp whose true depth is certain is preferred to a ``penetration_uncertain`` one that
looks at most this much less deep in the cloud (see :func:`select_best`)."""
RISKY_BOUND_M = 0.005
"""For the choice (not the reported flag), a grasp whose ``penetration_bound_m`` exceeds this
counts as uncertain too: on the single-view protocol the published grasps more than 5 mm deep
went 1 -> 0 of 72 (the torus seen from 55 deg: plausible depth 0.8 mm, bound 7.0, true 7.2; the
grasp published instead had a 1.6 mm bound), while the mean depth of the published grasps
rose 0.68 -> 0.81 mm (BENCHMARKS.md, "Curled fingers instead of a lifted wrist")."""


def select_best(metrics: list[GraspQuality], tau_col: float, table_clearance=None,
                min_clearance_m: float = -0.005) -> int:
    """Best grasp: lowest penetration beyond ``tau_col`` (``max(max_penetration_m - tau_col,
    0)``); at equal penetration (e.g. every clean grasp) a grasp whose true depth is uncertain
    (``penetration_uncertain``: fingers deep in the unknown space behind a single view's
    observed surface) ranks after the certain ones, then the grasp with the smaller share of
    contacts on unobserved surface (``unobserved_contact_share``, in steps of 0.1) first; a
    grasp without contact after those with contact; the rest by the lowest weighted profile
    error. When that grasp is uncertain, the best certain grasp is published instead if it is
    at most ``UNCERTAIN_TOLERANCE_M`` deeper beyond ``tau_col`` (on the single-view protocol an
    uncertain grasp that looked 1.4 mm deep was 5.4 mm deep, a certain one at 2.5 mm was 3.0
    mm). Here a single view's grasp also counts as uncertain when its conservative depth bound
    exceeds ``RISKY_BOUND_M`` (for a complete cloud the bound is the depth itself, which the
    penetration key already orders). With a support plane (``table_clearance (N,)`` metres, see :mod:`.scene`), grasps
    whose hand and forearm stay at least ``min_clearance_m`` above it come first; when none
    does, the one that reaches least far below it."""
    def excess(i):
        return max(float(metrics[i].max_penetration_m) - tau_col, 0.0)

    def below(i):
        if table_clearance is None:
            return 0.0
        c = float(table_clearance[i])
        return 0.0 if c >= min_clearance_m else (min_clearance_m - c if math.isfinite(c) else math.inf)

    def key(i):
        m = metrics[i]
        err = float(m.profile_error_m)
        hidden = float(getattr(m, 'unobserved_contact_share', 0.0))
        return (round(below(i), 6), round(excess(i), 6), 1 if uncertain(i) else 0,
                round(hidden, 1) if math.isfinite(hidden) else 1.0, 0 if m.in_contact else 1,
                err if math.isfinite(err) else math.inf, i)

    def uncertain(i):
        bound = float(getattr(metrics[i], 'penetration_bound_m', float('nan')))
        return (bool(getattr(metrics[i], 'penetration_uncertain', False))
                or (math.isfinite(bound) and bound > RISKY_BOUND_M))

    best = min(range(len(metrics)), key=key)
    if not uncertain(best):
        return best
    certain = [i for i in range(len(metrics))
               if not uncertain(i) and round(below(i), 6) == round(below(best), 6)
               and excess(i) <= excess(best) + UNCERTAIN_TOLERANCE_M]
    return min(certain, key=key) if certain else best
