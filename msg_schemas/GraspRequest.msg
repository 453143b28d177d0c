# Typed equivalent of grasp_request.schema.json, for stacks that build an interface package
# (copy into <your>_interfaces/msg/ and add to rosidl_generate_interfaces). The node itself
# listens to std_msgs/String JSON on `grasp_request`.
#
# Absent controls are sampled by the model: use the has_* flags.

string request_id              # echoed in the result

bool has_direction
float64[3] direction           # hand direction in the cloud frame; normalised, must be non-zero

bool has_root_distance
float64 root_distance          # metres, wrist to nearest object point, 0 < r <= 0.3

bool has_shape
float64[10] shape              # beta, each in -5.0 .. 5.0

uint16 num_samples 0           # 1 .. 64; 0: the node's num_samples parameter

bool has_seed
uint64 seed                    # reproducible sampling when has_seed
