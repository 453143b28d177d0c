"""dcgrasp_ros: DCGrasp distance-aware controllable grasp generation as a ROS 2 node.

The algorithm lives in :mod:`dcgrasp_ros.core` (ROS-free); the node, message conversions,
parameters, client and CLI are thin layers on top of it.
"""
__version__ = '0.1.0'
