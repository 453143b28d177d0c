"""A batched Levenberg-Marquardt solver over a robot hand's joint values and base pose.

Every energy of the robot layer (retargeting, refinement against the object) is a sum of
squared residuals of points fixed on the robot's links: a point target ``p - t`` (3 rows), a
signed distance along a fixed normal ``<n, p - o> - D`` (1 row), or a prior on the joint values
``q - q0``. Their Jacobians come from the geometric point Jacobian of the kinematics
(:meth:`RobotKinematics.point_jacobian`) and, when the base moves, from a twist of the base
applied on the left about the base origin ``c``: ``dp/d omega = -[p - c]x``, ``dp/dt = I``.
No autograd is involved.

One step per grasp solves ``(H + lambda diag(H) + eps I) delta = -g`` with ``H = J^T J``,
``g = J^T r``; the step is kept (and ``lambda`` divided by 3) when the energy decreased, else
``lambda`` is multiplied by 4. A step moves a joint by at most :data:`MAX_JOINT_STEP` and the
base by at most :data:`MAX_ROTATION_STEP` / :data:`MAX_TRANSLATION_STEP_M`; joint values are
clamped to the limits after every step (a projected Gauss-Newton step), so every iterate
respects them. The solve stops after ``iterations`` steps, or earlier when two steps in a row
lower the batch's total energy by less than ``tolerance`` (relative).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix
from dcgrasp_ros.core.robot.kinematics import RobotKinematics, skew

__all__ = ['LinkPoints', 'posed_points', 'point_rows', 'normal_rows', 'prior_rows', 'solve',
           'SolveResult', 'Normal', 'normal_equations', 'sparse_normal_equations',
           'point_jacobian', 'sparse_point_jacobian',
           'MAX_JOINT_STEP', 'MAX_ROTATION_STEP', 'MAX_TRANSLATION_STEP_M']

MAX_JOINT_STEP = 0.5
"""Largest change of one joint value per step, radians (metres for prismatic joints)."""
MAX_ROTATION_STEP = 0.15
"""Largest base rotation per step, radians."""
MAX_TRANSLATION_STEP_M = 0.02
"""Largest base translation per step, metres."""


@dataclass(frozen=True)
class LinkPoints:
    """Points fixed on links: ``links (Q,)`` link indices, ``local (Q, 3)`` metres in the link
    frames (and ``normals (Q, 3)`` outward unit normals in the link frames, or None)."""
    links: Tensor
    local: Tensor
    normals: Tensor | None = None

    def subset(self, ids: Tensor) -> 'LinkPoints':
        return LinkPoints(self.links[ids], self.local[ids],
                          None if self.normals is None else self.normals[ids])


def posed_points(poses: Tensor, pts: LinkPoints) -> tuple[Tensor, Tensor | None]:
    """Link ``poses (B, L, 4, 4)`` -> points ``(B, Q, 3)`` (and normals ``(B, Q, 3)``)."""
    T = poses[:, pts.links]                                                 # (B, Q, 4, 4)
    p = (T[..., :3, :3] @ pts.local[..., None])[..., 0] + T[..., :3, 3]       # (B, Q, 3)
    n = None if pts.normals is None else (T[..., :3, :3] @ pts.normals[..., None])[..., 0]
    return p, n


def point_jacobian(fk: RobotKinematics, poses: Tensor, pts: LinkPoints, p: Tensor,
                   base_free: bool) -> Tensor:
    """``(B, Q, 3, D)``: the points' Jacobian w.r.t. ``q`` (and the base twist ``omega, t``)."""
    Jq = fk.point_jacobian(poses, pts.links, p)                              # (B, Q, 3, J)
    if not base_free:
        return Jq
    lever = p - poses[:, :1, :3, 3]                                          # (B, Q, 3)
    eye = torch.eye(3, dtype=p.dtype, device=p.device).expand(*p.shape[:2], 3, 3)
    return torch.cat([Jq, -skew(lever), eye], dim=-1)                       # (B, Q, 3, J + 6)


def sparse_point_jacobian(fk: RobotKinematics, poses: Tensor, batch: Tensor, links: Tensor,
                          p: Tensor, base_free: bool) -> Tensor:
    """:func:`point_jacobian` of scattered points: ``batch (n,)`` grasp and ``links (n,)`` link
    of each point ``p (n, 3)`` -> ``(n, 3, D)``."""
    pts = LinkPoints(links[:, None], p[:, None])
    return point_jacobian(fk, poses[batch], pts, p[:, None], base_free)[:, 0]


def point_rows(p: Tensor, Jp: Tensor, target: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
    """Rows ``sqrt(w) (p - target)``: ``p, target (B, Q, 3)``, ``Jp (B, Q, 3, D)``, ``weight
    (Q,)`` or ``(B, Q)`` -> ``r (B, 3Q)``, ``J (B, 3Q, D)``."""
    s = weight.expand(p.shape[:2]).sqrt()[..., None]                        # (B, Q, 1)
    B, D = p.shape[0], Jp.shape[-1]
    return (s * (p - target)).reshape(B, -1), (s[..., None] * Jp).reshape(B, -1, D)


def normal_rows(value: Tensor, normal: Tensor, Jp: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
    """Rows ``sqrt(w) value`` of scalars whose gradient w.r.t. the point is ``normal``:
    ``value (B, Q)``, ``normal (B, Q, 3)``, ``Jp (B, Q, 3, D)``, ``weight (B, Q)`` -> ``r (B, Q)``,
    ``J (B, Q, D)``."""
    s = weight.sqrt()
    return s * value, s[..., None] * torch.einsum('bqc,bqcd->bqd', normal, Jp)


def prior_rows(q: Tensor, q0: Tensor, weight: float, dims: int) -> tuple[Tensor, Tensor]:
    """Rows ``sqrt(w) (q - q0)`` -> ``r (B, J)``, ``J (B, J, dims)`` (zero base columns)."""
    B, nq = q.shape
    J = torch.zeros(B, nq, dims, dtype=q.dtype, device=q.device)
    J[:, :, :nq] = torch.eye(nq, dtype=q.dtype, device=q.device) * weight ** 0.5
    return weight ** 0.5 * (q - q0), J


@dataclass(frozen=True)
class Normal:
    """The Gauss-Newton normal equations of a sum of squared residuals: ``energy (B,)``,
    ``H = J^T J (B, D, D)``, ``g = J^T r (B, D)``."""
    energy: Tensor
    H: Tensor
    g: Tensor

    def __add__(self, other: 'Normal') -> 'Normal':
        return Normal(self.energy + other.energy, self.H + other.H, self.g + other.g)


def normal_equations(r: Tensor, J: Tensor) -> Normal:
    """Rows ``r (B, R)``, ``J (B, R, D)`` -> :class:`Normal`."""
    return Normal((r * r).sum(1), J.transpose(1, 2) @ J, (J.transpose(1, 2) @ r[..., None])[..., 0])


def sparse_normal_equations(batch: Tensor, r: Tensor, J: Tensor, B: int) -> Normal:
    """Rows of single grasps: ``batch (n,)`` the grasp of each row, ``r (n,)``, ``J (n, D)``
    -> :class:`Normal` of ``B`` grasps (rows summed per grasp)."""
    D = J.shape[1]
    energy = torch.zeros(B, dtype=r.dtype, device=r.device).index_add_(0, batch, r * r)
    H = torch.zeros(B, D, D, dtype=r.dtype, device=r.device).index_add_(
        0, batch, J[:, :, None] * J[:, None, :])                             # (n, D, D) summed
    g = torch.zeros(B, D, dtype=r.dtype, device=r.device).index_add_(0, batch, J * r[:, None])
    return Normal(energy, H, g)


@dataclass(frozen=True)
class SolveResult:
    """``q (B, J)``, ``base (B, 4, 4)``, ``energy (B,)`` (sum of squared residuals),
    ``iterations`` run."""
    q: Tensor
    base: Tensor
    energy: Tensor
    iterations: int


Linearise = Callable[[Tensor, Tensor], Normal]
"""``(q, base) -> Normal`` at that state."""


def _step(fk: RobotKinematics, q: Tensor, base: Tensor, delta: Tensor) -> tuple[Tensor, Tensor]:
    """Apply ``delta (B, D)``: joints added (clamped), the base twisted on the left."""
    nq = q.shape[1]
    q_new = fk.clamp(q + delta[:, :nq].clamp(-MAX_JOINT_STEP, MAX_JOINT_STEP))
    if delta.shape[1] == nq:
        return q_new, base
    omega = delta[:, nq:nq + 3]
    omega = omega * (MAX_ROTATION_STEP / omega.norm(dim=1, keepdim=True).clamp_min(MAX_ROTATION_STEP))
    t = delta[:, nq + 3:]
    t = t * (MAX_TRANSLATION_STEP_M / t.norm(dim=1, keepdim=True).clamp_min(MAX_TRANSLATION_STEP_M))
    base_new = base.clone()
    base_new[:, :3, :3] = axis_angle_to_matrix(omega) @ base[:, :3, :3]      # pivot: base origin
    base_new[:, :3, 3] = base[:, :3, 3] + t
    return q_new, base_new


def solve(fk: RobotKinematics, q: Tensor, base: Tensor, linearise: Linearise, iterations: int,
          damping: float = 1e-3, tolerance: float = 1e-3) -> SolveResult:
    """Levenberg-Marquardt from ``q (B, J)``, ``base (B, 4, 4)`` (module docstring)."""
    with torch.no_grad():
        q, base = fk.clamp(q), base.clone()
        eq = linearise(q, base)
        energy = eq.energy                                                  # (B,)
        lam = torch.full_like(energy, damping)
        done, stalled = 0, 0
        for done in range(1, iterations + 1):
            diag = torch.diagonal(eq.H, dim1=1, dim2=2)
            A = eq.H + torch.diag_embed(lam[:, None] * diag + 1e-9)
            delta = -torch.linalg.solve(A, eq.g)                            # (B, D)
            q_new, base_new = _step(fk, q, base, delta)
            new = linearise(q_new, base_new)
            better = new.energy < energy                                    # (B,)
            total = float(energy.sum())
            q = torch.where(better[:, None], q_new, q)
            base = torch.where(better[:, None, None], base_new, base)
            eq = Normal(torch.where(better, new.energy, eq.energy),
                        torch.where(better[:, None, None], new.H, eq.H),
                        torch.where(better[:, None], new.g, eq.g))
            energy = eq.energy
            lam = torch.where(better, lam / 3, lam * 4).clamp(1e-7, 1e7)
            gain = (total - float(energy.sum())) / max(total, 1e-30)
            stalled = stalled + 1 if gain < tolerance else 0
            if stalled >= 2:
                break
        return SolveResult(q, base, energy, done)
