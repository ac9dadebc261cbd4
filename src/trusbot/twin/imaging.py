"""The twin's TRUS image: a 3-D image frame with a true registration error, and fiducials.

The image frame {I} is the ultrasound volume's (what 3D Slicer shows and BRP's
``CLB_`` transform relates to the robot). By design it sits at the probe tip with
the base frame's axes (:func:`nominal_base_from_image`); the real one is off by
a small rotation and translation (the *registration error* a registration must
find). A point seen in the image is where it truly is, expressed in {I}, plus a
Gaussian fiducial localisation error (σ per axis; TRUS resolves a needle tip to a
few tenths of a millimetre).

:func:`collect_fiducials` is the registration protocol: the robot puts the needle
tip at several planned points spread over the prostate volume, the image sees the
tip, the robot's model says where it is in {B}; both go in a fiducial file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..calibration.registration import invert_transform, transform_points
from ..errors import ConfigError
from ..io.fiducials import FiducialData
from ..kinematics.robot import robot_fk
from ..params import JOINT_NAMES, Calibration, ProbeGeometry, RobotGeometry
from ..randomness import RNGLike, seed_from
from ..planning import plan
from ..insertion import execute_insertion, retract_needle
from ..safety import insertion_steps
from .robot import VirtualRobot

__all__ = ["TRUSImage", "nominal_base_from_image", "rotation_from_rotvec", "fiducial_targets",
           "collect_fiducials", "fiducial_joints", "move_to_plan", "turn_probe"]


def rotation_from_rotvec(rotvec_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (axis × angle, rad): Rodrigues' formula."""
    w = np.asarray(rotvec_rad, float).reshape(3)
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def nominal_base_from_image(probe: ProbeGeometry = ProbeGeometry()) -> np.ndarray:
    """The designed image frame: at the probe tip (translation 0), axes as the base's, (4, 4)."""
    T = np.eye(4)
    T[:3, 3] = [probe.axis_xy_mm[0], probe.axis_xy_mm[1], probe.tip_z_mm]
    return T


@dataclass
class TRUSImage:
    """The twin's image: true pose of {I} in {B} and the localisation noise.

    Attributes
    ----------
    true_base_from_image : ndarray, shape (4, 4)
    sigma_mm : float
        Fiducial/target localisation error per axis in the image, mm.
    rng : numpy.random.Generator
        Its noise stream (a Generator: it holds the state of a running tracker).
    """

    true_base_from_image: np.ndarray
    sigma_mm: float = 0.3
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        T = np.asarray(self.true_base_from_image, float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9):
            raise ConfigError("true_base_from_image must be a 4x4 rigid transform")
        if not (np.isfinite(self.sigma_mm) and self.sigma_mm >= 0):
            raise ConfigError(f"image sigma_mm = {self.sigma_mm} must be a finite number >= 0")
        self.true_base_from_image = T

    @classmethod
    def with_error(cls, geometry: RobotGeometry = RobotGeometry(), *,
                   rotation_rad: Sequence[float] | np.ndarray = (0.012, -0.008, 0.02),
                   translation_mm: Sequence[float] | np.ndarray = (1.5, -1.0, 2.0), sigma_mm: float = 0.3,
                   rng: RNGLike = 0) -> TRUSImage:
        """The nominal image frame moved by a rotation vector and a translation (the true error).

        ``rng`` seeds the localisation noise (stream 17 of ``seed_from(rng)``, :mod:`trusbot.randomness`).
        """
        E = np.eye(4)
        E[:3, :3] = rotation_from_rotvec(rotation_rad)
        E[:3, 3] = np.asarray(translation_mm, float)
        return cls(nominal_base_from_image(geometry.probe) @ E, sigma_mm,
                   np.random.default_rng([seed_from(rng), 17]))

    @property
    def true_image_from_base(self) -> np.ndarray:
        return invert_transform(self.true_base_from_image)

    def observe(self, points_base_mm: np.ndarray) -> np.ndarray:
        """Where the image shows base-frame points, with localisation noise, (..., 3) mm."""
        p = transform_points(self.true_image_from_base, points_base_mm)
        if self.sigma_mm > 0:
            p = p + self.rng.normal(0.0, self.sigma_mm, p.shape)
        return p

    def true_base(self, points_image_mm: np.ndarray) -> np.ndarray:
        """Where image points truly are in the base frame, (..., 3) mm."""
        return transform_points(self.true_base_from_image, points_image_mm)


def fiducial_targets(n_ring: int = 8, radius_mm: float = 15.0,
                     z_mm: tuple[float, float] = (-175.0, -215.0)) -> np.ndarray:
    """Needle-tip fiducial points over the prostate volume, (n_ring + 2, 3) mm.

    A ring of ``n_ring`` points alternating between the two depths, and the ring's
    centre at both depths: spread in all three directions, so no rotation is weak.
    """
    a = 2.0 * np.pi * np.arange(n_ring) / n_ring
    z = np.where(np.arange(n_ring) % 2 == 0, z_mm[0], z_mm[1])
    ring = np.column_stack([radius_mm * np.cos(a), radius_mm * np.sin(a), z])
    return np.vstack([ring, [[0.0, 0.0, z_mm[0]], [0.0, 0.0, z_mm[1]]]])


def turn_probe(robot: VirtualRobot, rotation_rad: float, translation_mm: float) -> np.ndarray:
    """Show another image: the needle out, then the probe to (rotation, translation).

    The first two moves of :func:`~trusbot.safety.insertion_steps` (retract, align), so the
    probe never moves with the needle in. Returns the joints the encoders then read, (8,).
    """
    target = robot.read_joints()
    target[0], target[1] = rotation_rad, translation_mm
    for _, q in insertion_steps(robot.read_joints(), target)[:2]:
        robot.move_joints(q)
    return robot.read_joints()


def move_to_plan(robot: VirtualRobot, joints: np.ndarray) -> None:
    """Run the safe insertion sequence to planned joints (retract, align, insert):
    :func:`trusbot.insertion.execute_insertion`."""
    execute_insertion(robot, joints)


def collect_fiducials(robot: VirtualRobot, image: TRUSImage, calibration: Calibration | None = None,
                      targets_base_mm: np.ndarray | None = None) -> FiducialData:
    """The registration protocol: needle tip at each target, seen in the image, known by the model.

    Parameters
    ----------
    robot : VirtualRobot
        Homed or not (homed here if needed).
    image : TRUSImage
    calibration : Calibration, optional
        The model the robot plans with and reports its tip by.
    targets_base_mm : array_like, shape (N, 3), optional
        Default :func:`fiducial_targets`.

    Returns
    -------
    FiducialData
        ``image_mm`` the tip in the image (noisy), ``base_mm`` the tip by the model's
        forward kinematics of the encoder joints, the joints as extra columns; ``lines`` as
        the CSV will have them.
        The needle is retracted at the end.
    """
    cal = calibration or Calibration()
    targets = fiducial_targets() if targets_base_mm is None else np.asarray(targets_base_mm, float)
    if not robot.homed:
        robot.home()
    image_pts, base_pts = np.empty(targets.shape), np.empty(targets.shape)
    joints = np.empty((len(targets), 8))
    for i, t in enumerate(targets):
        p = plan(t, geometry=robot.geometry, calibration=cal, current=robot.read_joints())
        move_to_plan(robot, p.joints)
        joints[i] = robot.read_joints()
        image_pts[i] = image.observe(robot.true_needle_tip())
        base_pts[i] = robot_fk(joints[i], robot.geometry, cal).needle_tip_mm
    retract_needle(robot)
    extra = {name: [repr(float(v)) for v in joints[:, j]] for j, name in enumerate(JOINT_NAMES)}
    return FiducialData(image_pts, base_pts, np.arange(2, len(targets) + 2), extra)


def fiducial_joints(data: FiducialData) -> np.ndarray:
    """The joints (N, 8) of fiducials from :func:`collect_fiducials` (which always records them)."""
    joints = data.joints()
    if joints is None:
        raise ConfigError("these fiducials carry no joint columns (not from collect_fiducials)")
    return joints
