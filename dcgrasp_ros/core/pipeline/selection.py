"""Choosing the published (best) grasp of a request among its N refined grasps."""
from __future__ import annotations

import math

from dcgrasp_ros.core.metrics.quality import GraspQuality

__all__ = ['select_best']


def select_best(metrics: list[GraspQuality], tau_col: float, table_clearance=None,
                min_clearance_m: float = -0.005) -> int:
    """Best grasp: lowest penetration beyond ``tau_col`` (``max(max_penetration_m - tau_col,
    0)``); at equal penetration (e.g. every clean grasp) a grasp whose true depth is uncertain
    (``penetration_uncertain``: fingers deep in the unknown space behind a single view's
    observed surface) ranks after the certain ones, then the grasp with the smaller share of
    contacts on unobserved surface (``unobserved_contact_share``, in steps of 0.1) first; a
    grasp without contact after those with contact; the rest by the lowest weighted profile
    error. With a support plane
    (``table_clearance (N,)`` metres, see :mod:`.scene`), grasps whose hand and forearm stay
    at least ``min_clearance_m`` above it come first; when none does, the one that reaches
    least far below it."""
    def key(i):
        m = metrics[i]
        excess = max(float(m.max_penetration_m) - tau_col, 0.0)
        err = float(m.profile_error_m)
        hidden = float(getattr(m, 'unobserved_contact_share', 0.0))
        rank = (round(excess, 6), 1 if getattr(m, 'penetration_uncertain', False) else 0,
                round(hidden, 1) if math.isfinite(hidden) else 1.0, 0 if m.in_contact else 1,
                err if math.isfinite(err) else math.inf, i)
        if table_clearance is None:
            return rank
        c = float(table_clearance[i])
        below = 0.0 if c >= min_clearance_m else (min_clearance_m - c if math.isfinite(c) else math.inf)
        return (round(below, 6),) + rank
    return min(range(len(metrics)), key=key)
