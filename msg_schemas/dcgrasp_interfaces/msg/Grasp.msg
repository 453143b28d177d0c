# One grasp of a GenerateGrasps result: a human (MANO) hand posed on the object.
# Positions in metres, angles in radians unless a name says otherwise, all in the frame of the
# result's header (the frame of the cloud the grasps were made for).

# Position of this grasp in the result's grasps[] (0-based).
uint32 index

# Wrist (root joint) position and the hand's global orientation.
geometry_msgs/Pose wrist_pose
# Hand joint positions as the node publishes them on grasp/joint_states: name[] holds the
# joint position names (per joint, axis-angle x, y, z), position[] the radians; header as the result's.
sensor_msgs/JointState joint_state
# The 21 keypoints: the 16 joints (MANO order) then the fingertips thumb, index, middle, ring,
# pinky (names in the result's keypoint_names).
geometry_msgs/Point[] keypoints
# Achieved hand direction (unit vector, palm approach direction d of the paper).
geometry_msgs/Vector3 direction
# Achieved root distance r: wrist to the nearest object point, metres.
float64 root_distance

# Pre-grasp for execution: the wrist retracted along -direction by the node's pre-grasp
# distance parameter, with an opened hand.
geometry_msgs/Pose pre_grasp_wrist_pose
# Joint positions of the opened hand at the pre-grasp (same names as joint_state).
sensor_msgs/JointState pre_grasp_joint_state
# Smallest distance of the opened pre-grasp hand to the object points, metres (> 0: clear).
float64 pre_grasp_clearance
# True when the pre-grasp hand is clear of the object (pre_grasp_clearance above the node's margin).
bool pre_grasp_clear

# MANO parameters of the grasp, for users who rebuild the mesh: translation (added last) and the
# 16 x 3 axis-angle pose, row-major, pose[0:3] the global orientation. The shape (beta) is the
# result's shape, shared by every grasp.
float64[3] mano_translation
float64[48] mano_pose
# Generated target Distance Profile the refinement fitted (k values, metres; empty for the
# placement generator without a model).
float64[] distance_profile

# ---- per-grasp metrics (after refinement)
# Deepest hand vertex inside the object, metres, >= 0.
float64 max_penetration
# Some hand vertex within 1 cm of the object surface.
bool in_contact
# Share of the hand vertices within 1 cm of the surface, 0 .. 1.
float64 contact_ratio
# |root_distance - requested root distance|, metres.
float64 root_distance_error
# Angle between the requested and the achieved hand direction, degrees.
float64 angle_error_deg
# Weighted RMS error against the target Distance Profile, metres.
float64 profile_error
# The refinement marked this grasp as failed (penetration or profile above its limits).
bool failed
# The refinement stopped because it converged (not at its iteration cap).
bool converged
# Lowest signed distance of the hand and forearm to the support plane, metres; NaN when the
# goal gave no support plane (real-scenes issue).
float64 table_clearance
# Single views (estimated normals seen from the viewpoint): the share of the hand's contact
# vertices in unknown space behind the observed surface, 0 .. 1 (0 for a complete cloud); a
# conservative bound of the true depth, metres; and whether that bound exceeds 1 cm while
# max_penetration does not (such a grasp is not reported clean).
float64 unobserved_contact_share
float64 penetration_bound
bool penetration_uncertain

# ---- the same metrics for the diffusion candidate before refinement
float64 init_max_penetration
float64 init_profile_error
float64 init_root_distance_error
float64 init_angle_error_deg

# ---- the hand in the conventions of retargeting tools (README, Conventions)
# Robot-convention wrist pose: origin at the wrist joint, x out of the palm, z along the fingers,
# y to the thumb side (right hand) or to the little-finger side (left hand).
geometry_msgs/Pose wrist_pose_robot
# Wrist joint to middle fingertip of the rest (flat) hand of this grasp's shape, metres (the
# retargeting scale is robot length / hand_length_m).
float64 hand_length_m

# ---- robot hand: the grasp retargeted to the node's robot_hand and refined against the object
# (all empty / zero when robot_hand is 'none')
# URDF names of the actuated joints (as on grasp/robot_joint_states) and their positions
# (radians; metres for prismatic joints), within the URDF limits.
string[] robot_joint_names
float64[] robot_joint_positions
# Pose of the URDF root link.
geometry_msgs/Pose robot_base_pose
# Fingertip positions, in the order of the result's robot_fingertip_names.
geometry_msgs/Point[] robot_fingertips
# Robot-hand metrics by name (e.g. max_penetration_m, fingertips_in_contact, fingertip_error_m,
# joint_limit_violation; booleans as 0 / 1). Same length.
string[] robot_metric_names
float64[] robot_metric_values

# Further numeric metrics without a field of their own (e.g. added by later versions), by name;
# booleans as 0 / 1. Same length.
string[] metric_names
float64[] metric_values
