"""Grasp energy-based refinement of candidate hand poses (DCGrasp paper Sec. 3.3).

A candidate ``(gamma_hat, theta_hat)`` (translation, axis-angle pose; shape ``beta`` fixed) is
refined against a target Distance Profile ``D_hat (k)`` and a target root distance ``r_hat`` by
minimising, per candidate and batched over candidates with Adam,

    L_opt = L_ge + w_root L_root + w_reg L_reg + w_col L_col + w_limit L_limit          (Eq. 9)

* ``L_ge`` (Eq. 10-11), the distance-aware grasp energy::

      w_i  = exp(-delta * D_hat_i^2)                     (delta = 5000 per m^2)
      L_ge = sum_i w_i (D_opt_i - D_hat_i)^2 / (sum_i w_i + 1e-9)

  with ``D_opt`` recomputed at every step from the posed hand: the signed distance
  ``<n_nn, v - p_nn>`` of the k profile vertices to their nearest object point (the formula of
  ``geometry.signed_distance`` / ``geometry.distance_profile``; the tests check they agree).
* ``L_root = (r_opt - r_hat)^2``, ``r`` = distance from the root joint (joint 0, wrist) to the
  nearest object point (``geometry.root_distance``).
* ``L_reg = sum_{j=1..15} ||theta_opt^j - theta_hat^j||^2`` over the LOCAL joint rotations
  (the global orientation ``pose[:, 0]`` is free).
* ``L_col`` (Eq. 13-14), both directions, penalising only the excess over ``tau_col``::

      hand -> object: d_h = <N_obj[nn(h)], h - O[nn(h)]>    for the profile + collision vertices
      object -> hand: d_o = <N_hand[nn(o)], o - H[nn(o)]>   for the (subsampled) object points
      L_col = sum max(-d_h - tau, 0)^2 + sum max(-d_o - tau, 0)^2

* ``L_limit = hand.joint_limit_violation(pose)`` (sum of squared excess over the anatomical
  limits), because a refined grasp that breaks a finger is not a grasp.

Speed: the object cloud is subsampled to ``max_object_points`` points (uniformly at random,
from the caller's generator; the full cloud is used for the final penetration check), the
energy uses only the k profile vertices, and collisions a fixed, farthest-point-sampled subset
of ``num_collision_vertices`` further hand vertices; only those vertices are skinned inside the
loop (``_SubsetSkin``: the hand model's kinematics with beta fixed, FK batched per tree
depth). Nearest neighbours come from scipy k-d trees on CPU (one query for the whole batch,
``nn_refresh`` sets how often the correspondences are recomputed) and from brute force on
CUDA. All candidates are optimised in one batch (no Python loop over candidates).

Deep starts: before the loop, candidates deeper than ``tau_col`` are pushed out rigidly along
the mean object normal at their penetrating vertices (``depenetrate``), so that the optimiser
does not have to escape by contorting the fingers.

Robustness: losses pass through ``nan_to_num``; gradients are sanitised (non-finite entries
zeroed) and clipped per candidate; the result is the best finite iterate of each candidate
(lowest ``L_opt``). A candidate whose final maximum penetration (hand vertices into the full
object cloud) exceeds ``tau_col + fail_margin_m`` is reported ``failed``.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from torch import Tensor

from . import geometry
from .constants import NUM_BETAS, NUM_JOINTS
from .lbs import pose_features
from .rotation import axis_angle_to_matrix

__all__ = ['RefinementConfig', 'RefinementResult', 'refine', 'collision_vertex_ids',
           'penetration_depth', 'LOSS_NAMES']

LOSS_NAMES = ('ge', 'root', 'reg', 'col', 'limit', 'total')
"""Keys of ``RefinementResult.losses`` (each a ``(B,)`` tensor, unweighted terms + total)."""


@dataclass(frozen=True)
class RefinementConfig:
    """Hyper-parameters of the refinement (paper Sec. 3.3). Units: metres, radians.

    The paper gives delta = 5000; it does not publish the weights, which were chosen here so
    that 1 mm of profile error, 1 mm of root-distance error, ~0.03 rad of local-joint drift and
    ~0.1 mm of excess penetration cost about the same.
    """

    iterations: int = 120
    """Maximum Adam steps per call (all candidates stop early once converged)."""
    lr: float = 1.5e-2
    """Adam step size of the axis-angle pose (rad per step)."""
    translation_lr: float = 2.5e-3
    """Adam step size of the translation (m per step)."""
    final_lr_fraction: float = 0.1
    """Cosine decay of both step sizes down to this fraction at the last iteration."""
    delta: float = 5000.0
    """Fall-off of the distance-aware weights w_i = exp(-delta D_hat_i^2), per m^2 (paper)."""
    w_root: float = 1.0
    """Weight of L_root (m^2)."""
    w_reg: float = 1e-3
    """Weight of L_reg (rad^2)."""
    w_col: float = 20.0
    """Weight of L_col (sum of squared excess depths, m^2)."""
    w_limit: float = 0.1
    """Weight of the joint-limit violation (rad^2)."""
    tau_col: float = 0.002
    """Penetration tolerance tau_col (m); only depth beyond it is penalised."""
    tol: float = 1e-3
    """Early stopping: a candidate has converged when its best L_opt improved by less than
    ``tol`` (relative) + ``abs_tol`` for ``patience`` consecutive steps."""
    abs_tol: float = 1e-9
    """Absolute part of the early-stopping threshold (m^2)."""
    patience: int = 20
    """Steps without sufficient improvement before a candidate is frozen."""
    min_iterations: int = 30
    """No candidate stops before this many steps."""
    max_object_points: int = 512
    """Object points used inside the loop (random subset of the cloud when larger)."""
    num_collision_vertices: int = 256
    """Hand vertices (besides the k profile vertices) used for collisions (FPS subset)."""
    nn_refresh: int = 1
    """Nearest-neighbour correspondences are recomputed every ``nn_refresh`` steps (1: every
    step); the signed distances themselves are recomputed from the posed hand every step."""
    depenetrate: bool = True
    """Before the loop, candidates whose vertices are deeper than tau_col inside the object are
    translated rigidly out along the depth-weighted mean object normal at those vertices (the
    smallest of 2, 4, ..., 128 mm that clears them), so a candidate that starts deep inside does
    not have to escape by contorting its fingers."""
    max_grad_norm: float = 1.0
    """Per-candidate gradient-norm clip (after the non-finite entries are zeroed)."""
    fail_margin_m: float = 1e-3
    """A result is ``failed`` when its max penetration exceeds tau_col + this margin."""

    def __post_init__(self):
        def check(name, ok, rng):
            if not ok:
                raise ValueError(f'RefinementConfig.{name}={getattr(self, name)!r} is out of '
                                 f'range; accepted: {rng}')
        check('iterations', isinstance(self.iterations, int) and 0 <= self.iterations <= 100000,
              'integer in [0, 100000]')
        for name in ('lr', 'translation_lr', 'delta'):
            v = getattr(self, name)
            check(name, isinstance(v, (int, float)) and math.isfinite(v) and v > 0, '> 0')
        check('final_lr_fraction', 0.0 < self.final_lr_fraction <= 1.0, '(0, 1]')
        for name in ('w_root', 'w_reg', 'w_col', 'w_limit', 'tau_col', 'tol', 'abs_tol',
                     'fail_margin_m'):
            v = getattr(self, name)
            check(name, isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, '>= 0')
        check('patience', isinstance(self.patience, int) and self.patience >= 1, 'integer >= 1')
        check('min_iterations', isinstance(self.min_iterations, int) and self.min_iterations >= 0,
              'integer >= 0')
        check('max_object_points', isinstance(self.max_object_points, int)
              and self.max_object_points >= 16, 'integer >= 16')
        check('num_collision_vertices', isinstance(self.num_collision_vertices, int)
              and self.num_collision_vertices >= 0, 'integer >= 0')
        check('nn_refresh', isinstance(self.nn_refresh, int) and self.nn_refresh >= 1,
              'integer >= 1')
        check('max_grad_norm', self.max_grad_norm > 0 and math.isfinite(self.max_grad_norm), '> 0')

    def replace(self, **changes) -> 'RefinementConfig':
        """A copy with some fields changed (validated)."""
        names = {f.name for f in fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise ValueError(f'unknown RefinementConfig fields {sorted(unknown)}; '
                             f'accepted: {sorted(names)}')
        values = {n: getattr(self, n) for n in names}
        values.update(changes)
        return RefinementConfig(**values)


@dataclass
class RefinementResult:
    """Refined candidates (best finite iterate of each) and diagnostics.

    ``losses`` and ``initial_losses`` hold the unweighted terms ``ge, root, reg, col, limit``
    and the weighted ``total`` (each ``(B,)``), at the returned and at the caller's candidate
    (before the push-out of ``RefinementConfig.depenetrate``). Since the initial iterate is a
    candidate for "best" too, ``losses['total']`` never exceeds the loss at the start of the
    loop.
    """

    translation: Tensor            # (B, 3) metres
    pose: Tensor                   # (B, 16, 3) axis-angle, pose[:, 0] global orientation
    losses: dict                   # name -> (B,)
    iterations: int                # optimisation steps run (the batch stops when all converged)
    converged: Tensor              # (B,) bool: stopped early on the convergence criterion
    failed: Tensor = None          # (B,) bool: max penetration > tau_col + fail_margin_m
    max_penetration_m: Tensor = None  # (B,) deepest hand vertex inside the (full) object cloud
    initial_losses: dict = field(default_factory=dict)
    initial_max_penetration_m: Tensor = None  # (B,)
    steps: Tensor = None           # (B,) long: step at which each candidate stopped


# --------------------------------------------------------------------------------------------
# helpers


def _tensor(x, name, dtype, device) -> Tensor:
    try:
        t = torch.as_tensor(x, dtype=dtype, device=device)
    except Exception as exc:  # noqa: BLE001 - re-raised as a clear ValueError
        raise ValueError(f'{name} must be array-like numbers, got {type(x).__name__}') from exc
    return t


def _check_finite(t: Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).sum())
        raise ValueError(f'{name} contains {bad} non-finite value(s); accepted: finite numbers')


_COLLISION_IDS_CACHE: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()


def collision_vertex_ids(hand, num: int) -> Tensor:
    """Fixed subset of ``num`` hand vertices for collisions: farthest-point sampling on the
    zero-shape rest mesh among the vertices that are not profile vertices (those are always
    used). Deterministic; cached per hand model. Returns LongTensor (num',) on the hand device.
    """
    key = int(num)
    per_hand = _COLLISION_IDS_CACHE.setdefault(hand, {})
    if key in per_hand:
        return per_hand[key]
    device = hand.faces.device
    with torch.no_grad():
        dtype = _hand_dtype(hand)
        rest = hand.rest_vertices(torch.zeros(1, NUM_BETAS, dtype=dtype, device=device))[0]
    rest = rest.detach().cpu().double().numpy()               # (S, 3) metres
    mask = np.ones(rest.shape[0], dtype=bool)
    mask[hand.profile_vertex_ids.cpu().numpy()] = False
    cand = np.nonzero(mask)[0]
    num = min(key, cand.size)
    chosen = np.empty(num, dtype=np.int64)
    if num > 0:
        pts = rest[cand]
        centre = pts.mean(0)
        cur = int(np.argmax(((pts - centre) ** 2).sum(1)))
        mind = np.full(cand.size, np.inf)
        for i in range(num):
            chosen[i] = cur
            mind = np.minimum(mind, ((pts - pts[cur]) ** 2).sum(1))
            cur = int(np.argmax(mind))
        chosen = cand[chosen]
    ids = torch.as_tensor(np.sort(chosen), dtype=torch.long, device=device)
    per_hand[key] = ids
    return ids


def _hand_dtype(hand) -> torch.dtype:
    for t in list(hand.parameters()) + list(hand.buffers()):
        if t.is_floating_point():
            return t.dtype
    return torch.float32


def penetration_depth(vertices: Tensor, points: Tensor, normals: Tensor,
                      _nn: '_NearestNeighbours | None' = None) -> Tensor:
    """Deepest hand vertex inside the object: ``max(0, max_v -<n_nn, v - p_nn>)`` with the
    nearest object point ``p_nn`` (the signed distance of ``geometry.signed_distance``).

    vertices (B, S, 3), points (P, 3), normals (P, 3) -> (B,) metres.
    """
    with torch.no_grad():
        nn = _nn if _nn is not None else _NearestNeighbours(points)
        idx = nn.to_object(vertices).to(vertices.device)               # (B, S)
        sd = ((vertices - points[idx]) * normals[idx]).sum(-1)         # (B, S) metres
        sd = torch.nan_to_num(sd, nan=0.0, posinf=0.0, neginf=0.0)
        return (-sd).clamp_min(0.0).amax(dim=1)


def _levels(parents) -> list[tuple[Tensor, Tensor]]:
    """Joints grouped by depth in the kinematic tree: [(joint ids, parent ids), ...] for
    depth 1, 2, ... (the root, depth 0, is handled separately)."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    out = []
    for lvl in range(1, max(depth) + 1):
        js = [j for j in range(len(parents)) if depth[j] == lvl]
        out.append((torch.tensor(js), torch.tensor([parents[j] for j in js])))
    return out


class _SubsetSkin:
    """Linear blend skinning of a fixed vertex subset with ``beta`` fixed (the loop's hand).

    The same kinematics as ``HandModel.forward`` (MANO: ``pose[:, 0]`` about the rest root
    joint, the same skinning weights and pose blend shapes, translation last), evaluated only
    for the ``ids`` vertices and with the forward kinematics batched per tree depth (3 steps
    for MANO instead of 15). Their normals are the rest-pose mesh normals rotated by the
    blended skinning rotation (the usual LBS normal approximation; exact for rigidly attached
    vertices), which is all the collision sign test needs. The tests compare both against
    ``HandModel.forward``.
    """

    def __init__(self, hand, shape: Tensor, ids: Tensor):
        B = shape.shape[0]
        with torch.no_grad():
            zeros_t = torch.zeros(B, 3, dtype=shape.dtype, device=shape.device)
            zeros_p = torch.zeros(B, NUM_JOINTS, 3, dtype=shape.dtype, device=shape.device)
            rest = hand(zeros_t, zeros_p, shape)                        # zero pose = v_shaped
            v_shaped = hand.rest_vertices(shape)                        # (B, S, 3) metres
            self.j_rest = torch.einsum('bsk,js->bjk', v_shaped, hand.J_regressor)  # (B, 16, 3)
            self.v = v_shaped[:, ids].contiguous()                      # (B, M, 3)
            self.n = rest.normals[:, ids].contiguous()                  # (B, M, 3)
            self.w = hand.weights[ids].contiguous()                     # (M, 16)
            pd = getattr(hand, 'posedirs', None)
            self.pd = None
            if pd is not None:
                S = hand.num_vertices
                self.pd = pd.reshape(pd.shape[0], S, 3)[:, ids].reshape(pd.shape[0], -1)
        dev = shape.device
        self.levels = [(j.to(dev), p.to(dev)) for j, p in _levels(hand.parents)]
        # bone vectors J_j - J_parent(j) at rest, per level
        self.bones = [self.j_rest[:, j] - self.j_rest[:, p] for j, p in self.levels]

    def __call__(self, translation: Tensor, pose: Tensor):
        B, J = pose.shape[:2]
        rot = axis_angle_to_matrix(pose)                                # (B, 16, 3, 3)
        v = self.v
        if self.pd is not None:
            v = v + (pose_features(rot) @ self.pd).view(B, -1, 3)      # pose blend shapes
        Rw = [None] * J
        # world rotations and posed joints, one tree level at a time
        R_all = rot.new_empty(B, J, 3, 3)
        P_all = rot.new_empty(B, J, 3)
        R_all[:, 0] = rot[:, 0]
        P_all[:, 0] = self.j_rest[:, 0]
        R_all = R_all.clone()
        P_all = P_all.clone()
        for (js, ps), bone in zip(self.levels, self.bones):
            Rp = R_all[:, ps]                                           # (B, n, 3, 3)
            R_all = R_all.index_copy(1, js, Rp @ rot[:, js])
            P_all = P_all.index_copy(1, js, P_all[:, ps] + (Rp @ bone[..., None])[..., 0])
        del Rw
        # skinning transforms x -> R_j (x - J_j) + P_j, blended per vertex
        t = P_all - (R_all @ self.j_rest[..., None])[..., 0]            # (B, 16, 3)
        A = torch.cat([R_all.reshape(B, J, 9), t], dim=-1)              # (B, 16, 12)
        T = (self.w @ A)                                                # (B, M, 12)
        R = T[..., :9].reshape(B, -1, 3, 3)                             # (B, M, 3, 3)
        verts = (R @ v[..., None])[..., 0] + T[..., 9:] + translation[:, None]  # (B, M, 3) m
        nrm = (R @ self.n[..., None])[..., 0]                           # (B, M, 3)
        nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        root = P_all[:, 0] + translation                                # (B, 3) wrist
        return verts, nrm, root


class _NearestNeighbours:
    """Nearest-neighbour indices for the loop. CPU: scipy k-d trees (a static one on the
    object; one tree over all candidates' hand vertices, each candidate shifted by its own
    100 m offset so that no query can reach another candidate, i.e. one call for the batch);
    CUDA: brute force (``geometry.nearest_neighbor``)."""

    _OFFSET_M = 100.0

    def __init__(self, points: Tensor):
        self.points = points                                            # (P, 3)
        self.cpu = points.device.type == 'cpu'
        if self.cpu:
            from scipy.spatial import cKDTree
            self._kdtree = cKDTree
            self.tree = cKDTree(points.detach().double().numpy())

    def to_object(self, query: Tensor) -> Tensor:
        """query (B, Q, 3) -> (B, Q) indices of the nearest object point."""
        B, Q = query.shape[:2]
        if not self.cpu:
            return geometry.nearest_neighbor(query.detach(),
                                             self.points.unsqueeze(0).expand(B, -1, -1))[0]
        q = query.detach().double().numpy().reshape(-1, 3)
        _, idx = self.tree.query(q, k=1)
        return torch.from_numpy(idx.reshape(B, Q).astype(np.int64)).to(query.device)

    def to_hand(self, verts: Tensor) -> Tensor:
        """verts (B, M, 3) -> (B, P) index of each object point's nearest hand vertex."""
        B, M = verts.shape[:2]
        P = self.points.shape[0]
        if not self.cpu:
            return geometry.nearest_neighbor(self.points.unsqueeze(0).expand(B, -1, -1),
                                             verts.detach())[0]
        off = np.zeros((B, 1, 3))
        off[:, 0, 0] = np.arange(B) * self._OFFSET_M
        v = verts.detach().double().numpy() + off                       # (B, M, 3)
        o = self.points.detach().double().numpy()[None] + off           # (B, P, 3)
        _, idx = self._kdtree(v.reshape(-1, 3)).query(o.reshape(-1, 3), k=1)
        idx = idx.reshape(B, P) - (np.arange(B) * M)[:, None]
        return torch.from_numpy(idx.astype(np.int64)).to(verts.device)


class _Energy:
    """Evaluates the per-candidate terms of L_opt on the subset hand (the loop's objective)."""

    def __init__(self, hand, shape, target_profile, target_root, pose_hat, points, normals,
                 config, query_ids):
        self.hand = hand
        self.target = target_profile                              # (B, k) metres
        self.target_root = target_root                            # (B,) metres
        self.pose_hat = pose_hat                                  # (B, 16, 3) rad
        self.points = points                                      # (P', 3)
        self.normals = normals                                    # (P', 3)
        self.cfg = config
        self.k = target_profile.shape[1]
        self.skin = _SubsetSkin(hand, shape, query_ids)           # profile ids first
        self.nn = _NearestNeighbours(points)
        w = torch.exp(-config.delta * target_profile ** 2)        # (B, k)
        self._idx_h = self._idx_o = None
        self.w = w
        self.w_norm = w.sum(1) + 1e-9                             # (B,)

    def __call__(self, translation, pose, refresh: bool = True) -> dict:
        """Per-candidate terms (B,) each. ``refresh``: recompute the nearest-neighbour
        correspondences (else the previous ones are reused; distances are always recomputed
        from the current hand)."""
        cfg = self.cfg
        verts, vnorm, root = self.skin(translation, pose)         # (B, k+M, 3) x2, (B, 3)
        B = verts.shape[0]
        pts_b = self.points.unsqueeze(0).expand(B, -1, -1)        # (B, P', 3) view
        if refresh or self._idx_h is None:
            self._idx_h = self.nn.to_object(verts)                 # (B, k+M)
            self._idx_o = self.nn.to_hand(verts)                   # (B, P')
        # hand -> object signed distances <n_obj, h - o> (geometry.signed_distance's formula);
        # the first k are the Distance Profile D_opt
        p_nn = self.points[self._idx_h]                            # (B, k+M, 3)
        n_nn = self.normals[self._idx_h]                           # (B, k+M, 3)
        sd = ((verts - p_nn) * n_nn).sum(-1)                       # (B, k+M) metres
        d_opt = sd[:, :self.k]                                     # (B, k)
        l_ge = (self.w * (d_opt - self.target) ** 2).sum(1) / self.w_norm   # (B,)
        # root distance: wrist to its nearest object point (always refreshed, 1 query)
        idx_r = self.nn.to_object(root[:, None])                   # (B, 1)
        diff = root - self.points[idx_r[:, 0]]                     # (B, 3)
        r_opt = torch.sqrt((diff ** 2).sum(-1) + 1e-12)            # (B,) metres, safe at 0
        l_root = (r_opt - self.target_root) ** 2
        l_reg = ((pose[:, 1:] - self.pose_hat[:, 1:]) ** 2).sum((1, 2))     # (B,) rad^2
        # object -> hand: each object point against its nearest hand vertex, HAND normals
        bidx = torch.arange(B, device=verts.device)[:, None]
        h_nn = verts[bidx, self._idx_o]                            # (B, P', 3)
        hn_nn = vnorm[bidx, self._idx_o]                           # (B, P', 3)
        so = ((pts_b - h_nn) * hn_nn).sum(-1)                      # (B, P') metres
        tau = cfg.tau_col
        l_col = ((-sd - tau).clamp_min(0.0) ** 2).sum(1) + ((-so - tau).clamp_min(0.0) ** 2).sum(1)
        l_limit = self.hand.joint_limit_violation(pose)           # (B,) rad^2
        terms = {'ge': l_ge, 'root': l_root, 'reg': l_reg, 'col': l_col, 'limit': l_limit}
        terms = {n: torch.nan_to_num(v, nan=1e6, posinf=1e6, neginf=1e6) for n, v in terms.items()}
        terms['total'] = (terms['ge'] + cfg.w_root * terms['root'] + cfg.w_reg * terms['reg']
                          + cfg.w_col * terms['col'] + cfg.w_limit * terms['limit'])
        return terms


def _depenetrate(energy: '_Energy', translation: Tensor, pose: Tensor, tau: float) -> Tensor:
    """Rigid push-out of deeply penetrating candidates (see ``RefinementConfig.depenetrate``).
    translation (B, 3), pose (B, 16, 3) -> new translation (B, 3)."""
    with torch.no_grad():
        verts, _, _ = energy.skin(translation, pose)                   # (B, Q, 3)
        B, Q = verts.shape[:2]
        pts, nrm = energy.points, energy.normals
        idx = energy.nn.to_object(verts)                               # (B, Q)
        sd = ((verts - pts[idx]) * nrm[idx]).sum(-1)                   # (B, Q) metres
        depth = (-sd - tau).clamp_min(0.0)
        need = depth.amax(1) > 0                                       # (B,)
        if not bool(need.any()):
            return translation
        u = (depth[..., None] * nrm[idx]).sum(1)                        # (B, 3)
        fallback = verts.mean(1) - pts.mean(0)                          # away from the centre
        u = torch.where(u.norm(dim=1, keepdim=True) > 1e-12, u, fallback)
        u = u / u.norm(dim=1, keepdim=True).clamp_min(1e-12)
        shifts = 0.002 * 2.0 ** torch.arange(7, dtype=verts.dtype, device=verts.device)  # (7,)
        moved = verts[:, None] + shifts[None, :, None, None] * u[:, None, None]  # (B, 7, Q, 3)
        moved = moved.reshape(B * 7, Q, 3)
        idx2 = energy.nn.to_object(moved)                              # (B*7, Q)
        sd2 = ((moved - pts[idx2]) * nrm[idx2]).sum(-1).reshape(B, 7, Q)
        clear = (-sd2 - tau).clamp_min(0.0).amax(2) <= 0               # (B, 7)
        first = torch.where(clear.any(1), clear.float().argmax(1),
                            torch.full((B,), 6, dtype=torch.long, device=verts.device))
        shift = torch.where(need, shifts[first], torch.zeros_like(shifts[first]))  # (B,)
        return translation + shift[:, None] * u


# --------------------------------------------------------------------------------------------


def refine(hand, translation, pose, shape, target_profile, target_root_distance, points, normals,
           config: RefinementConfig = RefinementConfig(),
           generator: torch.Generator | None = None) -> RefinementResult:
    """Refine candidates against a target Distance Profile and root distance (Sec. 3.3).

    hand: a ``HandModel``; translation (B, 3) m; pose (B, 16, 3) axis-angle rad; shape (B, 10);
    target_profile (B, k) m, k = len(hand.profile_vertex_ids); target_root_distance (B,) m;
    points (P, 3) m and normals (P, 3) unit, the object cloud in the hand's frame.
    ``generator`` (CPU ``torch.Generator``) draws the object subsample; ``None`` uses a fixed
    seed, so the result is deterministic either way. Runs on the hand model's device/dtype.
    Returns a ``RefinementResult`` (tensors on that device).
    """
    if not isinstance(config, RefinementConfig):
        raise ValueError(f'config must be a RefinementConfig, got {type(config).__name__}')
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f'generator must be a torch.Generator or None, got '
                         f'{type(generator).__name__}')
    device = hand.faces.device
    dtype = _hand_dtype(hand)
    translation = _tensor(translation, 'translation', dtype, device)
    pose = _tensor(pose, 'pose', dtype, device)
    shape = _tensor(shape, 'shape', dtype, device)
    target_profile = _tensor(target_profile, 'target_profile', dtype, device)
    target_root = _tensor(target_root_distance, 'target_root_distance', dtype, device)
    points = _tensor(points, 'points', dtype, device)
    normals = _tensor(normals, 'normals', dtype, device)

    if translation.dim() != 2 or translation.shape[1] != 3:
        raise ValueError(f'translation must have shape (B, 3), got {tuple(translation.shape)}')
    B = translation.shape[0]
    if B < 1:
        raise ValueError('translation must hold at least one candidate (B >= 1), got B=0')
    k = int(hand.profile_vertex_ids.numel())
    expected = {'pose': (B, NUM_JOINTS, 3), 'shape': (B, NUM_BETAS), 'target_profile': (B, k)}
    for name, t in (('pose', pose), ('shape', shape), ('target_profile', target_profile)):
        if tuple(t.shape) != expected[name]:
            raise ValueError(f'{name} must have shape {expected[name]} (B={B} from translation, '
                             f'k={k} profile vertices of the hand model), got {tuple(t.shape)}')
    if target_root.dim() == 0:
        target_root = target_root.expand(B)
    if tuple(target_root.shape) != (B,):
        raise ValueError(f'target_root_distance must have shape ({B},), got '
                         f'{tuple(target_root.shape)}')
    if points.dim() != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f'points must have shape (P, 3) with P >= 1, got {tuple(points.shape)}')
    if tuple(normals.shape) != tuple(points.shape):
        raise ValueError(f'normals must have the shape of points {tuple(points.shape)}, got '
                         f'{tuple(normals.shape)}')
    for name, t in (('translation', translation), ('pose', pose), ('shape', shape),
                    ('target_profile', target_profile), ('target_root_distance', target_root),
                    ('points', points), ('normals', normals)):
        _check_finite(t, name)
    if bool((target_root < 0).any()):
        raise ValueError(f'target_root_distance must be >= 0 m, got min '
                         f'{float(target_root.min()):.4g}')
    # unit normals (degenerate zero normals stay zero: they contribute no signed distance)
    normals = normals / normals.norm(dim=1, keepdim=True).clamp_min(1e-12)

    cfg = config
    # subsampled object cloud for the loop (full cloud for the final penetration check)
    P = points.shape[0]
    if P > cfg.max_object_points:
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        idx = torch.randperm(P, generator=gen)[:cfg.max_object_points].to(device)
        pts_sub, nrm_sub = points[idx], normals[idx]
    else:
        pts_sub, nrm_sub = points, normals
    coll = collision_vertex_ids(hand, cfg.num_collision_vertices)
    query_ids = torch.cat([hand.profile_vertex_ids.to(device), coll])      # (k + M,)

    pose_hat = pose.detach().clone()
    energy = _Energy(hand, shape, target_profile, target_root, pose_hat, pts_sub, nrm_sub, cfg,
                     query_ids)

    with torch.no_grad():
        initial_losses = {n: v.detach().clone()
                          for n, v in energy(translation, pose).items() if n in LOSS_NAMES}
    t_start = translation.detach()
    if cfg.depenetrate:
        t_start = _depenetrate(energy, t_start, pose.detach(), cfg.tau_col)
    t_var = t_start.clone().requires_grad_(True)                # (B, 3) metres
    p_var = pose.detach().clone().requires_grad_(True)          # (B, 16, 3) rad
    opt = torch.optim.Adam([{'params': [t_var], 'lr': cfg.translation_lr},
                            {'params': [p_var], 'lr': cfg.lr}])
    base_lrs = [cfg.translation_lr, cfg.lr]

    best_loss = torch.full((B,), math.inf, dtype=dtype, device=device)
    best_t = t_start.clone()
    best_p = pose.detach().clone()
    stall = torch.zeros(B, dtype=torch.long, device=device)
    active = torch.ones(B, dtype=torch.bool, device=device)
    converged = torch.zeros(B, dtype=torch.bool, device=device)
    steps = torch.zeros(B, dtype=torch.long, device=device)
    n_iter = cfg.iterations
    it = 0
    for it in range(n_iter + 1):
        terms = energy(t_var, p_var, refresh=(it % cfg.nn_refresh == 0))
        total = terms['total']                                    # (B,)
        with torch.no_grad():
            cur = total.detach()
            finite = torch.isfinite(cur) & torch.isfinite(t_var).all(1) \
                & torch.isfinite(p_var).flatten(1).all(1)
            thresh = best_loss - (cfg.tol * best_loss.abs() + cfg.abs_tol)
            improved = finite & active & (cur < best_loss)
            significant = improved & (cur < thresh)
            best_loss = torch.where(improved, cur, best_loss)
            best_t[improved] = t_var.detach()[improved]
            best_p[improved] = p_var.detach()[improved]
            stall = torch.where(significant | ~active, torch.zeros_like(stall), stall + 1)
            newly = active & (stall >= cfg.patience) & (it >= cfg.min_iterations)
            converged |= newly
            steps = torch.where(active, torch.full_like(steps, it), steps)
            active &= ~newly
        if it == n_iter or not bool(active.any()):
            break
        # cosine step-size decay
        frac = it / max(n_iter - 1, 1)
        scale = cfg.final_lr_fraction + (1 - cfg.final_lr_fraction) * 0.5 * (1 + math.cos(math.pi * frac))
        for group, base in zip(opt.param_groups, base_lrs):
            group['lr'] = base * scale
        opt.zero_grad(set_to_none=False)
        (total * active.to(dtype)).sum().backward()
        with torch.no_grad():
            for v in (t_var, p_var):
                v.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
            gnorm = torch.sqrt((t_var.grad ** 2).sum(1) + (p_var.grad ** 2).sum((1, 2)))  # (B,)
            clip = (cfg.max_grad_norm / (gnorm + 1e-12)).clamp(max=1.0)
            t_var.grad.mul_(clip[:, None])
            p_var.grad.mul_(clip[:, None, None])
            frozen_t = t_var.detach()[~active].clone()
            frozen_p = p_var.detach()[~active].clone()
        opt.step()
        with torch.no_grad():
            # frozen (converged) candidates do not move; a non-finite step falls back to best
            t_var[~active] = frozen_t
            p_var[~active] = frozen_p
            bad = ~(torch.isfinite(t_var).all(1) & torch.isfinite(p_var).flatten(1).all(1))
            if bool(bad.any()):
                t_var[bad] = best_t[bad]
                p_var[bad] = best_p[bad]

    with torch.no_grad():
        final = energy(best_t, best_p)
        losses = {n: final[n].detach() for n in LOSS_NAMES}
        full_nn = _NearestNeighbours(points)                             # full cloud
        verts = hand(best_t, best_p, shape).vertices                     # (B, S, 3) full mesh
        max_pen = penetration_depth(verts, points, normals, full_nn)
        initial_pen = penetration_depth(hand(translation, pose, shape).vertices, points,
                                        normals, full_nn)
        failed = (max_pen > cfg.tau_col + cfg.fail_margin_m) | ~torch.isfinite(losses['total'])
    return RefinementResult(
        translation=best_t, pose=best_p, losses=losses, iterations=it, converged=converged,
        failed=failed, max_penetration_m=max_pen, initial_losses=initial_losses,
        initial_max_penetration_m=initial_pen, steps=steps)
