"""Left hands: a left grasp is the mirror image of a right grasp on the mirrored object.

(Being written: until then a left-hand request is refused with a clear error.)
"""
from __future__ import annotations

__all__ = ['generate_left']


def generate_left(pipeline, points, normals, request, *, progress=None, _refine_iterations=None):
    """Left-hand grasps for ``request`` (``hand_side='left'``)."""
    raise ValueError("GraspRequest.hand_side='left' is not supported yet; accepted: 'right'")
