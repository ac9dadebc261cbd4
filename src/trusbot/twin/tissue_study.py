"""Open and closed loop in tissue on the twin: the scanner that images the needle, and one trial.

:class:`TissueScanner` is the twin's biplane probe: frames of the needle's true path
(:class:`~trusbot.twin.tissue.NeedleInTissue`) through both planes at the probe's true pose,
and the target (a lesion in the gland, moving with it) seen with a Gaussian localisation
error. :func:`tissue_trial` runs one target both ways on the same robot and tissue.

The robot here plans with its true parameter errors (``paper`` scenario: its unmodeled sag,
backlash and repeatability remain), so what is studied is the tissue's share and what the
images recover; the positioner's calibration residual is the coverage study's subject. The
loop's prior is :func:`study_budget`: that repeatability, drawn anew at each positioner move
(:func:`redrawn_covariance`), and the sag and backlash, which persist.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..closed_loop import ClosedLoopOptions, ClosedLoopResult, LoopStep, closed_loop_insertion
from ..imaging.bmode import BModeParameters
from ..imaging.planes import ImagePlane
from ..imaging.render import render_frame
from ..insertion import execute_insertion
from ..planning import plan
from ..randomness import RNGLike, as_generator, seed_from
from ..planning import Plan
from ..uncertainty import ErrorSources, Source, TipErrorBudget, tip_error_budget
from .robot import VirtualRobot
from .tissue import NeedleInTissue, TissueModel

__all__ = ["TissueScanner", "tissue_trial", "STUDY_OPTIONS", "draw_target", "study_budget", "redrawn_covariance"]

#: The loop's planes for the study: 512 × 512 pixels of 0.2 mm (a 102-mm sagittal field).
STUDY_OPTIONS = ClosedLoopOptions(transverse_lead_mm=25.0, sagittal=ImagePlane("sagittal", pixel_mm=0.2),
                                  transverse=ImagePlane("transverse", pixel_mm=0.2, lateral0_mm=-51.2))


@dataclass
class TissueScanner:
    """The twin's TRUS scanner of a needle in tissue (the :class:`~trusbot.closed_loop.Frames` protocol)."""

    needle: NeedleInTissue
    options: ClosedLoopOptions = STUDY_OPTIONS
    params: BModeParameters = BModeParameters()
    target_sd_mm: float = 0.3
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        robot = self.needle.robot
        q = robot.read_joints()
        errors = robot.true_calibration.probe
        shaft = self.needle.shaft_points()
        target = self.needle.true_target()
        probe = robot.geometry.probe
        return tuple(render_frame(plane, q[0], q[1], shaft_mm=shaft, target_mm=target, probe=probe,
                                  errors=errors, params=self.params, rng=self.rng)
                     for plane in (self.options.sagittal, self.options.transverse))  # type: ignore[return-value]

    def observe_target(self) -> np.ndarray:
        return self.needle.true_target() + self.rng.normal(0.0, self.target_sd_mm, 3)


def draw_target(rng: RNGLike) -> np.ndarray:
    """A target in the gland below the insertion circle, mm (3,): within 12 mm of the axis, z −205 to −180."""
    g = as_generator(rng)
    r, a = 12.0 * np.sqrt(g.uniform()), g.uniform(0, 2 * np.pi)
    return np.array([r * np.cos(a), r * np.sin(a), g.uniform(-205.0, -180.0)])


def study_budget(robot: VirtualRobot, p: Plan) -> TipErrorBudget:
    """The tip-error budget of a plan on the study's robot, the closed loop's prior.

    The robot plans with its exact parameters, so none of their uncertainty enters; what its
    scenario leaves is what the paper's Tables 2–3 report of the real robot: each stage end's
    pose repeatability (the budget's pose scatter, drawn anew at every positioner move) and its
    load sag and backlash (a model error that persists from one insertion to the next, taken at
    the sag's full size).
    """
    sc = robot.scenario
    sources = ErrorSources({}, {"top": sc.top.repeatability_mm, "bottom": sc.bottom.repeatability_mm},
                           joint_resolution=robot.drive.resolution(),
                           model_sigma_mm={"top": sc.top.sag_mm, "bottom": sc.bottom.sag_mm})
    return tip_error_budget(p.joints, sources, geometry=robot.geometry, calibration=robot.truth,
                            target_mm=p.target_mm)


def redrawn_covariance(budget: TipErrorBudget) -> np.ndarray:
    """The part of a budget that each positioner move draws anew: its pose scatter and encoders, mm² (3, 3)."""
    return sum((np.asarray(budget.contributions[k], float) for k in (Source.POSE_SCATTER, Source.ENCODERS)
                if k in budget.contributions), np.zeros((3, 3)))


def tissue_trial(rng: RNGLike = 0, *, tissue: TissueModel | None = None, closed: bool = True,
                 keep_frames: bool = False, options: ClosedLoopOptions = STUDY_OPTIONS,
                 on_step: Callable[[LoopStep, NeedleInTissue], None] | None = None) -> dict:
    """One target, open loop or closed loop, on a ``paper`` twin with a drawn tissue.

    Returns
    -------
    dict
        ``error_mm`` (true tip − true target, norm), ``error_vec_mm`` (3,), ``tissue``,
        ``result`` (the :class:`~trusbot.closed_loop.ClosedLoopResult` or None), ``robot``.
    """
    seed = seed_from(rng)
    g = np.random.default_rng([seed, 2424])
    tissue = TissueModel.draw(seed) if tissue is None else tissue
    robot = VirtualRobot(scenario="paper", rng=seed)
    robot.home()
    cal = robot.truth
    target = draw_target(g)
    needle = NeedleInTissue(robot, tissue, target)
    result: ClosedLoopResult | None = None
    if closed:
        scanner = TissueScanner(needle, options, rng=np.random.default_rng([seed, 2425]))
        p = plan(target, geometry=robot.geometry, calibration=cal, current=robot.read_joints())
        budget = study_budget(robot, p)
        result = closed_loop_insertion(needle, scanner, target, cal, budget.covariance_mm2,
                                       redrawn_covariance_mm2=redrawn_covariance(budget), options=options,
                                       resolution=robot.drive.resolution(), keep_frames=keep_frames,
                                       on_step=None if on_step is None else (lambda step: on_step(step, needle)))
    else:
        p = plan(target, geometry=robot.geometry, calibration=cal, current=robot.read_joints())
        execute_insertion(needle, p.joints)
    err = needle.true_tip() - needle.true_target()
    return {"error_mm": float(np.linalg.norm(err)), "error_vec_mm": err, "tissue": tissue, "result": result,
            "robot": robot, "needle": needle}
