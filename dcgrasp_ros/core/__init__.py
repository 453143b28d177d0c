"""ROS-free core of dcgrasp_ros: hand model, rotations, geometry, BPS, diffusion model,
sampler, refinement, metrics, corpus and pipeline. Never imports rclpy or message packages."""
