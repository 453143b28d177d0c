"""Grasp energy-based refinement of candidate hand poses (DCGrasp paper Sec. 3.3): the public
entry :func:`refine` and its loop.

A candidate ``(gamma_hat, theta_hat)`` (translation, axis-angle pose; shape ``beta`` fixed) is
refined against a target Distance Profile ``D_hat (k)`` and a target root distance ``r_hat`` by
minimising L_opt (Eq. 9; the terms are in :mod:`.energy`) per candidate, batched over
candidates, with the optimiser pieces of :mod:`.optim`:

1. inputs checked and moved to the hand's device and dtype; the object cloud subsampled to
   ``max_object_points`` for the loop (the farthest-point order of the caller's cloud is kept:
   a prefix; the full cloud is used for the final penetration check);
2. deep starts pushed out rigidly when that lowers L_opt (:mod:`.depenetrate`);
3. the loop: L_opt and its gradient (correspondences refreshed every ``nn_refresh`` steps),
   best iterate and early stopping, a group-normalised Adam step, the joint-limit projection;
4. the final measurement with fresh correspondences: the result is the best finite iterate of
   each candidate, or the caller's candidate itself when the final L_opt is not lower; a
   candidate whose maximum penetration (all hand vertices into the full object cloud, robust
   sign) exceeds ``tau_col + fail_margin_m`` is reported ``failed``.

torch runs with ``cpu_threads`` intra-op threads during the call (1 by default: on busy cores,
2 threads made the same loop several times slower).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.checks import as_tensor, batch_tensor, check_finite, oriented_cloud
from dcgrasp_ros.core.common.constants import NUM_BETAS, NUM_JOINTS
from dcgrasp_ros.core.common.progress import ProgressFn, notify
from dcgrasp_ros.core.geometry import farthest_point_indices
from dcgrasp_ros.core.geometry.visibility import ViewRays
from dcgrasp_ros.core.refinement.config import RefinementConfig
from dcgrasp_ros.core.refinement.depenetrate import lift_above_plane, push_out
from dcgrasp_ros.core.refinement.energy import (
    LOSS_NAMES,
    GraspEnergy,
    collision_vertex_ids,
    max_penetration,
    penetration_depth,
    robust_signed_distance,
    vertex_depths,
)
from dcgrasp_ros.core.refinement.neighbours import NearestNeighbours
from dcgrasp_ros.core.refinement.optim import (
    EarlyStopping,
    GroupAdam,
    JointLimitProjection,
    pack,
    parameter_groups,
    unpack,
)

__all__ = ['RefinementConfig', 'RefinementResult', 'refine', 'view_rays', 'collision_vertex_ids',
           'penetration_depth', 'robust_signed_distance', 'LOSS_NAMES']


@dataclass
class RefinementResult:
    """Refined candidates (best finite iterate of each) and diagnostics.

    ``losses`` and ``initial_losses`` hold the unweighted terms ``ge, root, reg, col, limit``
    and the weighted ``total`` (each ``(B,)``), at the returned and at the caller's candidate
    (before the push-out of ``RefinementConfig.depenetrate``). Since the caller's candidate is
    a candidate for "best" too, ``losses['total']`` never exceeds ``initial_losses['total']``.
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


@dataclass(frozen=True)
class _Problem:
    """The checked inputs of :func:`refine` on the hand's device and dtype."""
    translation: Tensor      # (B, 3) metres
    pose: Tensor             # (B, 16, 3) rad
    shape: Tensor            # (B, 10)
    target_profile: Tensor   # (B, k) metres
    target_root: Tensor      # (B,) metres
    points: Tensor           # (P, 3) metres, the full cloud
    normals: Tensor          # (P, 3) unit (zero normals stay zero)
    target_direction: Tensor | None = None   # (B, 3) unit: the requested hand direction


def refine(hand, translation, pose, shape, target_profile, target_root_distance, points, normals,
           config: RefinementConfig | None = None,
           generator: torch.Generator | None = None, *,
           points_fps_ordered: bool = False,
           progress: ProgressFn | None = None,
           support_plane=None, viewpoint=None, target_direction=None) -> RefinementResult:
    """Refine candidates against a target Distance Profile and root distance (Sec. 3.3).

    hand: a ``HandModel``; translation (B, 3) m; pose (B, 16, 3) axis-angle rad; shape (B, 10);
    target_profile (B, k) m, k = len(hand.profile_vertex_ids); target_root_distance (B,) m;
    points (P, 3) m and normals (P, 3) unit, the object cloud in the hand's frame.
    config: a ``RefinementConfig`` (None: the defaults).
    The loop uses ``max_object_points`` of the points: a farthest-point subset (its start
    index drawn from ``generator``, a CPU ``torch.Generator``; ``None``: index 0), or, with
    ``points_fps_ordered=True`` (the cloud is already in farthest-point order, as
    ``geometry.downsample`` returns it), simply the first ones. Deterministic for a given
    generator state. Runs on the hand model's device/dtype; returns a ``RefinementResult``.
    progress: ``progress('refinement', fraction)`` every iteration (``common.progress``; a
    ``Cancelled`` it raises stops the refinement).
    support_plane: ``[a, b, c, d]`` (unit normal away from the table) in the cloud's frame, or
    None: adds ``L_table`` (hand and forearm above the plane, :mod:`.energy`).
    viewpoint: the sensor position (3,) in the cloud's frame (or a prepared
    ``geometry.visibility.ViewRays`` of ``points``), or None (a complete cloud): adds
    ``L_hidden`` (unknown space behind the observed surface, :mod:`.energy`), and the result's
    ``max_penetration_m`` of vertices in unknown space is their plausible depth.
    target_direction: the requested hand direction (B, 3) or (3,), or None: with
    ``config.w_dir`` > 0 adds ``L_dir`` (:mod:`.energy`).
    """
    config = RefinementConfig() if config is None else config
    if not isinstance(config, RefinementConfig):
        raise ValueError(f'config must be a RefinementConfig, got {type(config).__name__}')
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f'generator must be a torch.Generator or None, got '
                         f'{type(generator).__name__}')
    threads = torch.get_num_threads()
    limit = config.cpu_threads > 0 and hand.faces.device.type == 'cpu' \
        and threads != config.cpu_threads
    if limit:
        torch.set_num_threads(config.cpu_threads)
    try:
        problem = _problem(hand, translation, pose, shape, target_profile, target_root_distance,
                           points, normals, target_direction)
        plane = None if support_plane is None else torch.as_tensor(
            support_plane, dtype=hand.dtype, device=hand.faces.device).reshape(4)
        view = view_rays(problem.points, viewpoint, support_plane) if config.w_hidden > 0 else None
        return _refine(hand, problem, config, generator, points_fps_ordered, progress, plane, view)
    finally:
        if limit:
            torch.set_num_threads(threads)


def view_rays(points: Tensor, viewpoint, support_plane=None) -> ViewRays | None:
    """The ``ViewRays`` of the observed ``points (P, 3)`` seen from ``viewpoint`` (3,) (the
    support plane's normal as the vertical), a prepared ``ViewRays`` as it is, or None."""
    if viewpoint is None or isinstance(viewpoint, ViewRays):
        return viewpoint
    plane = None if support_plane is None else np.asarray(support_plane, dtype=np.float64)
    return ViewRays(points.detach().cpu().double().numpy(), viewpoint, support_plane=plane)


def _refine(hand, prob: _Problem, cfg: RefinementConfig, generator,
            points_fps_ordered: bool, progress: ProgressFn | None,
            plane: Tensor | None = None, view: ViewRays | None = None) -> RefinementResult:
    """Start, loop, final measurement (see the module docstring)."""
    energy = _energy(hand, prob, cfg, generator, points_fps_ordered, plane, view)
    with torch.no_grad():
        initial = energy(prob.translation, prob.pose, refresh=True)
        initial = {n: initial[n].detach().clone() for n in LOSS_NAMES}
        start_t, start_p, total = prob.translation, prob.pose, initial['total']
        if plane is not None and cfg.plane_lift and cfg.iterations > 0:
            start_t, start_p, total = lift_above_plane(energy, start_t, start_p, total)
            energy(start_t, start_p, refresh=True, terms=False)     # push_out needs it there
        if cfg.depenetrate and cfg.iterations > 0:
            start_t = push_out(energy, start_t, start_p, total)
    project = JointLimitProjection(hand, hand.dtype) if cfg.project_limits else (lambda x: x)
    stop = EarlyStopping(initial['total'], pack(prob.translation, prob.pose), cfg)
    it = _loop(energy, project(pack(start_t, start_p)), stop, project, cfg, cfg.iterations,
               progress)
    full_nn = NearestNeighbours(prob.points)
    it += _polish(hand, energy, prob, cfg, stop, project, full_nn)
    return _result(hand, energy, prob, cfg, stop, initial, it, view, full_nn)


def _loop(energy: GraspEnergy, x: Tensor, stop: EarlyStopping, project, cfg: RefinementConfig,
          iterations: int, progress: ProgressFn | None = None) -> int:
    """Minimise the energy's L_opt from the packed ``x (B, 51)`` for at most ``iterations``
    steps, recording the iterates in ``stop``. -> the last step index."""
    optimiser = GroupAdam(x, parameter_groups(cfg), cfg.momentum, iterations,
                          cfg.final_lr_fraction)
    it = 0
    for it in range(iterations + 1):
        notify(progress, 'refinement', it / max(1, iterations))
        last = it == iterations
        loss, grad = _objective(energy, x, refresh=it % cfg.nn_refresh == 0, gradient=not last)
        with torch.no_grad():
            stop.update(it, loss, x)
            if last or stop.done:
                break
            x = project(optimiser.step(x, grad, loss, it, stop.active))
            x = stop.restore_non_finite(x, loss)
    return it


def _polish(hand, energy: GraspEnergy, prob: _Problem, cfg: RefinementConfig,
            stop: EarlyStopping, project, full_nn: NearestNeighbours) -> int:
    """``polish_iterations`` more steps for the candidates whose best iterate's full hand is
    deeper than ``tau_col + fail_margin_m`` in the full cloud, with their vertices deeper
    than ``tau_col`` (at most ``polish_vertices``, the deepest) added to the loop's collision
    vertices; their best iterates in ``stop`` are replaced. -> the steps run."""
    if cfg.polish_iterations <= 0 or energy.view is not None:
        return 0
    with torch.no_grad():
        best_t, best_p = unpack(stop.best_x)
        verts = hand(best_t, best_p, prob.shape).vertices                  # (B, S, 3)
        depth = vertex_depths(verts, prob.points, prob.normals, full_nn, cfg.sign_neighbours)
        rows = torch.nonzero(depth.amax(1) > cfg.tau_col + cfg.fail_margin_m).reshape(-1)
        if rows.numel() == 0:
            return 0
        worst = depth[rows].amax(0)                                        # (S,) over rows
        worst[energy.ids] = 0.0                                            # already checked
        extra = torch.nonzero(worst > cfg.tau_col).reshape(-1)
        extra = extra[worst[extra].argsort(descending=True)[:cfg.polish_vertices]]
        if extra.numel() == 0:
            return 0
        ids = torch.cat([energy.ids, extra.sort().values])
        sub = GraspEnergy(hand, prob.shape[rows], prob.target_profile[rows],
                          prob.target_root[rows], prob.pose[rows], energy.points,
                          energy.normals, cfg, ids, energy.plane, energy.view,
                          None if prob.target_direction is None else prob.target_direction[rows])
        x0 = stop.best_x[rows]
        total0 = sub(*unpack(x0), refresh=True, terms=False)
    sub_stop = EarlyStopping(total0, x0, cfg)
    steps = _loop(sub, x0, sub_stop, project, cfg, cfg.polish_iterations)
    stop.best_x = stop.best_x.index_copy(0, rows, sub_stop.best_x)
    return steps


def _problem(hand, translation, pose, shape, target_profile, target_root_distance, points,
             normals, target_direction=None) -> _Problem:
    """Checked, converted inputs (``ValueError`` naming the field and the accepted shape)."""
    dtype, device = hand.dtype, hand.faces.device
    translation = batch_tensor(translation, 'translation', (3,), dtype, device)
    B = translation.shape[0]
    k = int(hand.profile_vertex_ids.numel())                      # profile vertices
    pose = batch_tensor(pose, 'pose', (NUM_JOINTS, 3), dtype, device, B)
    shape = batch_tensor(shape, 'shape', (NUM_BETAS,), dtype, device, B)
    target_profile = batch_tensor(target_profile, 'target_profile', (k,), dtype, device, B)
    target_root = as_tensor(target_root_distance, 'target_root_distance', dtype, device)
    if target_root.dim() == 0:
        target_root = target_root.expand(B)
    if tuple(target_root.shape) != (B,):
        raise ValueError(f'target_root_distance must have shape ({B},), got '
                         f'{tuple(target_root.shape)}')
    check_finite(target_root, 'target_root_distance', hint='')
    if bool((target_root < 0).any()):
        raise ValueError(f'target_root_distance must be >= 0 m, got min '
                         f'{float(target_root.min()):.4g}')
    points, normals = oriented_cloud(points, normals, dtype, device)
    # unit normals (degenerate zero normals stay zero: they contribute no signed distance)
    normals = normals / normals.norm(dim=1, keepdim=True).clamp_min(1e-12)
    if target_direction is not None:
        target_direction = as_tensor(target_direction, 'target_direction', dtype, device)
        if tuple(target_direction.shape) == (3,):
            target_direction = target_direction.expand(B, 3)
        target_direction = batch_tensor(target_direction, 'target_direction', (3,), dtype, device, B)
        norm = target_direction.norm(dim=1, keepdim=True)
        if not bool((norm > 1e-9).all()):
            raise ValueError('target_direction must be non-zero vectors (3,)')
        target_direction = target_direction / norm
    return _Problem(translation=translation.detach(), pose=pose.detach(), shape=shape,
                    target_profile=target_profile, target_root=target_root, points=points,
                    normals=normals, target_direction=target_direction)


def _energy(hand, prob: _Problem, cfg: RefinementConfig, generator,
            points_fps_ordered: bool, plane: Tensor | None = None,
            view: ViewRays | None = None) -> GraspEnergy:
    """The loop's energy: the object subsample, the profile + collision vertices."""
    pts, nrm = _subsample(prob.points, prob.normals, cfg.max_object_points, points_fps_ordered,
                          generator)
    coll = collision_vertex_ids(hand, cfg.num_collision_vertices)
    query_ids = torch.cat([hand.profile_vertex_ids.to(prob.points.device), coll])  # (k + M,)
    return GraspEnergy(hand, prob.shape, prob.target_profile, prob.target_root, prob.pose, pts,
                       nrm, cfg, query_ids, plane, view, prob.target_direction)


def _subsample(points: Tensor, normals: Tensor, num: int, ordered: bool,
               generator: torch.Generator | None) -> tuple[Tensor, Tensor]:
    """At most ``num`` points: the prefix of an FPS-ordered cloud, else an FPS subset."""
    if points.shape[0] <= num:
        return points, normals
    if ordered:                                    # farthest-point order: the prefix is FPS
        return points[:num], normals[:num]
    idx = farthest_point_indices(points.detach().double().cpu().numpy(), num, generator)
    idx = torch.as_tensor(idx, dtype=torch.long, device=points.device)
    return points[idx], normals[idx]


def _objective(energy: GraspEnergy, x: Tensor, refresh: bool,
               gradient: bool) -> tuple[Tensor, Tensor | None]:
    """L_opt (B,) at the packed ``x (B, 51)`` and, with ``gradient``, d L_opt / d x (B, 51)."""
    with torch.enable_grad():
        xv = x.detach().requires_grad_(gradient)
        t, p = xv[:, :3], xv[:, 3:].view(x.shape[0], NUM_JOINTS, 3)
        total = energy(t, p, refresh=refresh, terms=False)            # (B,)
        grad = torch.autograd.grad(total.sum(), (xv,))[0] if gradient else None
    return total.detach(), grad


def _result(hand, energy: GraspEnergy, prob: _Problem, cfg: RefinementConfig,
            stop: EarlyStopping, initial: dict, iterations: int,
            view: ViewRays | None = None,
            full_nn: NearestNeighbours | None = None) -> RefinementResult:
    """The final measurement with fresh correspondences (never worse than the caller's
    candidate) and the penetration of the full hand into the full cloud."""
    best_t, best_p = unpack(stop.best_x)
    B = best_t.shape[0]
    with torch.no_grad():
        final = energy(best_t, best_p, refresh=True)
        worse = final['total'] > initial['total']
        if bool(worse.any()):
            best_t = torch.where(worse[:, None], prob.translation, best_t)
            best_p = torch.where(worse[:, None, None], prob.pose, best_p)
            final = {n: torch.where(worse, initial[n], final[n]) for n in LOSS_NAMES}
        losses = {n: final[n].detach() for n in LOSS_NAMES}
        verts = hand(torch.cat([best_t, prob.translation]), torch.cat([best_p, prob.pose]),
                     torch.cat([prob.shape, prob.shape])).vertices    # (2B, S, 3) full mesh
        full_nn = NearestNeighbours(prob.points) if full_nn is None else full_nn
        pen = max_penetration(verts, prob.points, prob.normals, full_nn,
                              cfg.sign_neighbours, view, cfg.hidden_margin_m)
        max_pen, initial_pen = pen[:B], pen[B:]
        failed = (max_pen > cfg.tau_col + cfg.fail_margin_m) | ~torch.isfinite(losses['total'])
    return RefinementResult(
        translation=best_t, pose=best_p, losses=losses, iterations=iterations,
        converged=stop.converged, failed=failed, max_penetration_m=max_pen,
        initial_losses=initial, initial_max_penetration_m=initial_pen, steps=stop.steps)
