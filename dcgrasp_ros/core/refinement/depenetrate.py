"""Deep starts (``RefinementConfig.depenetrate``): a rigid push-out tried before the loop.

A candidate whose loop vertices are deeper than ``tau_col`` is tried translated by 0.5, 1 and
1.5 times the measured maximum depth (at most ``max_push_m``) along the depth-weighted mean
object normal at those vertices (when those normals roughly agree: the mean keeps a quarter of
its length) and back along its approach (out of the palm side, for a hand wrapped around a
handle or reaching into a hole); the trial with the lowest L_opt is kept if it is lower than
the start's (so a push that throws the hand away from its target profile is not taken).
Everything else is left to the collision term. (No search for the distance that clears the
object: on concave or thin-walled shapes such a rigid push-out threw grasps far away.)

Starts below the support plane (:func:`lift_above_plane`, with a plane only; before the
push-out): a candidate whose hand or forearm capsule reaches below the plane is tried (a) lifted
along the plane normal until the hand and the capsule clear it and (b) first rotated rigidly
about its intended contacts (the profile vertices with ``D_hat < contact_target_m``; all of
them when none) so that the forearm axis no longer points down into the table (at most
horizontal), then lifted, and (c) with the fingers curled (every finger joint's flexion raised
by half and all of ``plane_curl_rad``, within the anatomical limits; the wrist kept), then lifted
by what still reaches below: a hand reaching down past a low object (a phone or a ring lying
on the table) otherwise kept its fingers straight and had its wrist lifted 2-4 cm past the
requested root distance. The trial with the lowest L_opt is kept if it is lower than the
start's. Left to ``L_table`` alone, such a start was squeezed into the object (issue 13: with
the table, full-surface Pen 1 cm 12.5 % against 1 % without it).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from dcgrasp_ros.core.common.rotation import axis_angle_to_matrix, matrix_to_axis_angle
from dcgrasp_ros.core.geometry import plane_distance
from dcgrasp_ros.core.geometry.plane import forearm_axis, hand_forearm_clearance
from dcgrasp_ros.core.hand.model import palm_normal
from dcgrasp_ros.core.refinement.energy import GraspEnergy
from dcgrasp_ros.core.refinement.optim import JointLimitProjection

__all__ = ['push_out', 'lift_above_plane', 'plane_clearance', 'curled']

_LIFT_MARGIN_M = 1e-3
"""Clearance above the plane a lift aims at (beyond the capsule radius for the forearm)."""

_PUSH_FRACTIONS = (0.5, 1.0, 1.5)
"""Trial push lengths, as multiples of the (depth + tau_col) of the deepest vertex."""


def push_out(energy: GraspEnergy, translation: Tensor, pose: Tensor, total0: Tensor) -> Tensor:
    """Requires ``energy`` refreshed at ``(translation (B, 3), pose (B, 16, 3))``; ``total0
    (B,)`` its L_opt there. -> translation (B, 3), the deep candidates pushed where that
    lowers L_opt."""
    cfg = energy.cfg
    with torch.no_grad():
        verts, _, _ = energy.skin(translation, pose, normals=False)    # (B, Q, 3)
        idx = energy.collision_neighbours                              # (B, Q) robust choice
        n_nn = energy.normals[idx]                                     # (B, Q, 3)
        sd = plane_distance(verts, energy.points[idx], n_nn)           # (B, Q)
        depth = (-sd - cfg.tau_col).clamp_min(0.0)
        need = depth.amax(1) > 0
        if not bool(need.any()):
            return translation
        u = (depth[..., None] * n_nn).sum(1)                            # (B, 3)
        coherence = u.norm(dim=1) / depth.sum(1).clamp_min(1e-12)       # (B,) in [0, 1]
        u = u / u.norm(dim=1, keepdim=True).clamp_min(1e-12)
        rows = torch.nonzero(need).reshape(-1)                          # deep candidates only
        # second direction: back along the approach (out of the palm's side), for starts
        # whose penetrating normals disagree (a hand wrapped around a handle, in a hole)
        t_r, p_r = translation[rows], pose[rows]
        back = -palm_normal(energy.hand(t_r, p_r, energy.shape[rows]).joints)     # (R, 3)
        trials = _trial_translations(t_r, ((u[rows], (coherence > 0.25)[rows]), (back, None)),
                                     (depth.amax(1) + cfg.tau_col)[rows], cfg.max_push_m)
        n, R = trials.shape[:2]
        moved = trials.reshape(n * R, 3)
        trial = energy.repeated(n, rows)(moved, p_r.repeat(n, 1, 1), refresh=True,
                                         terms=False).view(n, R)        # (n, R) L_opt
        trial = torch.nan_to_num(trial, nan=math.inf, posinf=math.inf)
        best, which = trial.min(0)
        accept = best < total0[rows]
        pick = trials[which, torch.arange(R, device=translation.device)]
        out = translation.clone()
        out[rows] = torch.where(accept[:, None], pick, t_r)
        return out


def _trial_translations(t_r: Tensor, directions, base: Tensor, max_push_m: float) -> Tensor:
    """Pushed copies of the deep candidates ``t_r (R, 3)``: for each ``(direction (R, 3),
    usable (R,) bool or None = all)`` and each fraction, ``t_r + min(f base, max_push_m) d``
    (no push where the direction is not usable); ``base (R,)`` metres. -> (n, R, 3)."""
    trials = []
    for d, ok_d in directions:
        ok_d = torch.ones_like(base, dtype=torch.bool) if ok_d is None else ok_d
        for f in _PUSH_FRACTIONS:
            shift = torch.where(ok_d, (f * base).clamp(max=max_push_m), torch.zeros_like(base))
            trials.append(t_r + shift[:, None] * d)
    return torch.stack(trials)                                          # (n, R, 3)


def plane_clearance(energy: GraspEnergy, translation: Tensor, pose: Tensor) -> Tensor:
    """(B,) metres: how far the full hand mesh and the forearm capsule (``forearm_length_m``,
    ``forearm_radius_m``) must rise along the plane normal to clear ``energy.plane`` (0 when
    they clear it)."""
    cfg = energy.cfg
    out = energy.hand(translation, pose, energy.shape)
    return (-hand_forearm_clearance(out.vertices, out.joints[:, 0], forearm_axis(out.joints),
                                    energy.plane, cfg.forearm_length_m,
                                    cfg.forearm_radius_m)).clamp_min(0.0)


def lift_above_plane(energy: GraspEnergy, translation: Tensor, pose: Tensor,
                     total0: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Requires ``energy`` with a plane, refreshed at ``(translation (B, 3), pose (B, 16,
    3))``; ``total0 (B,)`` its L_opt there. -> (translation, pose, L_opt) (B, 3), (B, 16, 3),
    (B,): the starts below the plane lifted or rotated and lifted where that lowers L_opt (see
    the module docstring); the energy is left refreshed at none of them (refresh it)."""
    with torch.no_grad():
        need = plane_clearance(energy, translation, pose) > 0
        if not bool(need.any()):
            return translation, pose, total0
        rows = torch.nonzero(need).reshape(-1)
        t_r, p_r = translation[rows], pose[rows]
        p_rot = p_r.clone()
        t_rot, p_rot[:, 0] = _tilt_forearm_up(energy, rows, t_r, p_r)
        n = energy.plane[:3]
        trials_t, trials_p = [], []
        starts = [(t_r, p_r), (t_rot, p_rot)]
        for amount in _curl_amounts(energy.cfg):
            starts.append((t_r, curled(energy.hand, p_r, amount)))
        for t, p in starts:
            lift = plane_clearance(energy.repeated(1, rows), t, p)
            lift = torch.where(lift > 0, lift + _LIFT_MARGIN_M, lift)
            trials_t.append(t + lift[:, None] * n)
            trials_p.append(p)
        trials_t.append(t_rot)
        trials_p.append(p_rot)
        k, R = len(trials_t), rows.numel()
        trial = energy.repeated(k, rows)(torch.cat(trials_t), torch.cat(trials_p), refresh=True,
                                         terms=False).view(k, R)
        trial = torch.nan_to_num(trial, nan=math.inf, posinf=math.inf)
        best, which = trial.min(0)
        accept = best < total0[rows]
        ar = torch.arange(R, device=translation.device)
        pick_t = torch.stack(trials_t)[which, ar]
        pick_p = torch.stack(trials_p)[which, ar]
        out_t, out_p, out_l = translation.clone(), pose.clone(), total0.clone()
        out_t[rows] = torch.where(accept[:, None], pick_t, t_r)
        out_p[rows] = torch.where(accept[:, None, None], pick_p, p_r)
        out_l[rows] = torch.where(accept, best, total0[rows])
        return out_t, out_p, out_l


def _curl_amounts(cfg) -> tuple[float, ...]:
    """The finger-curl trials of :func:`lift_above_plane` (rad): half and all of
    ``plane_curl_rad``, none when it is 0."""
    c = float(cfg.plane_curl_rad)
    return () if c <= 0 else (0.5 * c, c)


def curled(hand, p: Tensor, amount: float) -> Tensor:
    """``p (R, 16, 3)`` with the flexion of every finger joint (thumb included) raised by
    ``amount`` rad, clamped into the anatomical limits; the global orientation kept."""
    anat = hand.to_anatomical(p)
    anat[:, 1:, 0] = anat[:, 1:, 0] + amount
    anat[:, 1:] = JointLimitProjection(hand, anat.dtype).clamp_anatomical(anat[:, 1:])
    out = hand.from_anatomical(anat)
    out[:, 0] = p[:, 0]
    return out


def _tilt_forearm_up(energy: GraspEnergy, rows: Tensor, t: Tensor,
                     p: Tensor) -> tuple[Tensor, Tensor]:
    """The candidates ``rows`` (``t (R, 3)``, ``p (R, 16, 3)``) rotated rigidly about the
    centroid of their intended contacts so that the forearm axis (wrist -> middle knuckle)
    points at most horizontally, i.e. the forearm behind the wrist does not go down: ->
    (translation (R, 3), global orientation (R, 3))."""
    n = energy.plane[:3]
    a = energy.forearm_axis(p, rows)                                     # (R, 3) unit
    s = (a @ n).clamp(-1.0, 1.0)                                         # sin of the elevation
    e1 = a - s[:, None] * n
    e1 = e1 / e1.norm(dim=1, keepdim=True).clamp_min(1e-12)
    u = torch.linalg.cross(e1, n.expand_as(e1))                          # e1 -> n positive
    angle = -torch.asin(s).clamp_min(0.0)                                # bring a down to e1
    rot = axis_angle_to_matrix(u * angle[:, None])                       # (R, 3, 3)
    verts, _, _ = energy.skin.repeated(1, rows)(t, p, normals=False)     # (R, Q, 3)
    wc = energy.w_contact[rows]                                          # (R, k)
    wc = torch.where(wc.sum(1, keepdim=True) > 0, wc, torch.ones_like(wc))
    c = (wc[..., None] * verts[:, :wc.shape[1]]).sum(1) / wc.sum(1, keepdim=True)   # (R, 3)
    j0 = energy.skin.j_rest[rows, 0]                                     # (R, 3) rest root
    R0 = axis_angle_to_matrix(p[:, 0])
    new_t = (rot @ (j0 + t - c)[..., None])[..., 0] + c - j0
    return new_t, matrix_to_axis_angle(rot @ R0)
