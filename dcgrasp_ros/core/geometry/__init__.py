"""Geometry of object clouds and meshes: signed distances, the Distance Profile, normals,
downsampling, mesh distances, a grid SDF, the basis point set and object IO.

This layer imports only ``core.common``."""
from dcgrasp_ros.core.common.checks import MIN_POINTS
from dcgrasp_ros.core.geometry.cloud import (
    COORDINATE_LIMIT_M,
    OBJECT_EXTENT_RANGE_M,
    check_object_extent,
    clean_cloud,
    denoise_along_rays,
    downsample,
    estimate_normals,
    farthest_point_indices,
    neighbour_indices,
    voxel_indices,
)
from dcgrasp_ros.core.geometry.distance import (
    distance_profile,
    nearest_neighbor,
    neighbour_plane_distance,
    plane_distance,
    root_distance,
    signed_distance,
)
from dcgrasp_ros.core.geometry.mesh import (
    MeshDistance,
    closest_point_on_triangles,
    mesh_signed_distance,
    points_inside_mesh,
    sample_surface,
    vertex_normals,
    winding_number,
)
from dcgrasp_ros.core.geometry.sdf import ObjectSDF

__all__ = [
    'MIN_POINTS', 'nearest_neighbor', 'plane_distance', 'neighbour_plane_distance',
    'signed_distance', 'distance_profile', 'root_distance', 'clean_cloud', 'check_object_extent',
    'COORDINATE_LIMIT_M', 'OBJECT_EXTENT_RANGE_M', 'estimate_normals', 'denoise_along_rays',
    'farthest_point_indices', 'neighbour_indices', 'voxel_indices', 'downsample', 'closest_point_on_triangles',
    'winding_number', 'points_inside_mesh', 'vertex_normals', 'MeshDistance',
    'mesh_signed_distance', 'sample_surface', 'ObjectSDF',
]
