"""Wrench-space stability of a grasp from its contacts (batched torch; corpus v2, issue 14).

Two measures, both in the object frame:

* :func:`wrench_residual` (differentiable, an energy term): the net wrench of unit normal
  forces at the contacts, ``|sum_i w_i n_i|^2 + |sum_i w_i (p_i - c) x n_i / rho|^2`` over
  ``sum_i w_i`` (Liu et al. 2021, "Synthesizing diverse and physically stable grasps with
  arbitrary hand structures": ``|G c|``; the force part alone is v1's E_stability).
* :func:`wrench_quality` (a filter): the Ferrari-Canny epsilon metric, the radius of the
  largest ball around the origin inside the convex hull of the contact wrenches. Every
  contact pushes along ``-n`` within a friction cone of coefficient ``mu``, linearised with
  ``num_edges`` edges ``f = -n + mu (cos a t1 + sin a t2)``; the wrench of an edge is
  ``[f, (p - c) x f / rho]``. For a polytope holding the origin the inscribed radius is the
  minimum of its support function ``h(u) = max_j <u, w_j>`` over unit directions ``u``; it
  is evaluated on a fixed set of directions (the 12 axis directions and seeded random ones),
  so the value is an upper bound of the exact epsilon, and negative when the origin lies
  outside the hull (the contacts cannot resist some wrench: no force closure).

``rho`` (the torque scale, metres) makes torques comparable to forces: the object's radius
about ``c`` is the usual choice.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ['friction_cone_edges', 'wrench_quality', 'wrench_residual', 'sphere_directions']


def _check(points: Tensor, normals: Tensor, mask: Tensor) -> None:
    if points.ndim != 3 or points.shape[-1] != 3 or normals.shape != points.shape:
        raise ValueError(f'points/normals: expected (B, C, 3) of one shape, got '
                         f'{tuple(points.shape)} and {tuple(normals.shape)}')
    if mask.shape != points.shape[:2]:
        raise ValueError(f'mask: expected {tuple(points.shape[:2])}, got {tuple(mask.shape)}')


def _tangents(n: Tensor) -> tuple[Tensor, Tensor]:
    """Two unit tangents (..., 3) orthogonal to the unit normals ``n`` and to each other."""
    ref = torch.zeros_like(n)
    use_x = n[..., 0].abs() < 0.9
    ref[..., 0] = use_x.to(n.dtype)
    ref[..., 1] = (~use_x).to(n.dtype)
    t1 = torch.linalg.cross(n, ref)
    t1 = t1 / t1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return t1, torch.linalg.cross(n, t1)


def friction_cone_edges(normals: Tensor, mu: float, num_edges: int) -> Tensor:
    """Edges ``(..., num_edges, 3)`` of the linearised friction cones of contacts with outward
    unit ``normals (..., 3)``: the force pushes into the object (``-n``), normal part 1."""
    if not mu >= 0:
        raise ValueError(f'mu: {mu} must be >= 0')
    if not 1 <= int(num_edges) <= 64:
        raise ValueError(f'num_edges: {num_edges} outside [1, 64]')
    n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    t1, t2 = _tangents(n)
    a = torch.arange(int(num_edges), dtype=n.dtype, device=n.device) * (2 * torch.pi / int(num_edges))
    ring = torch.cos(a)[:, None] * t1[..., None, :] + torch.sin(a)[:, None] * t2[..., None, :]
    return -n[..., None, :] + mu * ring


def sphere_directions(num: int, seed: int = 0, dim: int = 6, dtype=torch.float64) -> Tensor:
    """``(2 dim + num, dim)`` unit directions: the ``2 dim`` axis directions and ``num`` seeded
    Gaussian ones."""
    g = torch.Generator().manual_seed(int(seed))
    rnd = torch.randn(int(num), dim, generator=g, dtype=torch.float64)
    rnd = rnd / rnd.norm(dim=1, keepdim=True).clamp_min(1e-12)
    eye = torch.eye(dim, dtype=torch.float64)
    return torch.cat([eye, -eye, rnd]).to(dtype)


def wrench_quality(points: Tensor, normals: Tensor, mask: Tensor, centre: Tensor, rho: float,
                   mu: float = 1.0, num_edges: int = 8, directions: Tensor | None = None) -> Tensor:
    """Epsilon quality ``(B,)`` of contacts ``points/normals (B, C, 3)`` where ``mask (B, C)``;
    ``centre (3,)`` or ``(B, 3)`` the torque origin, ``rho`` the torque scale (m). Grasps
    without a contact get -1 (see the module docstring)."""
    _check(points, normals, mask)
    if not rho > 0:
        raise ValueError(f'rho: {rho} must be > 0 metres')
    dirs = sphere_directions(256, dtype=points.dtype) if directions is None else directions
    dirs = dirs.to(points.dtype)
    f = friction_cone_edges(normals, mu, num_edges)                       # (B, C, m, 3)
    arm = (points - centre.reshape(-1, 1, 3))[:, :, None].expand_as(f)   # (B, C, m, 3)
    w = torch.cat([f, torch.linalg.cross(arm, f) / rho], -1)             # (B, C, m, 6)
    B = w.shape[0]
    w = w.reshape(B, -1, 6)
    valid = mask[:, :, None].expand(-1, -1, int(num_edges)).reshape(B, -1)
    proj = w @ dirs.T                                                    # (B, C m, D)
    proj = proj.masked_fill(~valid[..., None], float('-inf'))
    eps = proj.amax(1).amin(1)                                           # (B,)
    return torch.where(mask.any(1), eps, torch.full_like(eps, -1.0))


def wrench_residual(points: Tensor, normals: Tensor, weights: Tensor, centre: Tensor,
                    rho: float) -> tuple[Tensor, Tensor]:
    """Net force and torque residuals ``(B,)`` each of unit normal forces at weighted contacts
    ``points/normals (B, C, 3)``, ``weights (B, C) >= 0`` (see the module docstring)."""
    _check(points, normals, weights)
    if not rho > 0:
        raise ValueError(f'rho: {rho} must be > 0 metres')
    total = weights.sum(1, keepdim=True).clamp_min(1e-6)                 # (B, 1)
    force = (weights[..., None] * normals).sum(1) / total                # (B, 3)
    arm = points - centre.reshape(-1, 1, 3)
    torque = (weights[..., None] * torch.linalg.cross(arm, normals)).sum(1) / total / rho
    return (force ** 2).sum(-1), (torque ** 2).sum(-1)
