"""The pipeline's per-grasp metrics (:class:`GraspQuality`, ``GraspResult.metrics``), from the
measurements of :mod:`.measures` on the preprocessed object cloud."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.hand.model import hand_direction
from dcgrasp_ros.core.metrics.measures import CloudDistance, angle_error_deg, contact_share

CONTACT_THRESHOLD_M = 0.01
"""A grasp is in contact when a hand vertex lies within 1 cm of the object (paper F-Con)."""
UNCERTAIN_DEPTH_M = 0.01
"""A grasp is ``penetration_uncertain`` when its conservative depth bound exceeds this."""


@dataclass(frozen=True)
class GraspQuality:
    """Metrics of one refined grasp (metres, degrees); the ``init_*`` ones of its candidate.

    * ``max_penetration_m``: deepest hand vertex inside the object (normal-signed distance to
      the nearest object points, paper Sec. 3.1, with the refinement's robust sign: inside only
      when the ``refinement.sign_neighbours`` nearest points agree, see ``refinement``), >= 0;
    * ``in_contact``: some hand vertex within 1 cm of the surface; ``contact_ratio``: share of
      the hand vertices within 1 cm (V-Con);
    * ``root_distance_m`` achieved r; ``root_distance_error_m`` = |r - r_requested|;
    * ``angle_error_deg``: angle between the requested and the achieved hand direction;
    * ``profile_error_m``: weighted RMS profile error sqrt(L_ge) against the target profile;
    * ``failed`` / ``converged``: from the refinement;
    * single views (the request's viewpoint, estimated normals; ``geometry.visibility``):
      ``unobserved_contact_share``: the share of the hand's contact vertices (within 1 cm of
      the observed cloud, or behind it within its plausible thickness) that lie in unknown
      space, behind the observed surface (0 for a complete cloud); ``penetration_bound_m``:
      a conservative bound of the true depth, ``max(max_penetration_m, t)`` with ``t`` the
      largest depth of a hand vertex behind the observed surface along its view ray within
      the plausible thickness (there the object may be anywhere: ``max_penetration_m`` of
      those vertices is only their plausible depth); ``penetration_uncertain``: the bound
      exceeds 1 cm (the benchmark's Pen 1 cm: such a grasp is not reported clean) while the
      plausible depth does not.
    """

    max_penetration_m: float
    in_contact: bool
    contact_ratio: float
    root_distance_m: float
    root_distance_error_m: float
    angle_error_deg: float
    profile_error_m: float
    init_max_penetration_m: float
    init_profile_error_m: float
    init_root_distance_error_m: float
    init_angle_error_deg: float
    failed: bool
    converged: bool
    unobserved_contact_share: float = 0.0
    penetration_bound_m: float = float('nan')
    penetration_uncertain: bool = False

    def as_dict(self) -> dict:
        """``{name: float | bool}`` in field order (the result JSON's ``metrics`` object)."""
        return asdict(self)


METRIC_KEYS = tuple(f.name for f in fields(GraspQuality))
"""Names of the per-grasp metrics, in the JSON / npz order."""
INIT_KEYS = ('max_penetration_m', 'profile_error_m', 'root_distance_error_m', 'angle_error_deg')
"""The measurements also reported for the candidate, as ``init_<name>``."""


def weighted_profile_error(profile: Tensor, target: Tensor, delta: float) -> Tensor:
    """Weighted RMS profile error ``sqrt(L_ge)``, ``w = exp(-delta * target^2)``: ``(N, k)``
    measured and target profiles (m), ``delta`` per m^2 -> ``(N,)`` metres."""
    w = torch.exp(-delta * target ** 2)
    return torch.sqrt((w * (profile - target) ** 2).sum(1) / (w.sum(1) + 1e-9))


def hidden_measures(vertices: Tensor, dist: Tensor, penetration: Tensor, view,
                    margin_m: float) -> dict[str, Tensor]:
    """``unobserved_contact_share``, ``penetration_bound_m`` and ``penetration_uncertain``
    (N,) of hands ``vertices (N, S, 3)`` with distances ``dist (N, S)`` to the observed cloud
    and plausible depths ``penetration (N,)``, seen from ``view`` (a ``ViewRays``; None: a
    complete cloud). See :class:`GraspQuality`."""
    n, s = vertices.shape[:2]
    if view is None:
        zero = torch.zeros(n, dtype=vertices.dtype, device=vertices.device)
        return {'unobserved_contact_share': zero, 'penetration_bound_m': penetration,
                'penetration_uncertain': torch.zeros(n, dtype=torch.bool, device=vertices.device)}
    flat = vertices.detach().reshape(-1, 3).cpu().double().numpy()
    hit, front, thick = view.lookup(flat)
    t = np.linalg.norm(flat - view.viewpoint, axis=1) - front
    t = np.nan_to_num(t, nan=-1.0)
    unknown = hit & (t > margin_m) & (t < np.nan_to_num(thick, nan=0.0))
    as_t = lambda a, dt: torch.as_tensor(a.reshape(n, s), dtype=dt, device=vertices.device)  # noqa: E731
    unknown_t = as_t(unknown, torch.bool)
    contact = (dist <= CONTACT_THRESHOLD_M) | unknown_t                # (N, S)
    share = (contact & unknown_t).sum(1).to(vertices.dtype) / contact.sum(1).clamp_min(1)
    behind = as_t(np.where(unknown, t, 0.0), vertices.dtype).amax(1)   # (N,) metres
    bound = torch.maximum(penetration.to(vertices.dtype), behind)
    uncertain = (bound > UNCERTAIN_DEPTH_M) & (penetration <= UNCERTAIN_DEPTH_M)
    return {'unobserved_contact_share': share, 'penetration_bound_m': bound,
            'penetration_uncertain': uncertain}


@torch.no_grad()
def measure_grasps(vertices: Tensor, root: Tensor, hand, target_profile: Tensor,
                   direction: Tensor, root_distance: Tensor, cloud: CloudDistance,
                   penetration: Tensor, *, delta: float, view=None,
                   margin_m: float = 0.004) -> dict[str, list]:
    """Per-grasp measurements of N posed hands against the object ``cloud`` (tensors, the
    cloud's frame): ``vertices (N, S, 3)``, ``root (N, 3)`` joint 0, ``target_profile (N, k)``,
    requested unit ``direction (N, 3)`` and ``root_distance (N,)``, ``penetration (N,)`` (the
    refinement's robust one). One k-d tree query for all vertices. Returns ``{name: [N
    floats | bools]}`` for the names of :class:`GraspQuality` that are not ``init_*`` or from
    the refinement. ``view``: the single view's ``geometry.visibility.ViewRays`` (None: a
    complete cloud), ``margin_m`` its depth-noise margin (:func:`hidden_measures`)."""
    dist, idx = cloud.nearest(vertices)                                # (N, S) m, (N, S)
    sd = cloud.signed_distance(vertices, idx)                          # (N, S) m
    in_contact, ratio = contact_share(dist, CONTACT_THRESHOLD_M, inclusive=True)
    r_ach = geometry.root_distance(root, cloud.points)                 # (N,) m
    angle = angle_error_deg(direction, hand_direction(vertices, hand), normalise=False)
    cols = {
        'max_penetration_m': penetration.to(vertices.dtype), 'in_contact': in_contact,
        'contact_ratio': ratio, 'root_distance_m': r_ach,
        'root_distance_error_m': (r_ach - root_distance).abs(), 'angle_error_deg': angle,
        'profile_error_m': weighted_profile_error(sd[:, hand.profile_vertex_ids], target_profile,
                                                  delta),
        **hidden_measures(vertices, dist, penetration, view, margin_m),
    }
    out = {}
    for k, v in cols.items():
        arr = v.detach().cpu().numpy()
        out[k] = [bool(x) for x in arr] if arr.dtype == bool else [float(x) for x in arr]
    return out


def grasp_qualities(final: dict[str, list], init: dict[str, list], failed, converged
                    ) -> list[GraspQuality]:
    """One :class:`GraspQuality` per grasp from the :func:`measure_grasps` columns of the
    refined grasps and of their candidates, and the refinement's flags ``(N,)``."""
    return [GraspQuality(**{k: v[i] for k, v in final.items()},
                         **{'init_' + k: init[k][i] for k in INIT_KEYS},
                         failed=bool(failed[i]), converged=bool(converged[i]))
            for i in range(len(failed))]
