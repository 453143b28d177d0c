"""Hand-object overlap: the signed distance to the closed hand mesh, the object points inside
the hand and the voxelised intersection volume."""
from __future__ import annotations

from typing import Optional

import numpy as np

from dcgrasp_ros.core import geometry
from dcgrasp_ros.core.metrics.context import ObjectContext
from dcgrasp_ros.core.metrics.measures import checked_array, checked_faces


def hand_distance(hand_vertices, hand_faces) -> geometry.MeshDistance:
    """Signed distance to the closed hand mesh (positive outside): closest triangle over the
    candidates of a kd-tree of surface samples, signed by that face (``MeshDistance``)."""
    import trimesh
    v = checked_array(hand_vertices, 'hand_vertices').reshape(-1, 3)
    f = checked_faces(hand_faces, v.shape[0])
    return geometry.MeshDistance(trimesh.Trimesh(v, f, process=False), num_samples=2 * len(f))


def inside_hand(v: np.ndarray, f: np.ndarray, hand: geometry.MeshDistance,
                q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(d (Q,), inside (Q,) bool)`` of points ``q (Q, 3)`` and the closed hand mesh ``v, f``:
    the distance to the closest hand face (``hand``, negative where that face says inside) and
    whether the point is inside, which needs that face's sign and the generalised winding
    number (``geometry.winding_number`` > 0.5) to agree. The closest face alone is wrong
    where a posed hand's fingers press into each other (see :func:`object_points_in_hand`);
    ``|d|`` is the distance to the hand's surface either way."""
    d = hand(q)[0]
    inside = d < 0.0
    if inside.any():
        inside[inside] = geometry.winding_number(v, f, q[inside]) > 0.5
    return d, inside


def intersection_volume_cm3(hand_vertices, hand_faces, obj: ObjectContext, pitch_m: float = 0.005,
                            hand: Optional[geometry.MeshDistance] = None) -> float:
    """Voxelised intersection volume (cm^3): centres of a ``pitch_m`` grid (anchored at the
    origin) over the overlap of the two bounding boxes, inside both the object and the closed
    hand mesh (:func:`inside_hand`); count x pitch^3."""
    v = checked_array(hand_vertices, 'hand_vertices').reshape(-1, 3)
    f = checked_faces(hand_faces, v.shape[0])
    ob = obj.bounds()
    lo = np.maximum(v.min(0), ob[0])
    hi = np.minimum(v.max(0), ob[1])
    if (hi <= lo).any():
        return 0.0
    i0 = np.floor(lo / pitch_m - 0.5).astype(int)
    i1 = np.ceil(hi / pitch_m - 0.5).astype(int)
    axes = [(np.arange(i0[k], i1[k] + 1) + 0.5) * pitch_m for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    centres = centres[((centres >= lo) & (centres <= hi)).all(1)]
    if centres.shape[0] == 0:
        return 0.0
    centres = centres[obj.signed_distance(centres) < 0.0]              # inside the object
    if centres.shape[0] == 0:
        return 0.0
    hand = hand if hand is not None else hand_distance(v, f)
    return float(inside_hand(v, f, hand, centres)[1].sum() * pitch_m ** 3 * 1e6)


def object_points_in_hand(v: np.ndarray, f: np.ndarray, obj: ObjectContext,
                          hand: Optional[geometry.MeshDistance] = None):
    """Depths (m) of the object points lying inside the closed hand mesh ``v (S, 3)``,
    ``f (F, 3)``, and the hand's ``MeshDistance`` (``hand`` if given, else built only when
    some object point lies in the hand's bounding box; None when none does).

    The depth is the distance to the closest hand face; a point counts as inside when that
    face's sign says so and its generalised winding number (``geometry.winding_number``)
    agrees (> 0.5). The closest face alone can be wrong where a posed hand intersects itself
    (fingers pressed into each other or into the palm): on the single-view protocol (issue
    13) a doorknob point with winding number 0 came out 12.3 mm "inside" a hand whose every
    vertex was outside the object, and a can's rim points 30.5 mm."""
    pts = obj.points
    pts = pts[((pts >= v.min(0)) & (pts <= v.max(0))).all(1)]
    if not pts.shape[0]:
        return np.zeros(0), hand
    hand = hand if hand is not None else hand_distance(v, f)
    d, inside = inside_hand(v, f, hand, pts)
    return -d[inside], hand


# ---------------------------------------------------------------------- the peers' volumes
def surface_voxel_centres(obj: ObjectContext, pitch_m: float) -> np.ndarray:
    """Centres ``(K, 3)`` of the ``pitch_m`` voxels the object's surface occupies (grid anchored
    at the origin): trimesh's surface voxelisation of the mesh (``mesh.voxelized``, what
    GraspTTA voxelises), or the voxels of the cloud points without a mesh. Cached per object."""
    def build() -> np.ndarray:
        if obj.mesh is not None:
            return np.asarray(obj.mesh.voxelized(pitch=pitch_m).points, dtype=np.float64)
        return np.unique(np.round(obj.points / pitch_m), axis=0) * pitch_m
    return obj.cached(('surface_voxels', float(pitch_m)), build)


def grasptta_volume_cm3(hand_vertices, hand_faces, obj: ObjectContext, pitch_m: float = 0.005,
                        hand: Optional[geometry.MeshDistance] = None) -> float:
    """GraspTTA's intersection volume (cm^3): the object's surface voxels (pitch 5 mm,
    :func:`surface_voxel_centres`) whose centres lie inside the closed hand mesh, count x
    pitch^3. Inside: :func:`inside_hand` (GraspTTA uses trimesh's ray test; the closest face's
    sign agrees with it for a closed hand without self-intersections, the winding number also
    where the fingers press into each other)."""
    v = checked_array(hand_vertices, 'hand_vertices').reshape(-1, 3)
    f = checked_faces(hand_faces, v.shape[0])
    centres = surface_voxel_centres(obj, pitch_m)
    centres = centres[((centres >= v.min(0)) & (centres <= v.max(0))).all(1)]
    if centres.shape[0] == 0:
        return 0.0
    hand = hand if hand is not None else hand_distance(v, f)
    return float(inside_hand(v, f, hand, centres)[1].sum() * pitch_m ** 3 * 1e6)


def halo_grid(lo: np.ndarray, hi: np.ndarray, pitch_m: float) -> list:
    """HALO's sample axes over the box ``[lo, hi]``: from ``lo - pitch`` in steps of the pitch,
    ``int((hi - lo + 2 pitch) / pitch) + 1`` samples per axis (``uniform_box_sampling``)."""
    start = lo - pitch_m
    counts = ((hi - lo + 2.0 * pitch_m) / pitch_m).astype(int) + 1
    return [start[k] + np.arange(counts[k]) * pitch_m for k in range(3)]


def halo_volume_cm3(hand_vertices, hand_faces, obj: ObjectContext, pitch_m: float = 0.001,
                    hand: Optional[geometry.MeshDistance] = None,
                    vertex_distance: Optional[np.ndarray] = None) -> float:
    """HALO's intersection volume (cm^3, ``utils/intersection.py``): 0 when no hand vertex is
    inside the object (``vertex_distance (S,)``: their object signed distances, computed when
    not given); else the samples of :func:`halo_grid` at 1 mm over the overlap of the two
    bounding boxes that are inside both the hand (:func:`inside_hand`) and the object, count x
    pitch^3. The grid is
    decided coarse to fine (:func:`inside_both`), which gives the same count as testing every
    sample."""
    v = checked_array(hand_vertices, 'hand_vertices').reshape(-1, 3)
    f = checked_faces(hand_faces, v.shape[0])
    sd = obj.signed_distance(v) if vertex_distance is None else np.asarray(vertex_distance)
    if not (sd < 0.0).any():
        return 0.0
    ob = obj.bounds()
    lo, hi = np.maximum(v.min(0), ob[0]), np.minimum(v.max(0), ob[1])
    if (hi <= lo).any():
        return 0.0
    hand = hand if hand is not None else hand_distance(v, f)
    axes = halo_grid(lo, hi, pitch_m)

    def hand_signed(q: np.ndarray) -> np.ndarray:          # |d| kept: still 1-Lipschitz
        d, inside = inside_hand(v, f, hand, q)
        return np.where(inside, -np.abs(d), np.abs(d))
    count = inside_both(axes, [obj.signed_distance, hand_signed], pitch_m)
    return float(count * pitch_m ** 3 * 1e6)


def inside_both(axes: list, distances: list, pitch_m: float, block: int = 16, margin_m: float = 0.002) -> int:
    """Number of grid samples (the product of the three ``axes``) where every signed distance
    function of ``distances`` is negative, decided coarse to fine: each function is 1-Lipschitz
    (an exact distance), so on a block of samples whose centre sample has ``|d|`` above the
    block's half diagonal (plus ``margin_m``, for the candidate-face approximation of
    ``MeshDistance`` far from the surface and the sign at a self-touching hand) every sample
    shares the centre's sign; the other blocks are split in eight until single samples are
    tested. The count is that of testing every sample (checked in the tests)."""
    n = np.array([len(a) for a in axes])
    offsets = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing='ij'), -1).reshape(-1, 3)   # (8, 3)
    lo = np.stack(np.meshgrid(*[np.arange(0, k, block) for k in n], indexing='ij'), -1).reshape(-1, 3)
    size, count = block, 0
    while lo.shape[0]:
        hi = np.minimum(lo + size, n) - 1                                # (B, 3) last index
        mid = (lo + hi) // 2
        centre = np.stack([axes[k][mid[:, k]] for k in range(3)], -1)  # (B, 3) metres
        reach = np.linalg.norm(np.maximum(mid - lo, hi - mid), axis=1) * pitch_m + margin_m
        keep = np.ones(lo.shape[0], bool)                              # not outside any
        inside = np.ones(lo.shape[0], bool)                            # surely inside all
        for dist in distances:
            d = np.full(lo.shape[0], np.inf)
            d[keep] = dist(centre[keep])
            keep &= (d < 0.0) if size == 1 else (d <= reach)
            inside &= d < -reach
        full = keep & (inside | (size == 1))
        count += int(np.prod(hi[full] - lo[full] + 1, axis=1).sum())
        if size == 1:
            break
        split = lo[keep & ~full]
        size //= 2
        lo = (split[:, None, :] + offsets[None] * size).reshape(-1, 3)
        lo = lo[(lo < n).all(1)]
    return count
