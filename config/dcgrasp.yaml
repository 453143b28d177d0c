# Defaults of the grasp node (node name `dcgrasp`). Load with
#   ros2 run dcgrasp_ros grasp_node --ros-args --params-file config/dcgrasp.yaml
# Every parameter is declared with a type, description and range (`ros2 param describe
# /dcgrasp NAME`); floats are written as 1.0, never 1. Nested keys are the dotted
# parameter names (refinement.iterations). Read-only ones need a restart.
# checkpoint: '' = the shipped weights (refinement-only path when none ship), 'none' =
# force the refinement-only path, else a checkpoint directory.
# Generated from the configs' field metadata by `dcgrasp config --write`; do not edit.
dcgrasp:
  ros__parameters:
    # --- Node
    # Grasps per request when the request has no num_samples. Accepted: integer in [1, 64].
    num_samples: 8
    # Incoming clouds are downsampled (core geometry.downsample, farthest point sampling,
    # bounded time) to at most this many points. Accepted: integer in [32, 200000].
    max_cloud_points: 2048
    # A request is refused when the latest cloud was received longer ago than this (seconds,
    # node clock at reception); 0 disables the check. Accepted: number in [0.0, 1000000.0] s.
    max_cloud_age_s: 30.0
    # Requests waiting for the worker (besides the one being computed); when full, a request
    # gets an immediate busy error. [read-only] Accepted: integer in [1, 64].
    queue_length: 2
    # Requests taken off grasp_request and not yet validated (the subscription is KEEP_ALL,
    # its callback only queues the text); when full, a request gets an immediate busy error.
    # [read-only] Accepted: integer in [1, 100000].
    request_backlog: 1024
    # Largest accepted request JSON (UTF-8 bytes), checked before parsing; larger ones get an
    # invalid_request error. Accepted: integer in [256, 1048576] bytes.
    max_request_bytes: 65536
    # Sensor position for requests that give no viewpoint: 'frame_origin' (depth drivers
    # publish in the camera's optical frame: the sensor is at the origin of the cloud's
    # frame), 'fixed' (the viewpoint parameter, cloud frame) or 'none' (complete clouds: fused
    # scans, mesh samples). Estimated normals are oriented towards it (given normals are
    # kept). Accepted: one of 'frame_origin', 'fixed', 'none'.
    viewpoint_mode: 'frame_origin'
    # Sensor position [x, y, z] in the cloud frame for viewpoint_mode 'fixed'. Accepted: any
    # value.
    viewpoint: [0.0, 0.0, 0.0]
    # --- QoS of the object_cloud subscription
    qos:
      # Reliability of the object_cloud subscription. best_effort accepts both best-effort and
      # reliable publishers. [read-only] Accepted: one of 'best_effort', 'reliable'.
      reliability: 'best_effort'
      # History depth of the object_cloud subscription. [read-only] Accepted: integer in [1,
      # 100].
      depth: 2
    # --- Pipeline (core.pipeline.PipelineConfig)
    # Diffusion checkpoint directory; None = the shipped weights (dcgrasp_ros/weights/dcgrasp)
    # when present, else the refinement-only path; 'none' forces the refinement-only path.
    # [read-only] Accepted: a non-empty path string ('' = None) or None.
    checkpoint: ''
    # Hand model: 'builtin' (the open hand) or a path to MANO_RIGHT.pkl / .npz. [read-only]
    # Accepted: a non-empty path string.
    hand_model: 'builtin'
    # Torch device: 'cpu' or 'cuda[:N]'. [read-only] Accepted: a string matching
    # 'cpu|cuda(:[0-9]+)?'.
    device: 'cpu'
    # DDIM sampling steps (the sampler's own default). Accepted: integer in [1, 1000] steps.
    ddim_steps: 6
    # DDIM eta (0 = deterministic). Accepted: number in [0.0, 1.0].
    eta: 0.0
    # Classifier-free guidance scale lambda_shape (paper Eq. 8). Accepted: number in [0.0,
    # 50.0].
    guidance_shape: 1.0
    # Classifier-free guidance scale lambda_pose (paper Eq. 8). Accepted: number in [0.0,
    # 50.0].
    guidance_pose: 2.0
    # Distance-Profile guidance during denoising (see ``GraspPipeline._sample``). Accepted:
    # true or false.
    dp_guidance: true
    # Step size of the Distance-Profile guidance on the normalised x0 prediction. Accepted:
    # number in [0.0, 100.0].
    dp_guidance_scale: 0.05
    # Distance-Profile guidance only on DDIM steps whose timestep lies in this last fraction
    # of the noise schedule (the late, low-noise steps). Accepted: number in [0.0, 1.0].
    dp_guidance_fraction: 0.3
    # Object points the model and refinement see (farthest point sampling). Accepted: integer
    # in [32, 100000].
    max_points: 2048
    # Torch intra-op threads during a request on CPU (restored afterwards; 0 = leave torch's
    # setting). The request's tensors are small: on a busy 2-core CPU extra threads cost more
    # in synchronisation than they save. Accepted: integer in [0, 256].
    cpu_threads: 1
    # Refinement-only path: target profile = max(placed profile - offset, 0). Accepted: number
    # in [0.0, 0.1] m.
    placement_contact_offset_m: 0.01
    # Refinement-only path: finger flexion of the placed hand (0 flat, 1 fist). Accepted:
    # number in [0.0, 1.0].
    placement_finger_flex: 0.25
    # Pre-grasp for execution: the wrist retracted along -d (the achieved hand direction) by
    # this distance, with an opened hand (core.pipeline.pregrasp). Accepted: number in [0.0,
    # 0.3] m.
    pre_grasp_retreat_m: 0.1
    # Support plane: points at most this high above it are the table (dropped from the
    # object); also the inlier band of support_plane 'auto' (RANSAC). Accepted: number in
    # (0.0, 0.05] m.
    support_plane_threshold_m: 0.005
    # Single views (a viewpoint and no normals): the points are smoothed along their view rays
    # this many times before their normals are estimated (each moved onto the least-squares
    # plane of its 16 nearest neighbours; core.geometry.denoise_along_rays), since a depth
    # camera's noise lies along the ray; 0: off. Accepted: integer in [0, 10].
    view_denoise_iterations: 2
    # Single views (a viewpoint and no normals): 'mirror' adds the plausible hidden back (the
    # observed points mirrored about the object's centre plane) to the cloud the model and the
    # refinement see; 'none': the observed surface only (core.pipeline.scene). Accepted: one
    # of 'mirror', 'none'.
    view_completion: 'mirror'
    # The mirrored back is moved this much further from the sensor (a thicker,
    # penetration-safe estimate). 6 mm since the centre plane is found on world-horizontal
    # slices (issue 13 single-view protocol: Pen 1 cm 3.3 -> 2.3 %, F-Con 98.1 -> 98.6 %; 3 mm
    # let fingers into the hidden back, 9 mm put a published grasp 25 mm deep; BENCHMARKS.md,
    # "Direction term and the single-view centre"). Accepted: number in [0.0, 0.02] m.
    view_completion_margin_m: 0.006
    # Draw this many times num_samples candidates and refine the num_samples whose hand and
    # forearm reach least below the support plane (when one is given), then least deep into
    # the object (candidate_pool_rank) (1: off; sampling time grows with it). Accepted:
    # integer in [1, 8].
    candidate_pool: 2
    # The candidate pool of requests with a support plane (replaces candidate_pool there): the
    # model knows nothing of the table, so more of its candidates put fingers through it, and
    # the refinement then lifts the whole hand away from the requested root distance (issue 13
    # single-view protocol, pool 2 -> 4: r-Dist 16.8 -> 15.3 mm, Pen 5 mm 12.9 -> 12.0 %,
    # deepest published grasp 8.8 -> 5.3 mm; BENCHMARKS.md, "Candidate pool with a table").
    # Sampling time grows with it. Accepted: integer in [1, 8].
    candidate_pool_table: 4
    # With a support plane the pool first orders the candidates by how far hand and forearm
    # reach below it, in steps of this: candidates within one step tie and the least deep in
    # the object win (the refinement lifts, tilts or curls a shallow reach through the table,
    # not a hand deep in the object). Issue 13 single-view protocol, 0.1 mm -> 1 cm: r-Dist
    # 10.0 -> 9.7 mm, published grasps deeper than 5 mm 5 -> 3 of 72, their mean depth 1.04 ->
    # 0.81 mm; BENCHMARKS.md, "Curled fingers instead of a lifted wrist"). Accepted: number in
    # [0.0001, 0.1] m.
    candidate_pool_table_step_m: 0.01
    # Which requests draw the candidate pool: 'all' (default; complete clouds too, issue 14:
    # the refined grasps held better and penetrated less) or 'support_plane' (only requests
    # with a table). Accepted: one of 'support_plane', 'all'.
    candidate_pool_scope: 'all'
    # After the table, the pool prefers: 'depth' the least deep candidates; 'wrench' those not
    # deeper than 1 cm, then the most stable intended contacts (Ferrari-Canny epsilon).
    # Accepted: one of 'depth', 'wrench'.
    candidate_pool_rank: 'depth'
    # With a support plane, the best grasp is one whose hand and forearm stay at least this
    # high above the plane (table_clearance), when any does. Accepted: number in [-0.1, 0.1]
    # m.
    min_table_clearance_m: -0.005
    # Robot hand the human grasps are retargeted to and refined for against the object: 'none'
    # (default), 'allegro_right', 'fourier_right', 'allegro_left' (left requests), a
    # retargeting spec .json, or a .urdf with its spec '<name>.retarget.json' beside it
    # (core.robot.spec). A robot hand serves only requests of its own hand_side. [read-only]
    # Accepted: a non-empty path string.
    robot_hand: 'none'
    # --- Nested configs (e.g. core.refinement.RefinementConfig, paper Sec. 3.3)
    refinement:
      # Maximum optimiser steps per call (the batch stops early once every candidate has
      # converged); a single view uses ``single_view_iterations``. Accepted: integer in [0,
      # 100000] steps.
      iterations: 30
      # Step size of the global orientation ``pose[:, 0]`` (rad per step, norm of the step).
      # Accepted: number > 0.0 rad.
      lr: 0.02
      # Step size of the translation (m per step, norm of the step). Accepted: number > 0.0 m.
      translation_lr: 0.002
      # Step size of the 15 local joint rotations together (rad per step, norm of the
      # 45-vector step; a single joint gets at most this). Accepted: number > 0.0 rad.
      joint_lr: 0.04
      # Cosine decay of the three step sizes down to this fraction at the last iteration.
      # Accepted: number in (0.0, 1.0].
      final_lr_fraction: 0.1
      # Fall-off of the distance-aware weights w_i = exp(-delta D_hat_i^2), per m^2 (paper).
      # Accepted: number > 0.0 1/m^2.
      delta: 5000.0
      # Weight of L_ge (the grasp energy; 1 as in the paper's Eq. 9). Accepted: number >= 0.0.
      w_ge: 1.0
      # Weight of L_root (m^2); 3 since the contact attraction (``w_contact``) pulls the hand
      # towards the surface, 6 since the tighter ``tau_col`` pushes it further out (issue 14:
      # r-Dist 5.4 -> 4.2 mm on the peers protocol; BENCHMARKS.md, "Shipped weights v2"); a
      # single view uses ``single_view_w_root``. Accepted: number >= 0.0.
      w_root: 6.0
      # Weight of L_reg (rad^2). Accepted: number >= 0.0.
      w_reg: 0.001
      # Weight of L_col (sum of squared excess depths, m^2). Accepted: number >= 0.0.
      w_col: 20.0
      # Weight of the joint-limit violation (rad^2). Accepted: number >= 0.0.
      w_limit: 0.1
      # Weight of L_dir, the requested hand direction kept (``2 (1 - cos angle)``, about the
      # squared angle in rad^2; needs the request's direction); 0: off, the paper's energy.
      # 0.05 took the peers protocol's Angle from 3.98 to 2.29 deg with the same penetration
      # and holding (0.2: 1.05 deg, but the simulated displacement rose; BENCHMARKS.md,
      # "Direction term"). Accepted: number >= 0.0.
      w_dir: 0.05
      # Weight of L_table (sum of squared depths below the support plane of the loop's hand
      # vertices and of the forearm capsule, m^2); active only when a support plane is given.
      # Accepted: number >= 0.0.
      w_table: 100.0
      # Weight of L_hidden, the hand -> object collision of loop vertices in unknown space
      # (behind the observed surface along their view ray, ``geometry.visibility``): the
      # squared excess over ``tau_col`` of their plausible depth ``min(t, T - t)`` (t behind
      # the observed surface, T the plausible thickness). Active only with a viewpoint; it
      # replaces the observed-surface collision and profile distance of those vertices, and
      # the wrist's distance counts the plausible back; 0 turns the visibility-aware distance
      # off (the observed surface everywhere; the default, because on the single-view
      # benchmark it did not lower Pen 1 cm yet; docs/ARCHITECTURE.md). Accepted: number >=
      # 0.0.
      w_hidden: 0.0
      # A loop vertex is in unknown space when it lies more than this behind the observed
      # surface along its view ray (depth noise allowance). Accepted: number in [0.0, 0.05] m.
      hidden_margin_m: 0.004
      # Weight of L_contact, the contact attraction: the weighted mean squared gap ``max(D_opt
      # - D_hat, 0)^2`` of the profile vertices the target puts in contact (``D_hat <
      # contact_target_m``), so that removing penetration does not pull the contacts away from
      # the surface (issue 14: the refined grasps held worse than the candidates in the peers'
      # simulation; BENCHMARKS.md region peers). Accepted: number >= 0.0.
      w_contact: 5.0
      # Profile vertices with a target distance below this are the intended contacts of
      # L_contact. Accepted: number in [0.0, 0.05] m.
      contact_target_m: 0.01
      # Forearm kept above the support plane: a capsule from the wrist back along the hand's
      # long axis (wrist -> middle knuckle) of this length. Accepted: number in [0.0, 1.0] m.
      forearm_length_m: 0.25
      # Radius of the forearm capsule. Accepted: number in [0.0, 0.2] m.
      forearm_radius_m: 0.035
      # Clamp the local joints into the anatomical limits (in the hand's joint frames, where
      # ``joint_limit_violation`` measures them) at the start and after every step, so that
      # the refined hand never breaks a finger and the limit penalty never floods the step
      # with a large, soon stale gradient. Accepted: true or false.
      project_limits: true
      # First-moment decay of the optimiser (Adam's beta1). Accepted: number in [0.0, 1.0).
      momentum: 0.7
      # Penetration tolerance tau_col (m); only depth beyond it is penalised. 1 mm since the
      # corpus-v2 weights (issue 14): their candidates sit closer to the object, and at 2 mm
      # the refined grasps kept more intersection volume (BENCHMARKS.md, "Shipped weights
      # v2"). Accepted: number >= 0.0 m.
      tau_col: 0.001
      # Early stopping: a candidate has converged when its best L_opt improved by less than
      # ``tol`` (relative) + ``abs_tol`` over the last ``patience`` steps. Accepted: number >=
      # 0.0.
      tol: 0.005
      # Absolute part of the early-stopping threshold (m^2; 1e-8 = (0.1 mm)^2). Accepted:
      # number >= 0.0 m^2.
      abs_tol: 1.0e-08
      # Window (steps) of the early-stopping criterion. Accepted: integer >= 1 steps.
      patience: 8
      # No candidate stops before this many steps. Accepted: integer >= 0 steps.
      min_iterations: 20
      # Object points used inside the loop (a farthest-point subset when the cloud is larger;
      # the k-d tree queries barely depend on it, a denser cloud gives more reliable signs).
      # Accepted: integer >= 16.
      max_object_points: 2048
      # Hand vertices (besides the k profile vertices) used for collisions (FPS subset).
      # Accepted: integer >= 0.
      num_collision_vertices: 256
      # Nearest-neighbour correspondences are recomputed every ``nn_refresh`` steps (1: every
      # step); the signed distances themselves are recomputed from the posed hand every step.
      # Accepted: integer >= 1 steps.
      nn_refresh: 6
      # Object points whose point-to-plane distances decide a hand vertex's collision depth
      # (the largest counts: inside only when all agree). 1 = the plain nearest point.
      # Accepted: integer in [1, 16].
      sign_neighbours: 4
      # Object -> hand term: only object points among the ``sign_neighbours`` nearest of some
      # loop vertex and within this distance of it (the others cannot be inside the hand).
      # Accepted: number > 0.0 m.
      object_hand_radius_m: 0.02
      # Before the loop, translate deeply penetrating candidates out along the (roughly
      # coherent) depth-weighted mean object normal by half or all of the measured depth, when
      # that lowers L_opt (see the module docstring). Accepted: true or false.
      depenetrate: true
      # Largest translation of the ``depenetrate`` push-out (m). Accepted: number >= 0.0 m.
      max_push_m: 0.04
      # With a support plane, before the push-out: starts whose hand or forearm capsule reach
      # below the plane are tried lifted along its normal, and rotated about their intended
      # contacts (forearm at most horizontal) and lifted, when that lowers L_opt (see
      # ``depenetrate``). Accepted: true or false.
      plane_lift: true
      # With ``plane_lift``: the starts below the plane are also tried with every finger's
      # flexion raised by half and all of this (within the limits), then lifted, so that a
      # hand reaching down past a low object curls its fingers instead of lifting its wrist
      # away from the requested root distance; 0: off (issue 13: on the single-view protocol's
      # sweep, r-Dist 11.4 -> 10.0 mm on single views and 10.2 -> 7.9 mm on the full surface
      # with the table, `top` requests 17.4 -> 13.7 mm; BENCHMARKS.md, "Curled fingers instead
      # of a lifted wrist"). Accepted: number in [0.0, 1.5] rad.
      plane_curl_rad: 1.2
      # After the loop, candidates whose full hand is still deeper than ``tau_col +
      # fail_margin_m`` in the object get this many more steps with the hand vertices that are
      # deeper than ``tau_col`` added to the loop's collision vertices (the loop checks only
      # ``num_collision_vertices`` of them: the rest went through thin parts unseen); 0: off.
      # Accepted: integer in [0, 1000] steps.
      polish_iterations: 10
      # Most vertices the polish adds (the deepest of the union over those candidates).
      # Accepted: integer in [1, 1000].
      polish_vertices: 128
      # A result is ``failed`` when its max penetration exceeds tau_col + this margin.
      # Accepted: number >= 0.0 m.
      fail_margin_m: 0.001
      # ``iterations`` of a single view (a request with a viewpoint whose cloud came without
      # normals; ``pipeline.scene.scene_view``): its candidates start further from the
      # requested root distance and the observed and completed surface pushes the hand out, so
      # it gets more steps and a stiffer root term (issue 13: single-view r-Dist 15.3 -> 11.4
      # mm, Pen 5 mm 11.5 -> 11.6 %, 10-34 % more time per single-view request; BENCHMARKS.md,
      # "Single view: where r-Dist is lost"). Accepted: integer in [0, 100000] steps.
      single_view_iterations: 60
      # ``w_root`` of a single view (see ``single_view_iterations``). Accepted: number >= 0.0.
      single_view_w_root: 10.0
      # Torch intra-op threads while refining on CPU (restored afterwards); 0 = leave torch's
      # setting. The loop's tensors are tiny, so extra threads only add synchronisation, which
      # on busy cores costs several times the work itself. Accepted: integer in [0, 256].
      cpu_threads: 1
