"""Differentiable forward kinematics of a URDF tree in torch (batched joint values -> link poses).

``RobotKinematics(model)`` precomputes, per joint, its parent link, origin and axis and groups
the joints by their depth in the tree; :meth:`RobotKinematics.forward` composes, for ``q (B, J)``
(the model's actuated joints, URDF order of :attr:`URDFModel.joint_names`), every link's pose in
the root link's frame (or in the frame of ``base (B, 4, 4)`` when given), one batched product
per depth level (a hand has 5-8 levels, against 20-30 joints):

    T_child = T_parent @ origin @ motion(q_j)

with ``motion`` a rotation of ``q_j`` radians about the joint axis (revolute, continuous;
Rodrigues' formula, smooth everywhere) or a translation of ``q_j`` metres along it (prismatic);
a mimic joint moves by ``multiplier * q_source + offset``. Gradients flow to ``q`` and ``base``.

:meth:`RobotKinematics.point_jacobian` is the geometric Jacobian of points fixed on links with
respect to ``q``: a revolute joint with world axis ``a`` through ``o`` moves a point ``p`` of a
descendant link by ``a x (p - o)`` per radian, a prismatic one by ``a`` per metre (times a mimic
joint's multiplier, summed into its source column). The robot solvers (``robot.solver``) use it
instead of autograd.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.checks import batch_tensor
from dcgrasp_ros.core.robot.urdf import URDFModel

__all__ = ['RobotKinematics', 'axis_rotation', 'skew']


def skew(v: Tensor) -> Tensor:
    """``v (..., 3)`` -> ``(..., 3, 3)`` cross-product matrices ``[v]x``."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*v.shape, 3)


def axis_rotation(axis: Tensor, angle: Tensor) -> Tensor:
    """``axis (3,)`` or ``(M, 3)`` unit, ``angle (B,)`` or ``(B, M)`` radians -> ``(B, 3, 3)`` or
    ``(B, M, 3, 3)``: I + sin K + (1 - cos) K^2."""
    K = skew(axis)                                                              # (M, 3, 3)
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return eye + s * K + (1 - c) * (K @ K)


class RobotKinematics(torch.nn.Module):
    """Forward kinematics of ``model``; see the module docstring."""

    def __init__(self, model: URDFModel, dtype: torch.dtype = torch.float32,
                 device: str | torch.device = 'cpu'):
        super().__init__()
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f'dtype must be torch.float32 or torch.float64, got {dtype}')
        self.model = model
        self.link_names = model.link_names
        self.joint_names = model.joint_names
        joints = model.joints
        index = {n: i for i, n in enumerate(self.link_names)}      # link k + 1 = joint k's child
        actuated = {n: i for i, n in enumerate(self.joint_names)}
        self._parent = [index[j.parent] for j in joints]
        source = []                     # (column, multiplier, offset); fixed joints: no column
        for j in joints:
            if j.type == 'fixed':
                source.append((0, 0.0, 0.0))
            elif j.mimic is None:
                source.append((actuated[j.name], 1.0, 0.0))
            else:
                src = next(m for m in joints if m.name == j.mimic[0])
                if src.mimic is not None or src.name not in actuated:
                    raise ValueError(f'joint {j.name!r} mimics {src.name!r}, which is not an '
                                     'actuated joint (chained mimics are not supported)')
                source.append((actuated[src.name], j.mimic[1], j.mimic[2]))
        self._levels = self._depth_levels()
        kw = {'dtype': dtype, 'device': device}

        def buf(name, value, **extra):
            self.register_buffer(name, torch.as_tensor(np.asarray(value), **(extra or kw)))
        n = len(joints)
        buf('origins', np.stack([j.origin for j in joints]) if n else np.zeros((0, 4, 4)))
        buf('axes', np.stack([j.axis for j in joints]) if n else np.zeros((0, 3)))
        buf('limits', model.joint_limits)                                       # (J, 2)
        buf('column', [s[0] for s in source], dtype=torch.long, device=device)  # (N,)
        buf('multiplier', [s[1] for s in source])                               # (N,)
        buf('offset', [s[2] for s in source])                                   # (N,)
        buf('revolute', [j.type in ('revolute', 'continuous') for j in joints], dtype=torch.bool,
            device=device)
        buf('prismatic', [j.type == 'prismatic' for j in joints], dtype=torch.bool, device=device)
        moving = np.array([j.type != 'fixed' for j in joints], bool)
        buf('moving', np.nonzero(moving)[0], dtype=torch.long, device=device)  # (M,) joint ids
        # ancestor[l, m]: moving joint m lies on the path root -> link l
        anc = np.zeros((len(self.link_names), int(moving.sum())), bool)
        mpos = {int(k): i for i, k in enumerate(np.nonzero(moving)[0])}
        for k in range(n):
            link = k + 1
            anc[link] = anc[self._parent[k]]
            if k in mpos:
                anc[link, mpos[k]] = True
        buf('ancestor', anc, dtype=torch.bool, device=device)                  # (L, M)
        # (M, J): d value_m / d q_j (the mimic multipliers)
        select = np.zeros((int(moving.sum()), len(self.joint_names)))
        for i, k in enumerate(np.nonzero(moving)[0]):
            select[i, source[k][0]] = source[k][1]
        buf('select', select)

    def _depth_levels(self) -> list[tuple[Tensor, Tensor]]:
        """Joints grouped by the depth of their child link: per level, the joint ids and their
        parent links' positions within the level before (the root is level 0); sets
        ``self._row``: each link's row in the level-by-level stack."""
        depth, pos = [0], [0]                       # per link: depth, position in its level
        count: dict = {0: 1}
        for p in self._parent:
            d = depth[p] + 1
            depth.append(d)
            pos.append(count.get(d, 0))
            count[d] = count.get(d, 0) + 1
        start = np.cumsum([0] + [count[d] for d in range(max(depth) + 1)])
        self._row = torch.tensor([int(start[d]) + i for d, i in zip(depth, pos)], dtype=torch.long)
        levels = []
        for d in range(1, max(depth) + 1):
            ids = [k for k in range(len(self._parent)) if depth[k + 1] == d]
            ids.sort(key=lambda k: pos[k + 1])
            levels.append((torch.tensor(ids, dtype=torch.long),
                           torch.tensor([pos[self._parent[k]] for k in ids], dtype=torch.long)))
        return levels

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def link_index(self, name: str) -> int:
        if name not in self.link_names:
            raise ValueError(f'link {name!r} is not in the robot {self.model.name!r}; '
                             f'links: {list(self.link_names)}')
        return self.link_names.index(name)

    def forward(self, q: Tensor, base: Tensor | None = None) -> Tensor:
        """``q (B, J)`` -> link poses ``(B, L, 4, 4)`` (order :attr:`link_names`), in the root
        link's frame, or in the frame ``base (B, 4, 4)`` puts the root link in."""
        dt, dev = self.origins.dtype, self.origins.device
        q = batch_tensor(q, 'q', (self.num_joints,), dt, dev)
        B = q.shape[0]
        root = (torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4) if base is None
                else batch_tensor(base, 'base', (4, 4), dt, dev, B))
        value = q[:, self.column] * self.multiplier + self.offset               # (B, N)
        angle = torch.where(self.revolute, value, torch.zeros_like(value))      # (B, N) rad
        shift = torch.where(self.prismatic, value, torch.zeros_like(value))     # (B, N) m
        motion = torch.zeros(B, len(self._parent), 4, 4, dtype=dt, device=dev)
        motion[..., :3, :3] = axis_rotation(self.axes, angle)                   # (B, N, 3, 3)
        motion[..., :3, 3] = shift[..., None] * self.axes                       # (B, N, 3)
        motion[..., 3, 3] = 1.0
        local = self.origins @ motion                                           # (B, N, 4, 4)
        rows, prev = [root[:, None]], root[:, None]                             # (B, 1, 4, 4)
        for ids, parents in self._levels:
            prev = prev[:, parents] @ local[:, ids]                             # (B, n_d, 4, 4)
            rows.append(prev)
        return torch.cat(rows, dim=1)[:, self._row]                             # (B, L, 4, 4)

    def point_jacobian(self, poses: Tensor, links: Tensor, points: Tensor) -> Tensor:
        """Geometric Jacobian (module docstring) of ``points (B, Q, 3)`` fixed on ``links (Q,)``
        or ``(B, Q)`` (link indices), at the link ``poses (B, L, 4, 4)`` of :meth:`forward`:
        ``(B, Q, 3, J)`` metres per radian (or per metre)."""
        frames = poses[:, self.moving + 1]                                      # (B, M, 4, 4)
        axis = (frames[..., :3, :3] @ self.axes[self.moving][..., None])[..., 0]  # (B, M, 3)
        lever = points[:, :, None] - frames[:, None, :, :3, 3]                 # (B, Q, M, 3)
        rot = torch.linalg.cross(axis[:, None].expand_as(lever), lever)        # (B, Q, M, 3)
        prism = self.prismatic[self.moving]                                     # (M,)
        col = torch.where(prism[:, None], axis[:, None].expand_as(rot), rot)
        mask = self.ancestor[links]                                             # ([B,] Q, M)
        col = col * (mask if mask.dim() == 3 else mask[None])[..., None]       # (B, Q, M, 3)
        return torch.einsum('bqmc,mj->bqcj', col, self.select)                  # (B, Q, 3, J)

    def clamp(self, q: Tensor) -> Tensor:
        """``q (B, J)`` clamped to the joint limits (unlimited joints unchanged)."""
        return torch.maximum(torch.minimum(q, self.limits[:, 1]), self.limits[:, 0])

    def limit_violation(self, q: Tensor) -> Tensor:
        """``q (B, J)`` -> ``(B,)`` sum of squared excess beyond the limits."""
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        excess = torch.relu(lo - q) + torch.relu(q - hi)                        # (B, J)
        return (excess ** 2).sum(dim=1)
