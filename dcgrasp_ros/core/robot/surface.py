"""The surface of a robot hand: its links' merged meshes and evenly spread surface samples.

:class:`RobotSurface` reads every link's collision (or visual) geometry once
(``urdf.link_mesh``; vertices merged), keeps the meshes in the link frames for output (the posed
hand as one mesh, :meth:`RobotSurface.posed_mesh`), and spreads surface samples over them:
``spacing_m`` apart on average (at least ``min_per_link`` on a link with geometry), chosen by
farthest-point sampling among 16x as many area-weighted samples (``geometry.sample_surface``)
so that no part of a link is left without one. The samples carry their outward normals and
are what the refinement's collision term and the evaluation's penetration measure look at.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.geometry import farthest_point_indices, sample_surface
from dcgrasp_ros.core.robot.kinematics import RobotKinematics
from dcgrasp_ros.core.robot.solver import LinkPoints, posed_points
from dcgrasp_ros.core.robot.urdf import link_mesh

__all__ = ['RobotSurface', 'DEFAULT_SPACING_M']

DEFAULT_SPACING_M = 0.011
"""Mean distance between the refinement's surface samples, metres."""
_OVERSAMPLE = 16


class RobotSurface:
    """Meshes and surface samples of ``fk``'s robot; see the module docstring."""

    def __init__(self, fk: RobotKinematics, mesh_kind: str = 'collision',
                 spacing_m: float = DEFAULT_SPACING_M, min_per_link: int = 8, seed: int = 0):
        if not spacing_m > 0:
            raise ValueError(f'spacing_m must be > 0 metres, got {spacing_m!r}')
        self.fk = fk
        self.mesh_kind = mesh_kind
        dt, dev = fk.origins.dtype, fk.origins.device
        rng = np.random.default_rng(seed)
        verts, faces, vlinks, slinks, spts, snrm = [], [], [], [], [], []
        offset = 0
        for li, name in enumerate(fk.link_names):
            mesh = link_mesh(fk.model.links[name], mesh_kind)
            if mesh is None or len(mesh.faces) == 0:
                continue
            mesh.merge_vertices()
            verts.append(np.asarray(mesh.vertices))
            faces.append(np.asarray(mesh.faces) + offset)
            vlinks.append(np.full(len(mesh.vertices), li))
            offset += len(mesh.vertices)
            count = max(min_per_link, int(round(float(mesh.area) / spacing_m ** 2)))
            p, n = sample_surface(mesh, count * _OVERSAMPLE, rng)
            keep = farthest_point_indices(p, count)
            spts.append(p[keep])
            snrm.append(n[keep])
            slinks.append(np.full(count, li))
        if not verts:
            raise ValueError(f'robot {fk.model.name!r} has no {mesh_kind} geometry on any link')

        def t(x, dtype=dt):
            return torch.as_tensor(np.concatenate(x), dtype=dtype, device=dev)
        self.vertices = LinkPoints(t(vlinks, torch.long), t(verts))             # mesh, link frames
        self.faces = np.concatenate(faces).astype(np.int64)                    # (F, 3)
        self.samples = LinkPoints(t(slinks, torch.long), t(spts), t(snrm))      # (Q,) samples

    @property
    def num_samples(self) -> int:
        return int(self.samples.links.shape[0])

    def link_samples(self, link_ids) -> Tensor:
        """Indices of the samples on the links ``link_ids`` (iterable of link indices)."""
        wanted = torch.as_tensor(list(link_ids), dtype=torch.long)
        return torch.nonzero(torch.isin(self.samples.links, wanted)).reshape(-1)

    def posed_samples(self, poses: Tensor) -> tuple[Tensor, Tensor]:
        """Link ``poses (B, L, 4, 4)`` -> sample points and normals ``(B, Q, 3)``."""
        return posed_points(poses, self.samples)

    def posed_mesh(self, poses: Tensor) -> Tensor:
        """Link ``poses (B, L, 4, 4)`` -> the merged mesh's vertices ``(B, V, 3)`` (faces
        :attr:`faces`)."""
        return posed_points(poses, self.vertices)[0]
