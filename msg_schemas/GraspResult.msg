# Typed equivalent of grasp_result.schema.json (the node publishes it as std_msgs/String JSON
# on `grasp/result`). Exactly one per request.

std_msgs/Header header          # frame and stamp of the cloud used
string request_id
string STATUS_OK=ok
string STATUS_ERROR=error
string status
string error                    # what was wrong and how to fix it; empty when ok
string error_code               # invalid_json, invalid_request, no_cloud, stale_cloud, bad_cloud, busy, pipeline_error, shutting_down
string hand_id
string[] joint_names            # 16, MANO order
string[] joint_position_names
uint32 best_index               # lowest max penetration, then lowest weighted profile error
Grasp[] grasps
float64[3] requested_direction  # NaN when sampled
float64 requested_root_distance # NaN when sampled
string[] timing_names           # preprocess_s, sampling_s, refinement_s, total_s, queue_wait_s, node_total_s
float64[] timing_values
