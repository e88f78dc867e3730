"""Pure geometry: rotations (paper 000's Euler convention), rigid transforms, planes."""

from dockpose.geometry.planes import plane_in_b_from_plane_in_a, plane_rotated_about_z
from dockpose.geometry.rotations import (
    R_from_euler_zyx,
    R_from_quat_wxyz,
    R_from_rotvec,
    R_nearest_from_matrix,
    euler_zyx_from_R,
    quat_wxyz_from_R,
    rotvec_from_R,
)
from dockpose.geometry.transforms import Pose

__all__ = [
    "Pose",
    "R_from_euler_zyx",
    "R_from_quat_wxyz",
    "R_from_rotvec",
    "R_nearest_from_matrix",
    "euler_zyx_from_R",
    "plane_in_b_from_plane_in_a",
    "plane_rotated_about_z",
    "quat_wxyz_from_R",
    "rotvec_from_R",
]
