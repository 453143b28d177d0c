# Defaults of the grasp node (node name `dcgrasp`). Load with
#   ros2 run dcgrasp_ros grasp_node --ros-args --params-file config/dcgrasp.yaml
# Every parameter is declared with a type, description and range (`ros2 param describe
# /dcgrasp NAME`); floats are written as 1.0, never 1. Nested keys are the dotted
# parameter names (refinement.iterations). Read-only ones need a restart.
# checkpoint: '' = the shipped weights (refinement-only path when none ship), 'none' =
# force the refinement-only path, else a checkpoint directory.
dcgrasp:
  ros__parameters:
    # --- Node
    # Grasps per request when the request has no num_samples. Range [1, 64].
    num_samples: 8
    # Incoming clouds are downsampled (core geometry.downsample, farthest point sampling,
    # bounded time) to at most this many points. Range [32, 200000].
    max_cloud_points: 2048
    # A request is refused when the latest cloud was received longer ago than this (seconds,
    # node clock at reception); 0 disables the check. Range [0.0, 1000000.0].
    max_cloud_age_s: 30.0
    # Requests waiting for the worker (besides the one being computed); when full, a request
    # gets an immediate busy error. [read-only] Range [1, 64].
    queue_length: 2
    # --- QoS of the object_cloud subscription
    qos:
      # Reliability of the object_cloud subscription. best_effort accepts both best-effort and
      # reliable publishers. [read-only] One of: best_effort, reliable.
      reliability: 'best_effort'
      # History depth of the object_cloud subscription. [read-only] Range [1, 100].
      depth: 2
    # --- Pipeline (core.pipeline.PipelineConfig)
    # Diffusion checkpoint directory; None = the shipped weights (dcgrasp_ros/weights/dcgrasp)
    # when present, else the refinement-only path; 'none' forces the refinement-only path.
    # [read-only]
    checkpoint: ''
    # Hand model: 'builtin' (the open hand) or a path to MANO_RIGHT.pkl / .npz. [read-only]
    hand_model: 'builtin'
    # Torch device: 'cpu' or 'cuda[:N]'. [read-only]
    device: 'cpu'
    # DDIM sampling steps. Range [1, 1000].
    ddim_steps: 10
    # DDIM eta (0 = deterministic). Range [0.0, 1.0].
    eta: 0.0
    # Classifier-free guidance scale lambda_shape (paper Eq. 8). Range [0.0, 50.0].
    guidance_shape: 1.5
    # Classifier-free guidance scale lambda_pose (paper Eq. 8). Range [0.0, 50.0].
    guidance_pose: 2.0
    # Distance-Profile guidance during denoising.
    dp_guidance: true
    # Object points the model and refinement see (farthest point sampling). Range [32,
    # 100000].
    max_points: 2048
    # Refinement-only path: target profile = max(placed profile - offset, 0). Range [0.0,
    # 0.1].
    placement_contact_offset_m: 0.01
    # Refinement-only path: finger flexion of the placed hand (0 flat, 1 fist). Range [0.0,
    # 1.0].
    placement_finger_flex: 0.25
    # --- Refinement (core.refinement.RefinementConfig, paper Sec. 3.3)
    refinement:
      # Maximum Adam steps per call (all candidates stop early once converged). Range [0,
      # 100000].
      iterations: 120
      # Adam step size of the axis-angle pose (rad per step).
      lr: 0.015
      # Adam step size of the translation (m per step).
      translation_lr: 0.0025
      # Cosine decay of both step sizes down to this fraction at the last iteration.
      final_lr_fraction: 0.1
      # Fall-off of the distance-aware weights w_i = exp(-delta D_hat_i^2), per m^2 (paper).
      delta: 5000.0
      # Weight of L_root (m^2).
      w_root: 1.0
      # Weight of L_reg (rad^2).
      w_reg: 0.001
      # Weight of L_col (sum of squared excess depths, m^2).
      w_col: 1.0
      # Weight of the joint-limit violation (rad^2).
      w_limit: 0.1
      # Penetration tolerance tau_col (m); only depth beyond it is penalised.
      tau_col: 0.002
      # Early stopping: a candidate has converged when its best L_opt improved by less than
      # ``tol`` (relative) + ``abs_tol`` for ``patience`` consecutive steps.
      tol: 0.001
      # Absolute part of the early-stopping threshold (m^2).
      abs_tol: 1.0e-09
      # Steps without sufficient improvement before a candidate is frozen.
      patience: 12
      # No candidate stops before this many steps.
      min_iterations: 20
      # Object points used inside the loop (random subset of the cloud when larger).
      max_object_points: 768
      # Hand vertices (besides the k profile vertices) used for collisions (FPS subset).
      num_collision_vertices: 320
      # Per-candidate gradient-norm clip (after the non-finite entries are zeroed).
      max_grad_norm: 1.0
      # A result is ``failed`` when its max penetration exceeds tau_col + this margin.
      fail_margin_m: 0.001
