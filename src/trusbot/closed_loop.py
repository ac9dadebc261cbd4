"""The closed loop: insert in steps, see the needle in the TRUS frames, steer the bevel, re-insert if needed.

The open loop (:mod:`trusbot.insertion`) trusts the model to the end; in tissue the bevel
bends the needle and the gland moves (:mod:`trusbot.twin.tissue`). Here the insertion is
made in steps of ``step_mm``; after each:

1. **Estimate.** A Kalman filter of the needle (:mod:`trusbot.tip_filter`: tip, heading and
   the tissue's curvature κ, base frame) predicts the step by Webster's bend model with the
   bevel as commanded, and takes the detections: the sagittal frame's tip
   (:func:`~trusbot.imaging.detect.detect_needle`, its in-plane coordinates with the
   detector's own covariance) and, on a long shaft, its direction; and, once the tip has
   passed the transverse plane, the crossing there
   (:func:`~trusbot.imaging.detect.detect_cross_section`), taken once per insertion (it is a
   fixed point of the shaft) for what only it sees, the position across the sagittal plane,
   carried to the tip by the filter's heading. The depth both planes see is the sagittal's:
   the two detectors may refer it to different points of the needle's section (its near wall,
   its axis). A second filter follows the target as the images show it, its process noise the
   gland's displacement over the tissue model's ranges
   (:func:`~trusbot.tip_filter.gland_increment`). The tip filter's prior is the plan's
   tip-error budget; κ's is the tissue model's range (:func:`~trusbot.tip_filter.curvature_prior`),
   and what one insertion learnt of κ the next starts from.
2. **Misses are said.** A frame whose detector finds no needle where one should be, or whose
   detection lies beyond the 99.9 % gate of the filter's prediction, updates nothing: it is
   logged (logger ``trusbot.closed_loop``), counted and listed in the result; the filter's
   uncertainty grows by the step's process noise until a detection comes.
3. **Steer.** The bevel is turned so that the arc that remains ends on the target: the
   curvature needed, c = 2·δ/L² for a lateral offset δ and depth L left, is made by
   duty-cycling the bevel (a fraction (1 + c/κ̂)/2 of each step towards δ, the rest half a turn
   away, Minhas et al. 2007) with the filter's κ̂; every turn is a needle-only move.
4. **Re-insert** where steering cannot make it: once the filter knows the tip across both
   directions (its lateral sd under ``informed_sd_mm``) and while ``reinsert_depth_mm`` are
   left, the final miss is predicted — the offset the steering cannot remove with a curvature
   at the lower end of the filter's 90 % interval (said with its 95 % bound, the lateral
   uncertainty carried to the target added) — and beyond ``goal_mm`` the needle is taken out
   and re-inserted; on arrival too, if the estimated miss exceeds ``goal_mm``; and when the
   sagittal plane has not seen the needle in ``lost_after_mm`` of tissue (it runs out of the
   beam) once the transverse plane has shown where it is. A fresh insertion is a new draw of
   the positioner's repeatability: re-inserting pays where the miss it leaves is likely larger.

**Re-aiming.** The tip's prior splits into what every positioner move draws anew
(``redrawn_covariance_mm2``: the budget's pose scatter) and what persists (the rest). Each
insertion observes the straight entry line's offset at the target (its estimated miss less
the deflection the steering made); a third filter of the persistent offset takes it with the
redrawn part as noise, and the next plan aims by the offset it estimates. Correcting a
re-insertion by the whole offset seen would add the last move's random part to the next
one's; shrinking to the persistent part does not.

**The probe and the interlock.** DESIGN.md §9 lets no probe joint move while the needle is
in (:func:`~trusbot.safety.check_move`). So the probe is turned onto the needle's plane only
with the needle out — at the start and before each re-insertion, after
:func:`~trusbot.insertion.execute_insertion` has retracted it through
:func:`~trusbot.insertion.retract_needle` — and stays there while the needle advances; the
transverse plane is put ``transverse_lead_mm`` short of the target. Every move this module
commands is first passed through ``check_move`` and recorded.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from .drivers.robot_driver import RobotDriver
from .errors import ConfigError
from .imaging.detect import MIN_LENGTH_MM, detect_cross_section, detect_needle
from .imaging.planes import SAGITTAL, TRANSVERSE, ImagePlane, base_from_image, image_to_base
from .insertion import execute_insertion
from .kinematics.needle import needle_frame
from .kinematics.probe import probe_joints_for_target
from .kinematics.robot import robot_fk
from .params import Calibration
from .planning import Plan, plan
from .safety import check_move, insert_holding, retracted
from .tip_filter import CHI2_95_2, TipFilter, bend_transition, curvature_prior, gland_increment, needle_state
from .tissue_ranges import CURVATURE_RANGE_PER_MM, GLAND_LENGTH_RANGE_MM, GLAND_SHIFT_RANGE_MM

__all__ = ["ClosedLoopOptions", "Frames", "LoopStep", "ClosedLoopResult", "closed_loop_insertion", "TipFilter",
           "encoder_update", "DEFAULT_NPOS_SD_MM"]

log = logging.getLogger("trusbot.closed_loop")

#: The uncertainty given to a tip reported by a navigator (BRP ``NPOS_``) without its own, mm per axis.
DEFAULT_NPOS_SD_MM = 0.5
#: χ² at 99.9 % for two and one degrees of freedom: a detection beyond is not believed.
_GATE_2 = 13.815510557964274
#: One-sided 95 % normal quantile (the lower end of κ's 90 % interval).
_Z_95 = 1.6448536269514722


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
    process_sd_mm : float
        Random walk of the tip per √mm inserted, mm (what the bend model misses: tissue that is
        not uniform).
    heading_sd_rad : float
        Sd of the needle's direction about the model's, per direction across it, rad: the
        positioner's tilt, its two stage ends' pose scatter over their spacing (the paper's
        1.0 and 0.65 mm over 105 mm: 0.011 rad). No image sees the part across the sagittal plane.
    curvature_range_per_mm : (float, float)
        The range κ is taken log-uniform over (the prior), 1/mm.
    gland_shift_range_mm, gland_length_range_mm : (float, float)
        The ranges of the gland's displacement A and its build-up length λ (the target filter's
        process noise), mm.
    target_sd_mm : float
        How well the images localise the target, per axis, mm.
    transverse_lead_mm : float
        The transverse plane is put this far short of the target (along z), mm.
    goal_mm : float
        The tip error the loop aims to stay within: a predicted final miss beyond it is re-inserted, mm.
    reinsert_depth_mm : float
        Decide on re-insertion while at least this depth is left, mm.
    informed_sd_mm : float
        Judge a re-insertion only once the tip's lateral sd is below this, mm.
    lost_after_mm : float
        A needle the sagittal plane has not seen by this depth in tissue runs out of the plane
        (beyond the beam's elevation width): it is re-inserted, mm.
    needle_diameter_mm : float
        The needle's outer diameter (18 G: 1.27 mm): the sd of the transverse crossing's depth
        gains its radius (the two detectors may refer the depth to the section's wall or axis), mm.
    encoder_sd_mm : float
        Smallest sd of the tip along the needle at the start of an insertion, mm (the insertion
        encoder's zero and the needle's length; the steps then add exact increments).
    max_passes : int
        Insertions allowed (the first and the re-insertions).
    detection_floor_mm : float
        Added in quadrature to the detectors' sd per axis: what their covariance leaves out (the
        elevation's blur of a needle slightly off the plane, the probe model's error), mm.
    direction_after_mm : float
        Shortest detected shaft whose direction is taken as a measurement of the heading, mm.
    sagittal, transverse : ImagePlane
    """

    step_mm: float = 5.0
    process_sd_mm: float = 0.02
    heading_sd_rad: float = 0.011
    curvature_range_per_mm: tuple[float, float] = CURVATURE_RANGE_PER_MM
    gland_shift_range_mm: tuple[float, float] = GLAND_SHIFT_RANGE_MM
    gland_length_range_mm: tuple[float, float] = GLAND_LENGTH_RANGE_MM
    target_sd_mm: float = 0.3
    transverse_lead_mm: float = 12.0
    goal_mm: float = 1.5
    reinsert_depth_mm: float = 10.0
    informed_sd_mm: float = 0.6
    encoder_sd_mm: float = 0.2
    lost_after_mm: float = 20.0
    needle_diameter_mm: float = 1.27
    max_passes: int = 3
    detection_floor_mm: float = 0.15
    direction_after_mm: float = 15.0
    sagittal: ImagePlane = SAGITTAL
    transverse: ImagePlane = TRANSVERSE

    def __post_init__(self) -> None:
        positive = ("step_mm", "process_sd_mm", "heading_sd_rad", "target_sd_mm", "goal_mm", "informed_sd_mm",
                    "detection_floor_mm", "encoder_sd_mm", "lost_after_mm", "needle_diameter_mm")
        bad = [f"{n} = {getattr(self, n)}" for n in positive
               if not (math.isfinite(getattr(self, n)) and getattr(self, n) > 0)]
        if bad or self.max_passes < 1:
            raise ConfigError(f"closed loop: {', '.join(bad) or 'every setting'} must be finite and > 0, "
                              f"passes {self.max_passes} >= 1")
        curvature_prior(self.curvature_range_per_mm)  # raises on a range that is not 0 < lo < hi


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
        Whether this step's sagittal tip, or a transverse crossing, updated the filter.
    detected_mm : ndarray, shape (3,) or None
        The sagittal detection mapped to the base frame.
    target_mm : ndarray, shape (3,)
        The target as the target filter has it.
    frame : ndarray or None
        The sagittal frame (kept when asked).
    detection : object
        The :class:`~trusbot.imaging.detect.NeedleDetection` of that frame.
    curvature_per_mm, curvature_sd_per_mm : float
        The filter's κ and its sd, 1/mm.
    missed : tuple of str
        Why a detection expected at this step was not taken (not found, or beyond the gate).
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
    curvature_per_mm: float = math.nan
    curvature_sd_per_mm: float = math.nan
    missed: tuple[str, ...] = ()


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
        Tip − target at the end as the filters have them.
    measured_covariance_mm2 : ndarray, shape (3, 3)
        Its covariance (the tip's and the target's).
    radius_95_mm : float
        The tip filter's 95 % radius at the end (largest semi-axis of its ellipsoid), mm.
    tip_covariance_mm2 : ndarray, shape (3, 3)
        The tip filter's covariance at the end.
    curvature_per_mm, curvature_sd_per_mm : float
        What the filter learnt of κ, 1/mm.
    sagittal_missed, transverse_missed, rejected : int
        Frames in which the detector found no needle where one was expected (sagittal: the tip
        at least :data:`~trusbot.imaging.detect.MIN_LENGTH_MM` in tissue; transverse: past its
        plane), and detections beyond the gate: none of them updated the filter.
    misses : list of str
        Each of those, said (pass, insertion, why).
    reinsertions : list of str
        Why each re-insertion was made.
    plans : list of Plan
    """

    steps: list[LoopStep] = field(default_factory=list)
    moves: list[tuple[str, np.ndarray]] = field(default_factory=list)
    passes: int = 0
    measured_error_mm: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    measured_covariance_mm2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    radius_95_mm: float = math.nan
    tip_covariance_mm2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    curvature_per_mm: float = math.nan
    curvature_sd_per_mm: float = math.nan
    sagittal_missed: int = 0
    transverse_missed: int = 0
    rejected: int = 0
    misses: list[str] = field(default_factory=list)
    reinsertions: list[str] = field(default_factory=list)
    plans: list[Plan] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready summary: passes, moves, the measured error, the 95 % radius, κ, the misses."""
        return {"passes": self.passes, "moves": len(self.moves), "steps": len(self.steps),
                "measured_error_mm": float(np.linalg.norm(self.measured_error_mm)),
                "radius_95_mm": self.radius_95_mm, "curvature_per_mm": self.curvature_per_mm,
                "curvature_sd_per_mm": self.curvature_sd_per_mm,
                "steps_seen_sagittal": sum(s.sagittal_seen for s in self.steps),
                "steps_seen_transverse": sum(s.transverse_seen for s in self.steps),
                "sagittal_missed": self.sagittal_missed, "transverse_missed": self.transverse_missed,
                "rejected": self.rejected, "misses": list(self.misses), "reinsertions": list(self.reinsertions)}


def _covariance(C, what: str) -> np.ndarray:
    C = np.asarray(C, float)
    if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T, atol=1e-9) \
            or np.linalg.eigvalsh(0.5 * (C + C.T)).min() < -1e-9:
        raise ConfigError(f"{what} must be a finite symmetric positive semi-definite 3x3 matrix, got {C.tolist()}")
    return 0.5 * (C + C.T)


def _psd(C: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    return (V * np.maximum(w, 0.0)) @ V.T


def _lateral(h: np.ndarray) -> np.ndarray:
    """Rows (2, 3): two unit vectors across the heading ``h``."""
    a, b = needle_frame(h / np.linalg.norm(h))
    return np.vstack([a, b])


def closed_loop_insertion(driver: RobotDriver, scanner: Frames, target_mm: np.ndarray, calibration: Calibration,
                          prior_covariance_mm2: np.ndarray, *, redrawn_covariance_mm2: np.ndarray | None = None,
                          options: ClosedLoopOptions = ClosedLoopOptions(), resolution: np.ndarray | None = None,
                          keep_frames: bool = False,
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
        The plan's tip-error budget (the filter's prior at the target), mm².
    redrawn_covariance_mm2 : array_like, shape (3, 3), optional
        The part of it that each positioner move draws anew (the budget's pose scatter), mm²;
        default none (all of it persists: a re-insertion corrects the whole offset seen).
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

    Raises
    ------
    ConfigError
        A covariance that is not a symmetric positive semi-definite 3 × 3 matrix.
    UnreachableError, JointLimitError, InterlockError, HardwareFault
        From planning a (re-)insertion, ``check_move`` or the driver: nothing further moves.
    """
    geometry = driver.geometry
    probe = geometry.probe
    result = ClosedLoopResult()
    P0 = _covariance(prior_covariance_mm2, "the prior covariance")
    Pr = np.zeros((3, 3)) if redrawn_covariance_mm2 is None else _covariance(redrawn_covariance_mm2,
                                                                            "the redrawn covariance")
    bias = TipFilter(np.zeros(3), _psd(P0 - Pr))  # the persistent offset of the needle's line at the target
    k_lo, k_hi = options.curvature_range_per_mm
    kappa, kappa_sd = curvature_prior(options.curvature_range_per_mm)
    target_seen = np.asarray(target_mm, float).reshape(3)
    aim = target_seen.copy()
    surface_z = geometry.insertion_plane_z_mm
    kf = tf = None

    def move(name: str, q: np.ndarray) -> None:
        check_move(driver.read_joints(), q, geometry, resolution)
        result.moves.append((name, np.asarray(q, float).copy()))
        driver.move_joints(q)

    for pass_index in range(options.max_passes):
        result.passes = pass_index + 1
        p = plan(aim, geometry=geometry, calibration=calibration, current=driver.read_joints())
        result.plans.append(p)
        # the probe: the sagittal plane on the needle where it is expected (through the target: the plan aims
        # the model's line off it by the persistent offset), the transverse short of the target
        start = p.joints.copy()
        start[:2] = probe_joints_for_target(tf.x if tf is not None else target_seen, probe, errors=calibration.probe)
        start[1] = float(np.clip(start[1] - options.transverse_lead_mm, *probe.translation_limits_mm))
        start = retracted(start)
        _recorded(execute_insertion, driver, start, result, geometry, resolution)
        pose = robot_fk(driver.read_joints(), geometry, calibration)  # the needle out: its tip at the guide
        d = pose.needle_axis / np.linalg.norm(pose.needle_axis)
        m1, m2 = needle_frame(d)
        used = bias.x.copy()  # this pass's aim is shifted by −used
        P_tip = Pr + bias.P
        P_tip = P_tip + np.outer(d, d) * max(options.encoder_sd_mm ** 2 - float(d @ P_tip @ d), 0.0)
        kf = needle_state(pose.needle_tip_mm + used, P_tip, d, options.heading_sd_rad, kappa, kappa_sd)
        tf = TipFilter(scanner.observe_target(), np.eye(3) * options.target_sd_mm ** 2)
        phi = float(driver.read_joints()[6])
        pieces_done: list[tuple[np.ndarray, float]] = []  # (bevel, length) of this pass, for the steering's share
        crossed = seen = False
        reinsert = ""
        while True:
            tip, h = kf.x[:3], kf.x[3:6] / np.linalg.norm(kf.x[3:6])
            rel = tf.x - tip
            left = float(rel @ h)
            lateral = rel - left * h
            k_hat = float(np.clip(kf.x[6], k_lo, k_hi))
            if left <= 1e-3:
                miss = tip - tf.x
                if pass_index + 1 < options.max_passes and np.linalg.norm(miss) > options.goal_mm \
                        and _informed(kf, h, options):
                    reinsert = (f"arrived {np.linalg.norm(miss):.2f} mm from the target (goal "
                                f"{options.goal_mm:g} mm)")
                break
            in_tissue = (surface_z - float(tip[2])) / max(-float(h[2]), 1e-6)
            if pass_index + 1 < options.max_passes and not seen and in_tissue >= options.lost_after_mm \
                    and (crossed or left < options.reinsert_depth_mm):
                reinsert = (f"the sagittal plane has not seen the needle in {in_tissue:.0f} mm of tissue: it runs "
                            "out of the plane" + (" (the transverse plane has seen where)" if crossed else ""))
                break
            if pass_index + 1 < options.max_passes and left >= options.reinsert_depth_mm and _informed(kf, h, options):
                k_low = max(float(kf.x[6]) - _Z_95 * math.sqrt(max(kf.P[6, 6], 0.0)), k_lo)
                miss, bound = _predicted_miss(kf, tf, h, left, lateral, k_low)
                if miss > options.goal_mm:
                    reinsert = (f"predicted final miss {miss:.2f} mm (95 % bound {bound:.2f} mm) beyond the goal "
                                f"{options.goal_mm:g} mm with {left:.1f} mm left")
                    break
            ds = min(options.step_mm, left)
            c_needed = 2.0 * float(np.linalg.norm(lateral)) / max(left * left, 1e-9)
            if np.linalg.norm(lateral) > 1e-6:
                toward = float(math.atan2(lateral @ m2, lateral @ m1))
                frac = 0.5 * (1.0 + min(c_needed / k_hat, 1.0))
            else:
                toward, frac = phi, 0.5
            for angle, length in ((toward, frac * ds), (toward + math.pi, (1.0 - frac) * ds)):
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
                # the tip's advance as the model has it (the needle driver's scale), from the encoders
                ahead = robot_fk(np.stack([now, driver.read_joints()]), geometry, calibration).needle_tip_mm
                advance = float((ahead[1] - ahead[0]) @ d)
                bevel = math.cos(angle) * m1 + math.sin(angle) * m2
                _predict(kf, tf, bevel, advance, surface_z, d, options)
                pieces_done.append((bevel, advance))
                phi = angle
            step = _observe(driver, scanner, kf, tf, calibration, options, pass_index, keep_frames, crossed,
                            surface_z, result)
            crossed = crossed or step.transverse_seen
            seen = seen or step.sagittal_seen
            result.steps.append(step)
            if on_step is not None:
                on_step(step)
        kappa, kappa_sd = float(kf.x[6]), math.sqrt(max(kf.P[6, 6], 0.0))
        if not reinsert:
            break
        if not (seen or crossed):  # nothing learnt of the line's offset: a new draw
            result.reinsertions.append(f"pass {pass_index + 1}: {reinsert}")
            log.info("closed loop: re-insertion after pass %d: %s", pass_index + 1, reinsert)
            continue
        # the straight entry line's offset at the target: the estimated miss less the steering's deflection
        tip, h = kf.x[:3], kf.x[3:6] / np.linalg.norm(kf.x[3:6])
        left = max(float((tf.x - tip) @ h), 0.0)
        L = _lateral(h)
        offset = tip + left * h - tf.x - _steered(pieces_done, left, k_hat)
        F = bend_transition(left, np.zeros(3))
        P_end = (F @ kf.P @ F.T)[:3, :3]
        bias.update(L, L @ (offset + used), L @ (Pr + P_end + tf.P) @ L.T)
        result.reinsertions.append(f"pass {pass_index + 1}: {reinsert}; the line's offset "
                                   f"{np.linalg.norm(L @ offset):.2f} mm, the persistent part estimated "
                                   f"{np.linalg.norm(L @ bias.x):.2f} mm")
        log.info("closed loop: re-insertion after pass %d: %s", pass_index + 1, reinsert)
        aim = tf.x - (bias.x - (bias.x @ d) * d)
    assert kf is not None and tf is not None
    result.measured_error_mm = kf.x[:3] - tf.x
    result.measured_covariance_mm2 = kf.P[:3, :3] + tf.P
    result.tip_covariance_mm2 = kf.P[:3, :3].copy()
    result.radius_95_mm = kf.radius_95_mm
    result.curvature_per_mm, result.curvature_sd_per_mm = kappa, kappa_sd
    return result


def _informed(kf: TipFilter, h: np.ndarray, options: ClosedLoopOptions) -> bool:
    """Whether the tip is known across the needle to ``informed_sd_mm`` (both directions)."""
    L = _lateral(h)
    return bool(np.linalg.eigvalsh(L @ kf.P[:3, :3] @ L.T).max() <= options.informed_sd_mm ** 2)


def _predicted_miss(kf: TipFilter, tf: TipFilter, h: np.ndarray, left: float, lateral: np.ndarray,
                    k_low: float) -> tuple[float, float]:
    """The final lateral miss steering at ``k_low`` cannot remove, and its 95 % bound (plus the spread), mm."""
    miss = max(float(np.linalg.norm(lateral)) - 0.5 * k_low * left * left, 0.0)
    F = bend_transition(left, np.zeros(3))
    L = _lateral(h)
    C = L @ ((F @ kf.P @ F.T)[:3, :3] + tf.P) @ L.T
    return miss, miss + math.sqrt(CHI2_95_2 * max(np.linalg.eigvalsh(C).max(), 0.0))


def _steered(pieces: list[tuple[np.ndarray, float]], left: float, kappa: float) -> np.ndarray:
    """Where the steering of ``pieces`` moved the end of the path, ``left`` mm beyond the last, mm (3,).

    A piece of length ℓ bending towards b turns the needle by κℓ: at its end the tip is off by
    b κ ℓ²/2, and the turned heading carries on over the R mm that follow, b κ ℓ R.
    """
    out = np.zeros(3)
    rest = left
    for b, length in reversed(pieces):
        out += b * kappa * length * (0.5 * length + rest)
        rest += length
    return out


def _predict(kf: TipFilter, tf: TipFilter, bevel: np.ndarray, length: float, surface_z: float, entry: np.ndarray,
             options: ClosedLoopOptions) -> None:
    """Both filters over an insertion of ``length`` mm with the bevel towards ``bevel``."""
    h = kf.x[3:6] / np.linalg.norm(kf.x[3:6])
    b = bevel - (bevel @ h) * h
    b /= np.linalg.norm(b)
    in_tissue = (surface_z - float(kf.x[2])) / max(-float(h[2]), 1e-6)  # before the step; < 0: not yet in
    Q = np.zeros((7, 7))
    Q[:3, :3] = options.process_sd_mm ** 2 * length * np.eye(3)
    kf.propagate(bend_transition(length, b), Q)
    kf.x[3:6] /= np.linalg.norm(kf.x[3:6])
    # the gland moves along the entry direction as the needle goes deeper (the tissue model's ranges)
    mean, var = gland_increment(in_tissue, length, options.gland_shift_range_mm, options.gland_length_range_mm)
    tf.propagate(np.eye(3), var * np.outer(entry, entry), mean * entry)


def encoder_update(kf: TipFilter, model_tip_mm: np.ndarray, direction: np.ndarray, variance_mm2: float) -> None:
    """Update ``kf`` on the insertion encoder: the tip's position along ``direction`` is the model's.

    A 1-D measurement (direction · tip = direction · model tip, variance ``variance_mm2``): it
    constrains the filter along the needle, where images are least sure, and leaves it free across.
    """
    d = np.zeros(len(kf.x))
    d[:3] = np.asarray(direction, float)
    kf.update(d[None, :], np.array([d[:3] @ np.asarray(model_tip_mm, float)]), np.array([[variance_mm2]]))


def _recorded(execute, driver, joints, result: ClosedLoopResult, geometry, resolution) -> None:
    """Run :func:`execute_insertion`, checking and recording each of its moves."""
    def on(name: str, q: np.ndarray) -> None:
        check_move(driver.read_joints(), q, geometry, resolution)
        result.moves.append((name, np.asarray(q, float).copy()))

    execute(driver, joints, on_step=on)


def _wrap(angle: float, limits: tuple[float, float]) -> float:
    lo, hi = limits
    a = (angle - lo) % (2.0 * math.pi) + lo
    return float(min(max(a, lo), hi))


def _say(result: ClosedLoopResult, missed: list[str], pass_index: int, q: np.ndarray, what: str) -> None:
    text = f"pass {pass_index + 1}, insertion {q[7]:.1f} mm: {what}"
    missed.append(what)
    result.misses.append(text)
    log.warning("closed loop: %s", text)


def _gated_update(kf: TipFilter, H: np.ndarray, z: np.ndarray, R: np.ndarray, result: ClosedLoopResult,
                  missed: list[str], pass_index: int, q: np.ndarray, what: str) -> bool:
    """Update ``kf`` on a detection within the 99.9 % gate of its prediction; say and count one beyond it."""
    m2 = kf.innovation_m2(H, z, R)
    if m2 <= _GATE_2:
        kf.update(H, z, R)
        return True
    result.rejected += 1
    _say(result, missed, pass_index, q, f"{what} lies {math.sqrt(m2):.1f} sd from the prediction (beyond the "
                                        "99.9 % gate): not used")
    return False


def _observe(driver, scanner: Frames, kf: TipFilter, tf: TipFilter, calibration: Calibration,
             options: ClosedLoopOptions, pass_index: int, keep_frames: bool, crossed: bool, surface_z: float,
             result: ClosedLoopResult) -> LoopStep:
    q = driver.read_joints()
    probe = driver.geometry.probe
    sag, trans = scanner.frames()
    missed: list[str] = []
    h = kf.x[3:6] / np.linalg.norm(kf.x[3:6])
    in_tissue = (surface_z - float(kf.x[2])) / max(-float(h[2]), 1e-6)
    det = detect_needle(sag, options.sagittal.pixel_mm, "right")
    detected = None
    sag_seen = trans_seen = False
    floor = np.eye(2) * options.detection_floor_mm ** 2
    if det.found and det.tip_mm is not None and det.covariance_mm2 is not None:
        T = base_from_image(options.sagittal, q[0], q[1], probe, calibration.probe)
        Himg = T[:3, :2].T  # in-plane axes (x, y) of the image in the base frame, rows (2, 3)
        # the image coordinates of a base point p are Himg (p − o): the measurement of Himg p is tip + Himg o
        z = det.tip_mm + Himg @ T[:3, 3]
        detected = image_to_base(det.tip_mm, options.sagittal, q[0], q[1], probe, calibration.probe)
        H = np.zeros((2, 7))
        H[:, :3] = Himg
        R = np.asarray(det.covariance_mm2, float) + floor
        sag_seen = _gated_update(kf, H, z, R, result, missed, pass_index, q, "the sagittal tip")
        if sag_seen and det.direction is not None and det.length_mm >= options.direction_after_mm:
            # the shaft's direction at the tip: the in-plane part of the heading
            Hd = np.zeros((2, 7))
            Hd[:, 3:6] = Himg
            sd = 2.0 * math.sqrt(float(np.linalg.eigvalsh(R).max())) / det.length_mm + 0.002
            zd, Rd = np.asarray(det.direction, float), np.eye(2) * sd * sd
            if kf.innovation_m2(Hd, zd, Rd) <= _GATE_2:
                kf.update(Hd, zd, Rd)
    elif in_tissue >= MIN_LENGTH_MM:
        result.sagittal_missed += 1
        _say(result, missed, pass_index, q, f"no needle found in the sagittal frame ({det.reason})")
    T = base_from_image(options.transverse, q[0], q[1], probe, calibration.probe)
    z_plane = float(T[2, 3])
    past = (z_plane - float(kf.x[2])) / max(-float(h[2]), 1e-6)  # arc length from the plane's crossing to the tip
    if not crossed and past > 1.0:
        cross = detect_cross_section(trans, options.transverse.pixel_mm)
        if cross.found and cross.centre_mm is not None and cross.covariance_mm2 is not None:
            # the crossing c is the shaft point the tip passed `past` mm ago: E c = E (p − past·h) for the image's
            # axes E (2, 3), with the bend over that length (≤ κ_max past²/2, uniform) as noise, and the depth
            # as sure as the reference of the section the detectors take (its near wall or its axis) allows
            E = T[:3, :2].T
            c = image_to_base(cross.centre_mm, options.transverse, q[0], q[1], probe, calibration.probe)
            H = np.zeros((2, 7))
            H[:, :3], H[:, 3:6] = E, -past * E
            bend = 0.5 * options.curvature_range_per_mm[1] * past * past
            R = (np.asarray(cross.covariance_mm2, float) + floor + np.eye(2) * bend * bend / 3.0
                 + np.diag([0.0, (0.5 * options.needle_diameter_mm) ** 2]))
            trans_seen = _gated_update(kf, H, E @ c, R, result, missed, pass_index, q, "the transverse crossing")
        else:
            result.transverse_missed += 1
            _say(result, missed, pass_index, q, "no needle found in the transverse frame, the tip past its plane")
    tf.update(np.eye(3), scanner.observe_target(), np.eye(3) * options.target_sd_mm ** 2)
    return LoopStep(pass_index, q, kf.x[:3].copy(), kf.P[:3, :3].copy(), sag_seen, trans_seen, detected,
                    tf.x.copy(), sag if keep_frames else None, det, float(kf.x[6]),
                    math.sqrt(max(kf.P[6, 6], 0.0)), tuple(missed))
