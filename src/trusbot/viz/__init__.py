"""Pictures of the robot from its own kinematics: 3D drawings and insertion animations.

matplotlib only, headless (figures are built on :class:`matplotlib.figure.Figure`
without pyplot, so no GUI backend is ever needed).
"""

from .animation import write_animation
from .draw import PoseStyle, RobotArtists, draw_robot, draw_target, draw_workspace, robot_figure
from .insertion import PlannedInsertion, insertion_animation, insertion_figure
from .motion import Motion, motion_from_log, record_insertion
from .output import save_figure
from .scene import RobotScene, SceneOptions, robot_scene, workspace_scene

__all__ = ["robot_figure", "draw_robot", "draw_target", "draw_workspace", "PoseStyle",
           "RobotArtists", "save_figure", "robot_scene", "RobotScene", "SceneOptions",
           "workspace_scene", "write_animation", "Motion", "record_insertion", "motion_from_log",
           "PlannedInsertion", "insertion_figure", "insertion_animation"]
