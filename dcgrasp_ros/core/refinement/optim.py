"""The refinement loop's optimiser pieces: a batched Adam-type step per parameter group, the
joint-limit projection and per-candidate early stopping.

The packed parameter vector of a candidate is ``x = [translation (3), pose (48)]``; its groups
are the translation, the global orientation ``pose[:, 0]`` and the 15 local joints.

* :class:`GroupAdam`: one second moment per candidate and parameter group, so that each step
  follows the momentum-averaged gradient direction with a step norm of about that group's step
  size (``translation_lr`` / ``lr`` / ``joint_lr``; per-dimension Adam moves every joint by the
  full step from the first iteration on, whatever its gradient, and throws fingers into the
  object); cosine decay of the step sizes to ``final_lr_fraction``; per-candidate step-size
  control ("bold driver": shrink after a step that raised L_opt, grow back after one that
  lowered it); converged candidates do not move. Gradients are sanitised (non-finite entries
  zeroed; the group-normalised step makes clipping unnecessary).
* :class:`JointLimitProjection`: local joints clamped into the anatomical limits in the hand's
  joint frames (where ``joint_limit_violation`` measures them).
* :class:`EarlyStopping`: each candidate's best finite iterate, and a windowed criterion:
  converged when the best L_opt improved by less than ``tol`` (relative) + ``abs_tol`` over
  the last ``patience`` steps (not before ``min_iterations``).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from dcgrasp_ros.core.common.constants import NUM_JOINTS

__all__ = ['PACKED_SIZE', 'pack', 'unpack', 'parameter_groups', 'cosine_scale', 'GroupAdam',
           'JointLimitProjection', 'EarlyStopping']

PACKED_SIZE = 3 + 3 * NUM_JOINTS
"""Length of a candidate's packed parameter vector (translation, then the axis-angle pose)."""


def pack(translation: Tensor, pose: Tensor) -> Tensor:
    """translation (B, 3), pose (B, 16, 3) -> x (B, 51)."""
    return torch.cat([translation, pose.reshape(pose.shape[0], -1)], 1)


def unpack(x: Tensor) -> tuple[Tensor, Tensor]:
    """x (B, 51) -> contiguous (translation (B, 3), pose (B, 16, 3))."""
    return x[:, :3].contiguous(), x[:, 3:].reshape(x.shape[0], NUM_JOINTS, 3).contiguous()


def parameter_groups(config) -> tuple[tuple[int, int, float], ...]:
    """(start, stop, step size) of the translation, the global orientation and the local
    joints in the packed vector (one step norm each)."""
    return ((0, 3, config.translation_lr), (3, 6, config.lr), (6, PACKED_SIZE, config.joint_lr))


def cosine_scale(it: int, iterations: int, final_fraction: float) -> float:
    """Step-size factor at step ``it``: cosine decay from 1 to ``final_fraction`` at the last
    step ``iterations - 1``."""
    frac = it / max(iterations - 1, 1)
    return final_fraction + (1 - final_fraction) * 0.5 * (1 + math.cos(math.pi * frac))


class GroupAdam:
    """Batched Adam with one second moment per candidate and parameter group (see the module
    docstring). ``x0 (B, D)`` gives the shape; ``groups`` the ``(start, stop, step size)``."""

    def __init__(self, x0: Tensor, groups, momentum: float, iterations: int,
                 final_lr_fraction: float, beta2: float = 0.99, eps: float = 1e-30):
        B = x0.shape[0]
        self.groups = tuple((a, b) for a, b, _ in groups)
        self.lr = torch.tensor([lr for _, _, lr in groups], dtype=x0.dtype, device=x0.device)
        self.beta1, self.beta2, self.eps = momentum, beta2, eps
        self.iterations, self.final_lr_fraction = iterations, final_lr_fraction
        self.m = torch.zeros_like(x0)                              # (B, D) first moment
        self.v = x0.new_zeros(B, len(self.groups))                 # (B, G) per candidate, group
        self.mult = x0.new_ones(B)                                 # (B,) bold-driver factor
        self.prev: Tensor | None = None                            # (B,) last step's L_opt

    def step(self, x: Tensor, grad: Tensor, loss: Tensor, it: int, active: Tensor) -> Tensor:
        """One step from ``x (B, D)`` with gradient ``grad (B, D)`` of L_opt ``loss (B,)`` at
        step ``it``; candidates not ``active (B,)`` stay. -> the new x (B, D)."""
        b1, b2 = self.beta1, self.beta2
        g = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
        self.m.mul_(b1).add_(g, alpha=1 - b1)
        sq = torch.stack([(g[:, a:b] * g[:, a:b]).sum(1) for a, b in self.groups], 1)  # (B, G)
        self.v.mul_(b2).add_(sq, alpha=1 - b2)
        if self.prev is not None:
            up = loss > self.prev
            self.mult = torch.where(up, (self.mult * 0.7).clamp(min=0.2),
                                    (self.mult * 1.2).clamp(max=1.0))
        self.prev = loss
        scale = cosine_scale(it, self.iterations, self.final_lr_fraction)
        bc1 = 1 - b1 ** (it + 1)
        bc2 = math.sqrt(1 - b2 ** (it + 1))
        denom = self.v.sqrt() / bc2 + self.eps                                          # (B, G)
        fac = (scale / bc1) * self.lr / denom * (self.mult * active.to(x.dtype))[:, None]  # (B, G)
        fac = torch.where(self.v > 0, fac, torch.zeros_like(fac))
        return torch.cat([x[:, a:b] - self.m[:, a:b] * fac[:, i:i + 1]
                          for i, (a, b) in enumerate(self.groups)], 1)


class JointLimitProjection:
    """Clamps the local joints of packed vectors ``x (B, 51)`` into the hand's anatomical
    limits (in its joint frames); translation and global orientation are left alone."""

    def __init__(self, hand, dtype: torch.dtype):
        self.lo = hand.joint_limits[1:, :, 0].to(dtype)                # (15, 3) rad
        self.hi = hand.joint_limits[1:, :, 1].to(dtype)
        self.frames = hand.joint_frames[1:].to(dtype)                  # (15, 3, 3)

    def clamp_anatomical(self, anat: Tensor) -> Tensor:
        """Anatomical angles ``(B, 15, 3)`` of the local joints clamped into the limits."""
        return torch.maximum(torch.minimum(anat, self.hi), self.lo)

    def __call__(self, x: Tensor) -> Tensor:
        B = x.shape[0]
        local = x[:, 6:].view(B, NUM_JOINTS - 1, 3)
        anat = torch.einsum('jab,Bja->Bjb', self.frames, local)         # (B, 15, 3) anatomical
        local = torch.einsum('jab,Bjb->Bja', self.frames, self.clamp_anatomical(anat))
        return torch.cat([x[:, :6], local.reshape(B, -1)], 1)


class EarlyStopping:
    """Each candidate's best finite iterate and its convergence (see the module docstring).

    ``initial_loss (B,)`` and ``initial_x (B, D)``: the caller's candidate, which counts as an
    iterate (the result is never worse than it)."""

    def __init__(self, initial_loss: Tensor, initial_x: Tensor, config):
        B, dev = initial_x.shape[0], initial_x.device
        self.tol, self.abs_tol = config.tol, config.abs_tol
        self.patience, self.min_iterations = config.patience, config.min_iterations
        self.best_loss = initial_loss.clone()                     # (B,)
        self.best_x = initial_x                                   # (B, D)
        self.active = torch.ones(B, dtype=torch.bool, device=dev)
        self.converged = torch.zeros(B, dtype=torch.bool, device=dev)
        self.steps = torch.zeros(B, dtype=torch.long, device=dev)  # step each one stopped at
        self.history: list[Tensor] = []                           # best_loss per step

    def update(self, it: int, loss: Tensor, x: Tensor) -> None:
        """Record step ``it``: the iterate ``x (B, D)`` with L_opt ``loss (B,)``."""
        improved = self.active & torch.isfinite(loss) & (loss < self.best_loss)
        self.best_loss = torch.where(improved, loss, self.best_loss)
        self.best_x = torch.where(improved[:, None], x, self.best_x)
        self.history.append(self.best_loss)
        if it >= self.patience:
            old = self.history[it - self.patience]
            flat = (old - self.best_loss) <= self.tol * old.abs() + self.abs_tol
            newly = self.active & flat & (it >= self.min_iterations)
            self.converged |= newly
            self.active &= ~newly
        self.steps = torch.where(self.active, torch.full_like(self.steps, it), self.steps)

    @property
    def done(self) -> bool:
        """Every candidate has converged."""
        return not bool(self.active.any())

    def restore_non_finite(self, x: Tensor, loss: Tensor) -> Tensor:
        """Candidates whose L_opt ``loss (B,)`` or new iterate ``x (B, D)`` is not finite go
        back to their best iterate."""
        if bool(torch.isfinite(loss).all()):
            return x
        bad = ~torch.isfinite(x).all(1) | ~torch.isfinite(loss)
        return torch.where(bad[:, None], self.best_x, x)
