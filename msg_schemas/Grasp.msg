# One grasp of a GraspResult (typed equivalent of a grasp_result.schema.json `grasps` entry).
# Metres, radians, in the frame of GraspResult.header.

uint32 index
float64[3] translation          # MANO translation (added last)
float64[48] pose                # 16x3 axis-angle, row-major, MANO joint order; pose[0:3] global orientation
float64[10] shape               # beta
geometry_msgs/Point root        # root joint (wrist)
geometry_msgs/Quaternion wrist_orientation
geometry_msgs/Vector3 direction # achieved hand direction (unit)
float64 root_distance           # achieved, metres
geometry_msgs/Point[21] keypoints  # 16 joints then fingertips thumb, index, middle, ring, pinky
float64[] joint_positions       # order: GraspResult.joint_position_names
float64[] distance_profile      # generated target profile (k values, metres)
string[] metric_names
float64[] metric_values
