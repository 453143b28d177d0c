"""The synthesiser's view of the hand: contact groups, the optimisation vertex subset, capsule
proxies of the phalanges and the per-grasp-type tables, all fixed per hand model.

* contact groups: finger pads (profile vertices skinned to a distal joint, plus the tip), the
  index tip, the palm (profile vertices on the wrist) and the radial side of the index;
* the optimisation subset: profile + contact groups + farthest-point collision vertices + the
  hand-direction vertices; :class:`HandProxies` maps the groups to rows of that subset;
* capsules: one per phalanx (joint -> child joint, or -> fingertip vertex for a distal one) and
  four palm strips (wrist -> MCPs), radii measured on the rest mesh (metres).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.constants import NUM_BETAS, NUM_JOINTS
from dcgrasp_ros.core.data.grasp_types import FINGERS, GRASP_TYPES, STABLE_TYPES, TYPE_SPECS
from dcgrasp_ros.core.hand.model import FINGER_CHAINS
from dcgrasp_ros.core.refinement.refine import collision_vertex_ids

__all__ = ['HandProxies', 'capsule_distance', 'contact_groups']

PALM_MCPS = (1, 4, 10, 7)
"""Joints the palm capsules run to from the wrist."""


def capsule_distance(pts: Tensor, starts: Tensor, ends: Tensor) -> Tensor:
    """Distance of points ``(B, P, 3)`` (or ``(P, 3)``, shared) to segments
    ``(B, C, 3)``-``(B, C, 3)``: (B, C, P).

    Expanded with batched matrix products (no ``(B, C, P, 3)`` temporaries): with
    ``a = p - s`` and ``u = e - s``, ``|a - t u|^2 = |a|^2 - 2 t a.u + t^2 |u|^2``. The
    points are centred on the segments' mean first so that the expansion keeps float32
    precision (object scale ~0.1 m: error of the squared distance ~1e-9 m^2)."""
    centre = starts.mean(1, keepdim=True)                                # (B, 1, 3)
    p = pts - centre                                                     # (B, P, 3)
    s = starts - centre                                                  # (B, C, 3)
    ab = ends - starts                                                   # (B, C, 3)
    pt = p.transpose(1, 2)                                               # (B, 3, P)
    ab2 = (ab * ab).sum(-1, keepdim=True)                                # (B, C, 1)
    sab = (s * ab).sum(-1, keepdim=True)                                 # (B, C, 1)
    ap_ab = torch.bmm(ab, pt) - sab                                      # (B, C, P)
    ap2 = (p * p).sum(-1)[:, None] - 2.0 * torch.bmm(s, pt) + (s * s).sum(-1, keepdim=True)
    t = (ap_ab / ab2.clamp_min(1e-10)).clamp(0.0, 1.0)
    d2 = ap2 - t * (2.0 * ap_ab - t * ab2)
    return d2.clamp_min(1e-12).sqrt()


def contact_groups(hand, v: np.ndarray, n: np.ndarray, dom: np.ndarray) -> dict[str, np.ndarray]:
    """Hand vertex ids of each contact group, from the rest mesh ``v``/``n (S, 3)`` and each
    vertex's dominant joint ``dom (S,)``."""
    prof = hand.profile_vertex_ids.numpy()
    tips = hand.fingertip_vertex_ids.numpy()
    is_prof = np.zeros(len(v), bool)
    is_prof[prof] = True
    groups: dict[str, np.ndarray] = {}
    for i, finger in enumerate(FINGERS):
        pad = np.nonzero(is_prof & (dom == FINGER_CHAINS[finger][2]))[0]
        groups[finger] = np.unique(np.r_[pad, tips[i]])
    index_distal = np.nonzero(dom == FINGER_CHAINS['index'][2])[0]
    near_tip = index_distal[np.linalg.norm(v[index_distal] - v[tips[1]], axis=1) < 0.009]
    groups['index_tip'] = np.unique(np.r_[near_tip, tips[1]])
    groups['palm'] = np.nonzero(is_prof & (dom == 0))[0]
    index_mid = np.nonzero(np.isin(dom, FINGER_CHAINS['index'][1:]))[0]
    groups['index_side'] = index_mid[n[index_mid, 2] < -0.6]           # radial (thumb) side
    return groups


def _segments(tips: np.ndarray) -> tuple[list, list, int]:
    """(joint, child) per capsule, the finger (0-4, palm 5) of each, and the finger-segment count."""
    segs, fingers_of = [], []
    for fi, finger in enumerate(FINGERS):
        chain = FINGER_CHAINS[finger]
        for s_i, j in enumerate(chain):
            child = ('joint', chain[s_i + 1]) if s_i < 2 else ('vertex', int(tips[fi]))
            segs.append((j, child))
            fingers_of.append(fi)
    num_finger = len(segs)
    for j in PALM_MCPS:                                                  # palm: wrist -> MCPs
        segs.append((0, ('joint', j)))
        fingers_of.append(5)
    return segs, fingers_of, num_finger


def _segment_radii(segs: list, num_finger: int, J: np.ndarray, v: np.ndarray, dom: np.ndarray) -> list:
    """Capsule radii (metres): 0.8 x the 20 % quantile of the member vertices' distance to the
    axis (palm strips: 0.7 x that)."""
    radii = []
    for si, (j, (kind, c)) in enumerate(segs):
        end = J[c] if kind == 'joint' else v[c]
        members = v[dom == j]
        if si >= num_finger:                                             # palm strip
            members = v[(dom == 0) & (np.abs(v[:, 2] - 0.5 * end[2]) < 0.012)]
        ab = end - J[j]
        t = np.clip((members - J[j]) @ ab / (ab @ ab), 0, 1)
        dist = np.linalg.norm(members - (J[j] + t[:, None] * ab), axis=1)
        radii.append(0.8 * float(np.quantile(dist, 0.2)) if len(dist) else 0.005)
    return radii[:num_finger] + [0.7 * r for r in radii[num_finger:]]


def _prior_weights(dt) -> Tensor:
    """(T, 15, 3) weights of the anatomical prior: contact fingers free to close (0.1 on
    flexion), others held (1.0); abduction and twist 4.0."""
    w = torch.ones(len(GRASP_TYPES), NUM_JOINTS - 1, 3, dtype=dt)
    w[..., 1:] = 4.0
    for ti, t in enumerate(GRASP_TYPES):
        for g in TYPE_SPECS[t]['closing']:
            finger = {'index_side': 'index', 'index_tip': 'index'}.get(g, g)
            if finger in FINGER_CHAINS:
                for j in FINGER_CHAINS[finger]:
                    w[ti, j - 1, 0] = 0.1
    return w


class HandProxies:
    """Per-hand tables of the synthesiser (see the module docstring); rows of the optimisation
    subset ``ids`` are called local."""

    def __init__(self, hand, num_collision_vertices: int, close_whole_fingers: bool = False):
        dt = hand.dtype
        self.close_whole_fingers = bool(close_whole_fingers)
        with torch.no_grad():
            rest = hand(torch.zeros(1, 3, dtype=dt), torch.zeros(1, NUM_JOINTS, 3, dtype=dt),
                        torch.zeros(1, NUM_BETAS, dtype=dt))
        v, n = rest.vertices[0].numpy(), rest.normals[0].numpy()        # (S, 3) rest
        dom = hand.weights.argmax(1).numpy()                             # (S,) joint
        tips = hand.fingertip_vertex_ids.numpy()
        self.groups_full = contact_groups(hand, v, n, dom)
        self.dominant_joint = dom
        self._subset(hand, num_collision_vertices, tips)
        segs, fingers_of, nf = _segments(tips)
        self.segments, self.num_finger_segments = segs, nf
        self.tip_segment = torch.as_tensor([1.0 if k == 'vertex' else 0.0 for _, (k, _) in segs], dtype=dt)
        self.segment_radius = torch.as_tensor(_segment_radii(segs, nf, rest.joints[0].numpy(), v, dom),
                                              dtype=dt)                  # (19,) rest metres
        f = torch.as_tensor(fingers_of)[:nf]
        pair = (f[:, None] != f[None]).to(dt)                            # other fingers only
        self.pair_mask = torch.cat([torch.cat([pair] * 2, 0)] * 2, 1)    # (30, 30): mid + end spheres
        self._type_tables(hand, dt)

    def _subset(self, hand, num_collision: int, tips: np.ndarray) -> None:
        prof = hand.profile_vertex_ids.numpy()
        coll = collision_vertex_ids(hand, num_collision).numpy()
        ids = np.unique(np.concatenate([prof, coll, hand.direction_vertex_ids.numpy(), tips]
                                       + list(self.groups_full.values())))
        self.ids = torch.as_tensor(ids)
        pos = {int(g): i for i, g in enumerate(ids)}
        local = (lambda vals: torch.as_tensor([pos[int(g)] for g in vals]))  # noqa: E731
        self.groups = {k: local(vals) for k, vals in self.groups_full.items()}
        self.dir_local = local(hand.direction_vertex_ids)
        self.prof_local = local(prof)
        self.tip_local = local(tips)
        self.tip_map = {int(self.ids[i]): int(i) for i in self.tip_local}
        # contact groups padded to one (G, n_max) table (padding repeats the last vertex)
        self.group_names = list(self.groups)
        group_list = [self.groups[k] for k in self.group_names]
        n_max = max(len(g) for g in group_list)
        self.group_sel = torch.stack([torch.cat([g, g[-1:].expand(n_max - len(g))]) for g in group_list])
        self.group_valid = torch.stack([torch.arange(n_max) < len(g) for g in group_list])
        self.group_arange = torch.arange(len(group_list))

    def _type_tables(self, hand, dt) -> None:
        lim = hand.joint_limits.to(dt)
        self.lim_lo, self.lim_hi = lim[1:, :, 0], lim[1:, :, 1]          # (15, 3)
        self.frames = hand.joint_frames.to(dt)                           # (16, 3, 3)
        self.type_mean = torch.stack([torch.as_tensor(TYPE_SPECS[t]['mean'][1:], dtype=dt)
                                      for t in GRASP_TYPES])             # (T, 15, 3)
        self.type_pre = torch.stack([torch.as_tensor(TYPE_SPECS[t]['pre'][1:], dtype=dt) for t in GRASP_TYPES])
        self.type_prior_w = _prior_weights(dt)
        fingers4 = ('index', 'middle', 'ring', 'pinky')
        self.pip_idx = torch.as_tensor([FINGER_CHAINS[f][1] - 1 for f in fingers4])
        self.dip_idx = torch.as_tensor([FINGER_CHAINS[f][2] - 1 for f in fingers4])
        tmask = torch.zeros(len(GRASP_TYPES), len(self.group_names), dtype=dt)
        cmask = torch.zeros(len(GRASP_TYPES), len(self.prof_local), dtype=dt)
        prof_ids = self.ids[self.prof_local].numpy()
        for ti, t in enumerate(GRASP_TYPES):
            for g in TYPE_SPECS[t]['groups']:
                tmask[ti, self.group_names.index(g)] = 1.0
            members = np.concatenate([self._closing_members(g) for g in TYPE_SPECS[t]['closing']])
            cmask[ti] = torch.as_tensor(np.isin(prof_ids, members), dtype=dt)
        self.type_group_mask, self.type_close_mask = tmask, cmask        # (T, G), (T, k)
        self.type_min_contacts = torch.tensor([TYPE_SPECS[t]['min_contacts'] for t in GRASP_TYPES])
        self.type_stable = torch.tensor([t in STABLE_TYPES for t in GRASP_TYPES], dtype=dt)
        self.type_root_w = torch.tensor([0.2 if t == 'power_wrap' else 1.0 for t in GRASP_TYPES], dtype=dt)

    def _closing_members(self, group: str) -> np.ndarray:
        """Hand vertex ids a closing group pulls towards the surface: the group's own vertices
        (finger pads, palm) or, with ``close_whole_fingers`` (corpus v3), every vertex skinned
        to one of the finger's three joints, so that the proximal and middle phalanges close
        on the object too, not only the pads (the closing pull acts on the profile vertices
        among them)."""
        if self.close_whole_fingers and group in FINGER_CHAINS:
            whole = np.nonzero(np.isin(self.dominant_joint, FINGER_CHAINS[group]))[0]
            return np.unique(np.r_[self.groups_full[group], whole])
        return self.groups_full[group]

    def type_masks(self, grasp_type: Tensor) -> dict:
        """Per-candidate rows of the type tables for ``grasp_type (B,)``."""
        return {'group': self.type_group_mask[grasp_type], 'close': self.type_close_mask[grasp_type],
                'stable': self.type_stable[grasp_type], 'root_w': self.type_root_w[grasp_type]}

    def local_pose(self, anat: Tensor) -> Tensor:
        """Anatomical angles (B, 15, 3) -> local axis-angle (B, 15, 3) in the joint frames."""
        return torch.einsum('jab,Bjb->Bja', self.frames[1:], anat)

    def capsules(self, joints: Tensor, verts: Tensor, seg_r: Tensor) -> tuple[Tensor, Tensor]:
        """Phalanx and palm capsule axes (B, C, 3) start/end; a distal axis stops one
        radius short of the fingertip vertex so that the capsule ends at the tip."""
        starts = joints[:, [j for j, _ in self.segments]]
        ends = torch.stack([joints[:, c] if k == 'joint' else verts[:, self.tip_map[c]]
                            for _, (k, c) in self.segments], 1)
        axis = ends - starts
        unit = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        shorten = (seg_r * self.tip_segment)[..., None]                  # (B, C, 1)
        return starts, ends - shorten * unit
