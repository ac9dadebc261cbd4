"""Kinematics of the robot: one stage (eqs. 1, 3), the assembly (eqs. 2, 4), needle driver, probe, all 8 joints."""

from .assembly import (line_plane_intersection, needle_axis, needle_point, positioner_linkage,
                       stage_end_points)
from .needle import insertion_for_target, needle_direction, needle_frame, needle_tip, needle_tip_jacobian
from .probe import (base_to_sagittal, base_to_transverse, probe_frame, probe_joints, probe_joints_for_target,
                    probe_point, probe_point_jacobian, probe_tip, sagittal_off_plane, sagittal_to_base,
                    transverse_off_plane, transverse_to_base)
from .robot import (RobotPose, check_joint_limits, joint_limits, joints_from_mapping,
                    joints_to_mapping, robot_fk)
from .stage_fk import (LINKAGE_LINKS, LINKAGE_POINTS, StageReach, manipulability, rho_from_delta,
                       singularity_margin_rad, stage_fk, stage_jacobian_errors, stage_jacobian_joints,
                       stage_linkage_points, stage_reach, stage_reach_mm)
from .stage_ik import IK_REASONS, StageIK, stage_ik
from .stage_limits import STAGE_STATUS, StageFK, stage_fk_checked, stage_joint_status

__all__ = [
    "rho_from_delta", "stage_fk", "stage_ik", "StageIK", "IK_REASONS", "stage_jacobian_joints",
    "stage_jacobian_errors", "stage_reach_mm", "singularity_margin_rad", "manipulability",
    "stage_linkage_points", "LINKAGE_POINTS", "LINKAGE_LINKS", "positioner_linkage",
    "stage_reach", "StageReach", "stage_fk_checked", "stage_joint_status", "StageFK", "STAGE_STATUS",
    "stage_end_points", "needle_axis", "needle_point", "line_plane_intersection",
    "needle_frame", "needle_direction", "needle_tip", "needle_tip_jacobian", "insertion_for_target",
    "probe_frame", "probe_point", "probe_point_jacobian",
    "probe_tip", "sagittal_to_base", "transverse_to_base", "base_to_sagittal",
    "base_to_transverse", "sagittal_off_plane", "transverse_off_plane", "probe_joints_for_target", "probe_joints",
    "RobotPose", "robot_fk", "joints_from_mapping", "joints_to_mapping", "joint_limits",
    "check_joint_limits",
]
