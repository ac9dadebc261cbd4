"""The closed loop: insert in steps, see the needle in the TRUS frames, steer the bevel, re-insert if needed.

The open loop (:mod:`trusbot.insertion`) trusts the model to the end; in tissue the bevel
bends the needle and the gland moves (:mod:`trusbot.twin.tissue`). Here the insertion is
made in steps of ``step_mm``; after each:

1. a sagittal frame is detected (:func:`~trusbot.imaging.detect.detect_needle`) and, once the
   needle crosses it, a transverse frame (:func:`~trusbot.imaging.detect.detect_cross_section`);
   the detections are mapped to the base frame by the robot's calibrated probe model;
2. a Kalman filter on the tip position (base frame, 3 states) predicts the step by the
   needle's bend model (the robot's assumed curvature κ̂ along the bevel) with process
   noise per mm inserted, and updates on the insertion encoder (the tip's distance along the
   planned direction) and on each detection (the sagittal one measures the two
   in-plane coordinates, the transverse one the two across the needle). Its prior is the
   plan's tip-error budget, so the robot always states how sure it is;
3. the bevel is turned so that the arc that remains ends on the target as the image shows
   it: the curvature needed, c = 2·δ/L² for a lateral offset δ and depth L left, is made by
   duty-cycling the bevel (a fraction (1 + c/κ̂)/2 of each step towards δ, the rest half a
   turn away, Minhas et al. 2007), every turn a needle-only move;
4. where the offset cannot be steered out in the depth left (the predicted miss after
   steering above ``reinsert_miss_mm``, judged once ``judge_after_mm`` are in tissue, with
   ``reinsert_depth_mm`` still to go), or the tip arrives missing by more than that, the needle
   is taken out and re-inserted with the positioner aimed so as to cancel the offset seen:
   :func:`~trusbot.insertion.execute_insertion` makes that retraction and alignment in its
   one safe order (needle out first, always).

**The probe and the interlock.** DESIGN.md §9 lets no probe joint move while the needle is
in (:func:`~trusbot.safety.check_move`). So the probe is turned onto the needle's plane only
with the needle out — at the start and before each re-insertion — and stays there while the
needle advances; the transverse plane is put ``transverse_lead_mm`` short of the target so
that the needle crosses it with depth left to steer, and the off-plane deviation is seen there.
Every move this module commands is first passed through ``check_move`` and recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from .drivers.robot_driver import RobotDriver
from .errors import ConfigError
from .imaging.detect import NeedleDetection, detect_cross_section, detect_needle
from .imaging.planes import SAGITTAL, TRANSVERSE, ImagePlane, base_from_image, image_to_base
from .insertion import execute_insertion
from .kinematics.needle import needle_frame
from .kinematics.robot import robot_fk
from .params import Calibration
from .planning import Plan, plan
from .safety import check_move, insert_holding, retracted

__all__ = ["ClosedLoopOptions", "Frames", "LoopStep", "ClosedLoopResult", "closed_loop_insertion", "TipFilter",
           "encoder_update",
           "DEFAULT_NPOS_SD_MM"]

#: The uncertainty given to a tip reported by a navigator (BRP ``NPOS_``) without its own, mm per axis.
DEFAULT_NPOS_SD_MM = 0.5


class Frames(Protocol):
    """What the loop needs of the scanner: frames at the present joints, and the target seen in them."""

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The sagittal and the transverse frame now (uint8, the planes' shapes)."""

    def observe_target(self) -> np.ndarray:
        """Where the images show the target now (base frame, mm (3,)) — it moves with the gland."""


@dataclass(frozen=True)
class ClosedLoopOptions:
    """Settings of :func:`closed_loop_insertion`.

    Attributes
    ----------
    step_mm : float
        Insertion per step, mm.
    curvature_per_mm : float
        κ̂, the curvature the robot assumes for its needle, 1/mm (the range's geometric mean).
    process_sd_mm : float
        Random walk of the tip per √mm inserted, mm (what the bend model misses).
    transverse_lead_mm : float
        The transverse plane is put this far short of the target (along z), mm.
    reinsert_miss_mm : float
        Predicted miss, after steering, beyond which the needle is re-inserted, mm.
    reinsert_depth_mm : float
        Decide on re-insertion while at least this depth is left, mm.
    max_passes : int
        Insertions allowed (the first and the re-insertions).
    detection_floor_mm : float
        Added in quadrature to the detector's sd per axis: what its covariance leaves out (the
        elevation's blur of a needle slightly off the plane, the probe model's error), mm.
    encoder_sd_mm : float
        Smallest sd of the tip's position along the planned direction as the insertion encoder and
        the robot's model give it (the budget's along-needle sd when larger), mm.
    judge_after_mm : float
        In-tissue length before a re-insertion is considered, and shortest detected shaft whose
        direction is taken as the heading, mm.
    sagittal, transverse : ImagePlane
    """

    step_mm: float = 5.0
    curvature_per_mm: float = 1.0 / 1225.0
    process_sd_mm: float = 0.08
    transverse_lead_mm: float = 12.0
    reinsert_miss_mm: float = 1.5
    reinsert_depth_mm: float = 12.5
    max_passes: int = 3
    judge_after_mm: float = 20.0
    detection_floor_mm: float = 0.3
    encoder_sd_mm: float = 0.3
    sagittal: ImagePlane = SAGITTAL
    transverse: ImagePlane = TRANSVERSE

    def __post_init__(self) -> None:
        if not (self.step_mm > 0 and self.curvature_per_mm > 0 and self.max_passes >= 1):
            raise ConfigError(f"closed loop: step {self.step_mm} mm and curvature {self.curvature_per_mm} 1/mm "
                              f"must be > 0, passes {self.max_passes} >= 1")


@dataclass(frozen=True)
class LoopStep:
    """One step of the loop (after its moves), all in the base frame.

    Attributes
    ----------
    pass_index : int
    joints : ndarray, shape (8,)
    estimate_mm : ndarray, shape (3,)
        Filtered tip.
    covariance_mm2 : ndarray, shape (3, 3)
    sagittal_seen, transverse_seen : bool
    detected_mm : ndarray, shape (3,) or None
        The sagittal detection mapped to the base frame.
    target_mm : ndarray, shape (3,)
        The target as the image showed it.
    frame : ndarray or None
        The sagittal frame (kept when asked).
    detection : object
        The :class:`~trusbot.imaging.detect.NeedleDetection` of that frame.
    """

    pass_index: int
    joints: np.ndarray
    estimate_mm: np.ndarray
    covariance_mm2: np.ndarray
    sagittal_seen: bool
    transverse_seen: bool
    detected_mm: np.ndarray | None
    target_mm: np.ndarray
    frame: np.ndarray | None = None
    detection: object = None


@dataclass
class ClosedLoopResult:
    """What a closed-loop insertion did.

    Attributes
    ----------
    steps : list of LoopStep
    moves : list of (str, ndarray (8,))
        Every commanded move, each passed by ``check_move`` before it was sent.
    passes : int
    measured_error_mm : ndarray, shape (3,)
        Tip − target at the end as the images measure them (the filter's tip, the observed target).
    radius_95_mm : float
        The filter's 95 % radius of the tip at the end (largest semi-axis), mm.
    plans : list of Plan
    """

    steps: list[LoopStep] = field(default_factory=list)
    moves: list[tuple[str, np.ndarray]] = field(default_factory=list)
    passes: int = 0
    measured_error_mm: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    radius_95_mm: float = math.nan
    plans: list[Plan] = field(default_factory=list)


_CHI2_95_3 = 7.814727903251178


class TipFilter:
    """Kalman filter on the needle tip's position (3,), base frame, mm.

    :meth:`predict` moves it by the step the model expects, with process noise ``q_mm2`` across
    the needle (``along``) and a tenth of it along; :meth:`update` takes a measurement ``z`` of
    ``H x`` (H (2, 3) or (3, 3)) with covariance ``R`` (Joseph form, so P stays symmetric positive).
    """

    def __init__(self, x: np.ndarray, P: np.ndarray) -> None:
        self.x, self.P = np.asarray(x, float).copy(), np.asarray(P, float).copy()

    @property
    def radius_95_mm(self) -> float:
        """The 95 % radius (largest semi-axis of the 3-D ellipsoid) of the tip, mm."""
        return float(math.sqrt(_CHI2_95_3 * max(np.linalg.eigvalsh(self.P).max(), 0.0)))

    def predict(self, dx: np.ndarray, q_mm2: float, along: np.ndarray) -> None:
        self.x = self.x + dx
        perp = np.eye(3) - np.outer(along, along)
        self.P = self.P + q_mm2 * perp + 0.1 * q_mm2 * np.outer(along, along)

    def update(self, H: np.ndarray, z: np.ndarray, R: np.ndarray) -> None:
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        I_KH = np.eye(3) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive


def closed_loop_insertion(driver: RobotDriver, scanner: Frames, target_mm: np.ndarray, calibration: Calibration,
                          prior_covariance_mm2: np.ndarray, *, options: ClosedLoopOptions = ClosedLoopOptions(),
                          resolution: np.ndarray | None = None, keep_frames: bool = False,
                          on_step: Callable[[LoopStep], None] | None = None) -> ClosedLoopResult:
    """Insert the needle to ``target_mm`` under image feedback (module notes).

    Parameters
    ----------
    driver : RobotDriver
        Homed.
    scanner : Frames
    target_mm : array_like, shape (3,)
        The target as first seen (base frame), mm.
    calibration : Calibration
        The robot's model: plans and the probe's map of the images to the base frame.
    prior_covariance_mm2 : array_like, shape (3, 3)
        The plan's tip-error budget (the filter's prior at the target).
    options : ClosedLoopOptions
    resolution : array_like (8,), optional
        One encoder count per joint, for ``check_move`` of held joints.
    keep_frames : bool
        Keep each step's sagittal frame in the result.
    on_step : callable, optional
        Called with each :class:`LoopStep`.

    Returns
    -------
    ClosedLoopResult
    """
    geometry = driver.geometry
    probe = geometry.probe
    result = ClosedLoopResult()
    goal = np.asarray(target_mm, float).reshape(3)
    aim = goal.copy()
    P0 = np.asarray(prior_covariance_mm2, float).reshape(3, 3)

    def move(name: str, q: np.ndarray) -> None:
        check_move(driver.read_joints(), q, geometry, resolution)
        result.moves.append((name, np.asarray(q, float).copy()))
        driver.move_joints(q)

    kf: TipFilter | None = None
    for pass_index in range(options.max_passes):
        result.passes = pass_index + 1
        p = plan(aim, geometry=geometry, calibration=calibration, current=driver.read_joints())
        result.plans.append(p)
        # the probe: the sagittal plane on the needle (the plan's), the transverse short of the target
        start = p.joints.copy()
        start[1] = float(np.clip(start[1] - options.transverse_lead_mm, *probe.translation_limits_mm))
        start = retracted(start)
        _recorded(execute_insertion, driver, start, result, geometry, resolution)
        d = p.direction
        m1, m2 = needle_frame(d)
        entry = p.t2_mm.copy()
        kf = TipFilter(entry, P0)
        phi = float(driver.read_joints()[6])
        heading = d.copy()
        depth_total = p.joints[7]
        reinsert = False
        while True:
            q_now = driver.read_joints()
            target_seen = scanner.observe_target()
            to_target = target_seen - kf.x
            left = float(to_target @ heading)
            if left <= 1e-3:
                # arrived: if the images say the tip misses by more than a re-insertion is worth, go again
                miss_now = target_seen - kf.x
                if pass_index + 1 < options.max_passes and np.linalg.norm(miss_now) > options.reinsert_miss_mm:
                    reinsert = True
                    aim = aim + miss_now
                    goal = target_seen
                break
            ds = min(options.step_mm, left)
            # steering: the curvature that brings the arc that remains onto the target
            lateral = to_target - left * heading
            c_needed = 2.0 * float(np.linalg.norm(lateral)) / max(left * left, 1e-9)
            # decide on re-insertion only once the images have seen enough of the needle to say
            in_tissue = q_now[7] > 0 and kf.x[2] < geometry.insertion_plane_z_mm - options.judge_after_mm
            if (pass_index + 1 < options.max_passes and left > 0 and in_tissue
                    and left < depth_total - 5.0):
                reachable = 0.5 * options.curvature_per_mm * left * left
                miss = float(np.linalg.norm(lateral)) - reachable
                if miss > options.reinsert_miss_mm and left >= options.reinsert_depth_mm:
                    reinsert = True
                    # aim so as to cancel the offset seen: the error at the tip, carried to the target
                    aim = aim + _offset_at_target(kf.x, heading, target_seen)
                    goal = target_seen
                    break
            if c_needed > 1e-9 and np.linalg.norm(lateral) > 1e-6:
                toward = float(math.atan2(lateral @ m2, lateral @ m1))
                frac = 0.5 * (1.0 + min(c_needed / options.curvature_per_mm, 1.0))
            else:
                toward, frac = phi, 0.5
            pieces = [(toward, frac * ds), (toward + math.pi, (1.0 - frac) * ds)]
            for angle, length in pieces:
                if length < 1e-3:
                    continue
                angle = _wrap(angle, geometry.needle.rotation_limits_rad)
                if abs(angle - driver.read_joints()[6]) > 1e-9:
                    q = driver.read_joints()
                    q[6] = angle
                    move("turn bevel", q)
                now = driver.read_joints()
                deeper = np.concatenate([now[:7], [min(now[7] + length, geometry.needle.insertion_limits_mm[1])]])
                move("insert step", insert_holding(now, deeper))
                b = math.cos(angle) * m1 + math.sin(angle) * m2
                k = options.curvature_per_mm
                dx = heading * length + b * 0.5 * k * length * length
                heading = heading + b * k * length
                heading /= np.linalg.norm(heading)
                kf.predict(dx, options.process_sd_mm ** 2 * length, heading)
                # the insertion encoder: where the model puts the tip along the planned direction (a needle
                # bending with metres' radius is shorter along its chord by under 0.01 mm), as sure as the
                # plan's budget says along the needle; images leave this least sure (a needle leaving the
                # plane looks shorter), so it anchors the filter along the needle
                encoder_update(kf, robot_fk(driver.read_joints(), geometry, calibration).needle_tip_mm, d,
                               max(float(d @ P0 @ d), options.encoder_sd_mm ** 2))
                phi = angle
            step = _observe(driver, scanner, kf, calibration, options, pass_index, keep_frames, heading)
            if step.sagittal_seen and getattr(step.detection, "length_mm", 0.0) >= options.judge_after_mm:
                heading = _heading_from(step, heading, driver, calibration, options)
            result.steps.append(step)
            if on_step is not None:
                on_step(step)
        if not reinsert:
            break
    assert kf is not None
    final_target = scanner.observe_target()
    result.measured_error_mm = kf.x - final_target
    result.radius_95_mm = kf.radius_95_mm
    return result


def encoder_update(kf: TipFilter, model_tip_mm: np.ndarray, direction: np.ndarray, variance_mm2: float) -> None:
    """Update ``kf`` on the insertion encoder: the tip's position along ``direction`` is the model's.

    A 1-D measurement (direction · tip = direction · model tip, variance ``variance_mm2``): it
    constrains the filter along the needle, where images are least sure, and leaves it free across.
    """
    d = np.asarray(direction, float)
    kf.update(d[None, :], np.array([d @ np.asarray(model_tip_mm, float)]), np.array([[variance_mm2]]))


def _recorded(execute, driver, joints, result: ClosedLoopResult, geometry, resolution) -> None:
    """Run :func:`execute_insertion`, checking and recording each of its moves."""
    def on(name: str, q: np.ndarray) -> None:
        check_move(driver.read_joints(), q, geometry, resolution)
        result.moves.append((name, np.asarray(q, float).copy()))

    execute(driver, joints, on_step=on)


def _offset_at_target(tip: np.ndarray, heading: np.ndarray, target: np.ndarray) -> np.ndarray:
    """How far the straight continuation of the needle passes the target, reversed: the aim's shift."""
    rel = target - tip
    return rel - (rel @ heading) * heading


def _wrap(angle: float, limits: tuple[float, float]) -> float:
    lo, hi = limits
    a = (angle - lo) % (2.0 * math.pi) + lo
    return float(min(max(a, lo), hi))


def _observe(driver, scanner: Frames, kf: TipFilter, calibration: Calibration, options: ClosedLoopOptions,
             pass_index: int, keep_frames: bool, heading: np.ndarray) -> LoopStep:
    q = driver.read_joints()
    probe = driver.geometry.probe
    sag, trans = scanner.frames()
    det = detect_needle(sag, options.sagittal.pixel_mm, "right")
    detected = None
    sag_seen = trans_seen = False
    if det.found and det.tip_mm is not None and det.covariance_mm2 is not None:
        T = base_from_image(options.sagittal, q[0], q[1], probe, calibration.probe)
        H = T[:3, :2].T  # in-plane axes (x, y) of the image in the base frame, rows (2, 3)
        # the image coordinates of a base point p are H (p − o): the measurement of H p is tip + H o
        o = T[:3, 3]
        z = det.tip_mm + H @ o
        detected = image_to_base(det.tip_mm, options.sagittal, q[0], q[1], probe, calibration.probe)
        # a tip found short of where the filter expects it is where the needle left the plane: skip
        innovation = H @ kf.x - z
        S = H @ kf.P @ H.T + det.covariance_mm2
        if float(innovation @ np.linalg.solve(S, innovation)) < 50.0:
            kf.update(H, z, det.covariance_mm2 + np.eye(2) * options.detection_floor_mm ** 2)
            sag_seen = True
    cross = detect_cross_section(trans, options.transverse.pixel_mm)
    if cross.found and cross.centre_mm is not None and cross.covariance_mm2 is not None:
        T = base_from_image(options.transverse, q[0], q[1], probe, calibration.probe)
        o = T[:3, 3]
        H = T[:3, :2].T
        z_plane = float(o[2])
        if kf.x[2] < z_plane - 1.0:  # the tip is past the plane: the crossing is a shaft point
            # carry the crossing to the tip along the heading: tip = crossing + heading·λ
            lam = (kf.x[2] - z_plane) / heading[2] if abs(heading[2]) > 1e-6 else 0.0
            crossing = image_to_base(cross.centre_mm, options.transverse, q[0], q[1], probe, calibration.probe)
            tip_from_cross = crossing + heading * lam
            # the transverse measures the two directions in its plane; add the heading's uncertainty
            extra = (0.01 * abs(lam)) ** 2
            kf.update(H, H @ tip_from_cross, cross.covariance_mm2 + np.eye(2) * extra)
            trans_seen = True
    target = scanner.observe_target()
    return LoopStep(pass_index, q, kf.x.copy(), kf.P.copy(), sag_seen, trans_seen, detected, target,
                    sag if keep_frames else None, det)


def _heading_from(step: LoopStep, heading: np.ndarray, driver, calibration: Calibration,
                  options: ClosedLoopOptions) -> np.ndarray:
    """The heading with its in-plane part replaced by the detected shaft's direction at the tip."""
    det = step.detection
    assert isinstance(det, NeedleDetection) and det.direction is not None
    q = step.joints
    T = base_from_image(options.sagittal, q[0], q[1], driver.geometry.probe, calibration.probe)
    d_img = np.asarray(det.direction, float)
    in_plane = T[:3, 0] * d_img[0] + T[:3, 1] * d_img[1]
    normal = T[:3, 2]
    off = float(heading @ normal)
    h = in_plane * math.sqrt(max(1.0 - off * off, 0.0)) + normal * off
    return h / np.linalg.norm(h)
