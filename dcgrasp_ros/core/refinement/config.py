"""Hyper-parameters of the grasp-energy refinement (paper Sec. 3.3).

Every field is declared with :func:`~dcgrasp_ros.core.common.config.setting`: its range, unit
and description validate the config and document the ROS parameters ``refinement.*``.
"""
from __future__ import annotations

from dataclasses import dataclass

from dcgrasp_ros.core.common.config import replace_settings, setting, validate

__all__ = ['RefinementConfig']


@dataclass(frozen=True)
class RefinementConfig:
    """Hyper-parameters of the refinement (paper Sec. 3.3). Units: metres, radians.

    The paper gives delta = 5000; it does not publish the weights, which were chosen here so
    that 1 mm of profile error, 1 mm of root-distance error, ~0.03 rad of local-joint drift and
    ~0.2 mm of excess penetration cost about the same; the root weight was raised to 3 with
    the contact attraction (issue 14), and to 6 with ``tau_col`` = 1 mm and the corpus-v2
    weights.
    """

    iterations: int = setting(30, low=0, high=100000, unit='steps', description="""
        Maximum optimiser steps per call (the batch stops early once every candidate has
        converged); a single view uses ``single_view_iterations``.""")
    lr: float = setting(2e-2, low=0.0, open_low=True, unit='rad', description="""
        Step size of the global orientation ``pose[:, 0]`` (rad per step, norm of the step).""")
    translation_lr: float = setting(2e-3, low=0.0, open_low=True, unit='m', description="""
        Step size of the translation (m per step, norm of the step).""")
    joint_lr: float = setting(4e-2, low=0.0, open_low=True, unit='rad', description="""
        Step size of the 15 local joint rotations together (rad per step, norm of the 45-vector
        step; a single joint gets at most this).""")
    final_lr_fraction: float = setting(0.1, low=0.0, high=1.0, open_low=True, description="""
        Cosine decay of the three step sizes down to this fraction at the last iteration.""")
    delta: float = setting(5000.0, low=0.0, open_low=True, unit='1/m^2', description="""
        Fall-off of the distance-aware weights w_i = exp(-delta D_hat_i^2), per m^2 (paper).""")
    w_ge: float = setting(1.0, low=0.0, description="""
        Weight of L_ge (the grasp energy; 1 as in the paper's Eq. 9).""")
    w_root: float = setting(6.0, low=0.0, description="""
        Weight of L_root (m^2); 3 since the contact attraction (``w_contact``) pulls the hand
        towards the surface, 6 since the tighter ``tau_col`` pushes it further out (issue 14:
        r-Dist 5.4 -> 4.2 mm on the peers protocol; BENCHMARKS.md, "Shipped weights v2"); a
        single view uses ``single_view_w_root``.""")
    w_reg: float = setting(1e-3, low=0.0, description='Weight of L_reg (rad^2).')
    w_col: float = setting(20.0, low=0.0, description="""
        Weight of L_col (sum of squared excess depths, m^2).""")
    w_limit: float = setting(0.1, low=0.0, description='Weight of the joint-limit violation (rad^2).')
    w_dir: float = setting(0.05, low=0.0, description="""
        Weight of L_dir, the requested hand direction kept (``2 (1 - cos angle)``, about the
        squared angle in rad^2; needs the request's direction); 0: off, the paper's energy.
        0.05 took the peers protocol's Angle from 3.98 to 2.29 deg with the same penetration
        and holding (0.2: 1.05 deg, but the simulated displacement rose; BENCHMARKS.md,
        "Direction term").""")
    w_table: float = setting(100.0, low=0.0, description="""
        Weight of L_table (sum of squared depths below the support plane of the loop's hand
        vertices and of the forearm capsule, m^2); active only when a support plane is given.""")
    w_hidden: float = setting(0.0, low=0.0, description="""
        Weight of L_hidden, the hand -> object collision of loop vertices in unknown space
        (behind the observed surface along their view ray, ``geometry.visibility``): the
        squared excess over ``tau_col`` of their plausible depth ``min(t, T - t)`` (t behind
        the observed surface, T the plausible thickness). Active only with a viewpoint; it
        replaces the observed-surface collision and profile distance of those vertices, and
        the wrist's distance counts the plausible back; 0 turns the visibility-aware distance
        off (the observed surface everywhere; the default, because on the single-view
        benchmark it did not lower Pen 1 cm yet; docs/ARCHITECTURE.md).""")
    hidden_margin_m: float = setting(0.004, low=0.0, high=0.05, unit='m', description="""
        A loop vertex is in unknown space when it lies more than this behind the observed
        surface along its view ray (depth noise allowance).""")
    w_contact: float = setting(5.0, low=0.0, description="""
        Weight of L_contact, the contact attraction: the weighted mean squared gap
        ``max(D_opt - D_hat, 0)^2`` of the profile vertices the target puts in contact
        (``D_hat < contact_target_m``), so that removing penetration does not pull the
        contacts away from the surface (issue 14: the refined grasps held worse than the
        candidates in the peers' simulation; BENCHMARKS.md region peers).""")
    contact_target_m: float = setting(0.01, low=0.0, high=0.05, unit='m', description="""
        Profile vertices with a target distance below this are the intended contacts of
        L_contact.""")
    forearm_length_m: float = setting(0.25, low=0.0, high=1.0, unit='m', description="""
        Forearm kept above the support plane: a capsule from the wrist back along the hand's
        long axis (wrist -> middle knuckle) of this length.""")
    forearm_radius_m: float = setting(0.035, low=0.0, high=0.2, unit='m', description="""
        Radius of the forearm capsule.""")
    project_limits: bool = setting(True, description="""
        Clamp the local joints into the anatomical limits (in the hand's joint frames, where
        ``joint_limit_violation`` measures them) at the start and after every step, so that the
        refined hand never breaks a finger and the limit penalty never floods the step with a
        large, soon stale gradient.""")
    momentum: float = setting(0.7, low=0.0, high=1.0, open_high=True, description="""
        First-moment decay of the optimiser (Adam's beta1).""")
    tau_col: float = setting(0.001, low=0.0, unit='m', description="""
        Penetration tolerance tau_col (m); only depth beyond it is penalised. 1 mm since the
        corpus-v2 weights (issue 14): their candidates sit closer to the object, and at 2 mm
        the refined grasps kept more intersection volume (BENCHMARKS.md, "Shipped weights v2").""")
    tol: float = setting(0.005, low=0.0, description="""
        Early stopping: a candidate has converged when its best L_opt improved by less than
        ``tol`` (relative) + ``abs_tol`` over the last ``patience`` steps.""")
    abs_tol: float = setting(1e-8, low=0.0, unit='m^2', description="""
        Absolute part of the early-stopping threshold (m^2; 1e-8 = (0.1 mm)^2).""")
    patience: int = setting(8, low=1, unit='steps', description="""
        Window (steps) of the early-stopping criterion.""")
    min_iterations: int = setting(20, low=0, unit='steps', description="""
        No candidate stops before this many steps.""")
    max_object_points: int = setting(2048, low=16, description="""
        Object points used inside the loop (a farthest-point subset when the cloud is larger;
        the k-d tree queries barely depend on it, a denser cloud gives more reliable signs).""")
    num_collision_vertices: int = setting(256, low=0, description="""
        Hand vertices (besides the k profile vertices) used for collisions (FPS subset).""")
    nn_refresh: int = setting(6, low=1, unit='steps', description="""
        Nearest-neighbour correspondences are recomputed every ``nn_refresh`` steps (1: every
        step); the signed distances themselves are recomputed from the posed hand every step.""")
    sign_neighbours: int = setting(4, low=1, high=16, description="""
        Object points whose point-to-plane distances decide a hand vertex's collision depth (the
        largest counts: inside only when all agree). 1 = the plain nearest point.""")
    object_hand_radius_m: float = setting(0.02, low=0.0, open_low=True, unit='m', description="""
        Object -> hand term: only object points among the ``sign_neighbours`` nearest of some
        loop vertex and within this distance of it (the others cannot be inside the hand).""")
    depenetrate: bool = setting(True, description="""
        Before the loop, translate deeply penetrating candidates out along the (roughly
        coherent) depth-weighted mean object normal by half or all of the measured depth, when
        that lowers L_opt (see the module docstring).""")
    max_push_m: float = setting(0.04, low=0.0, unit='m', description="""
        Largest translation of the ``depenetrate`` push-out (m).""")
    plane_lift: bool = setting(True, description="""
        With a support plane, before the push-out: starts whose hand or forearm capsule reach
        below the plane are tried lifted along its normal, and rotated about their intended
        contacts (forearm at most horizontal) and lifted, when that lowers L_opt (see
        ``depenetrate``).""")
    plane_curl_rad: float = setting(1.2, low=0.0, high=1.5, unit='rad', description="""
        With ``plane_lift``: the starts below the plane are also tried with every finger's
        flexion raised by half and all of this (within the limits), then lifted, so that a
        hand reaching down past a low object curls its fingers instead of lifting its wrist
        away from the requested root distance; 0: off (issue 13: on the single-view
        protocol's sweep, r-Dist 11.4 -> 10.0 mm on single views and 10.2 -> 7.9 mm on the
        full surface with the table, `top` requests 17.4 -> 13.7 mm; BENCHMARKS.md, "Curled
        fingers instead of a lifted wrist").""")
    polish_iterations: int = setting(10, low=0, high=1000, unit='steps', description="""
        After the loop, candidates whose full hand is still deeper than ``tau_col +
        fail_margin_m`` in the object get this many more steps with the hand vertices that
        are deeper than ``tau_col`` added to the loop's collision vertices (the loop checks only
        ``num_collision_vertices`` of them: the rest went through thin parts unseen); 0: off.""")
    polish_vertices: int = setting(128, low=1, high=1000, description="""
        Most vertices the polish adds (the deepest of the union over those candidates).""")
    fail_margin_m: float = setting(1e-3, low=0.0, unit='m', description="""
        A result is ``failed`` when its max penetration exceeds tau_col + this margin.""")
    single_view_iterations: int = setting(60, low=0, high=100000, unit='steps', description="""
        ``iterations`` of a single view (a request with a viewpoint whose cloud came without
        normals; ``pipeline.scene.scene_view``):
        its candidates start further from the requested root distance and the observed and
        completed surface pushes the hand out, so it gets more steps and a stiffer root term
        (issue 13: single-view r-Dist 15.3 -> 11.4 mm, Pen 5 mm 11.5 -> 11.6 %, 10-34 % more
        time per single-view request; BENCHMARKS.md, "Single view: where r-Dist is lost").""")
    single_view_w_root: float = setting(10.0, low=0.0, description="""
        ``w_root`` of a single view (see ``single_view_iterations``).""")
    cpu_threads: int = setting(1, low=0, high=256, description="""
        Torch intra-op threads while refining on CPU (restored afterwards); 0 = leave torch's
        setting. The loop's tensors are tiny, so extra threads only add synchronisation, which on
        busy cores costs several times the work itself.""")

    def __post_init__(self):
        validate(self)

    def replace(self, **changes) -> 'RefinementConfig':
        """A copy with some fields changed (validated)."""
        return replace_settings(self, **changes)

    def for_single_view(self) -> 'RefinementConfig':
        """The settings of a single-view request: ``iterations`` and ``w_root`` replaced by
        ``single_view_iterations`` and ``single_view_w_root``."""
        return self.replace(iterations=self.single_view_iterations, w_root=self.single_view_w_root)
