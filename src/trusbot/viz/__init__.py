"""Pictures of the robot from its own kinematics: 3D drawings and insertion animations.

matplotlib only, headless (figures are built on :class:`matplotlib.figure.Figure`
without pyplot, so no GUI backend is ever needed).
"""

from .draw import PoseStyle, RobotArtists, draw_robot, draw_target, draw_workspace, robot_figure
from .output import save_figure
from .scene import RobotScene, SceneOptions, robot_scene, workspace_scene

__all__ = ["robot_figure", "draw_robot", "draw_target", "draw_workspace", "PoseStyle",
           "RobotArtists", "save_figure", "robot_scene", "RobotScene", "SceneOptions",
           "workspace_scene"]
