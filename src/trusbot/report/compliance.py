"""The demo's load study: kinematic against compliance model, on ``paper`` and ``paper-load`` twins.

For each scenario a fresh twin (its own seed, so the demo's other numbers are those of a demo
without this study) runs both stages' 288-pose protocol, the assembly's 141 pairs and the 100
verification poses; the two-step calibration then runs by MAP three ways — ``kinematic`` (the
paper's model), ``compliance`` (the load's compliance too, :mod:`trusbot.calibration.compliance`)
and ``auto`` (the model grouped cross-validation picks) — and every calibration is verified at
z = −140 and −200 mm. :func:`deflection_figure` draws, per stage of the load scenario, the
displacement the rigid part of the compliance fit leaves in the measurements (measured) beside
the model's deflection (modelled).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..calibration import calibrate_assembly, calibrate_stage, verify, with_result
from ..kinematics.compliance import compliance_of, stage_deflection, without_compliance
from ..kinematics.stage_fk import stage_fk
from ..params import Calibration, RobotGeometry, StageGeometry
from ..protocols import StageProtocol, assembly_protocol, single_stage_protocol, verification_protocol
from ..randomness import RNGLike, seed_from
from ..twin import VirtualRobot, run_assembly_protocol, run_stage_protocol

__all__ = ["run_compliance_study", "deflection_figure", "STUDY_SCENARIOS", "STUDY_MODELS"]

STUDY_SCENARIOS = ("paper", "paper-load")
STUDY_MODELS = ("kinematic", "compliance", "auto")
_STAGES = ("top", "bottom")


def _stage_row(r) -> dict:
    row = {"model": r.model, "initial_error_mm": r.initial_error_mm, "average_error_mm": r.average_error_mm,
           "lack_of_fit": None if r.lack_of_fit is None else r.lack_of_fit.to_dict(),
           "compliance": None if r.compliance is None else {**r.compliance.as_dict(),
                                                             "load_direction_deg": r.compliance.load_direction_deg},
           "reason": r.model_reason}
    if r.cross_validation is not None:
        row["cross_validation"] = r.cross_validation.to_dict()
    return row


def _field(data, result, geometry) -> dict:
    """Per commanded pose (replicates averaged): position, measured and modelled displacement, mm."""
    from ..calibration.compliance import replicate_groups
    g = replicate_groups(data.joints, data.extra)
    rigid = stage_fk(data.joints, geometry, result.parameters)
    measured = data.xy_mm - rigid
    modelled = stage_deflection(data.joints, geometry, result.parameters, result.compliance)
    m = int(g.max()) + 1
    counts = np.bincount(g, minlength=m)[:, None]

    def mean(a):
        out = np.zeros((m, 2))
        np.add.at(out, g, a)
        return out / counts
    return {"position_mm": mean(rigid).tolist(), "measured_mm": mean(measured).tolist(),
            "modelled_mm": mean(modelled).tolist()}


#: Radius bins of Fig. 19 (distance from the hinged circle's centre), mm.
RADIUS_BINS_MM = (0.0, 10.0, 20.0, 30.0, 40.0)


def _by_radius(data, result, geometry) -> dict:
    """The kinematic fit's mean point error per radius bin (Fig. 19's x axis), mm."""
    err = np.linalg.norm(stage_fk(data.joints, geometry, result.parameters) - data.xy_mm, axis=-1)
    radius = np.linalg.norm(stage_fk(data.joints, geometry), axis=-1)
    bins = list(zip(RADIUS_BINS_MM[:-1], RADIUS_BINS_MM[1:]))
    means = [float(err[(radius >= a) & (radius < b)].mean()) if np.any((radius >= a) & (radius < b)) else None
             for a, b in bins]
    return {"bins_mm": [list(b) for b in bins], "mean_error_mm": means}


def run_compliance_study(geometry: RobotGeometry = RobotGeometry(), *, rng: RNGLike = 0,
                         stage_protocol: Callable[[StageGeometry], StageProtocol] | None = None) -> dict:
    """Both scenarios × the three models: stage fits, assembly fits, verification (module docstring).

    ``rng`` (a seed or a Generator, :mod:`trusbot.randomness`) seeds the twins (seed s + 4001 and
    s + 4002 of ``s = seed_from(rng)``). ``stage_protocol(stage geometry)`` gives each stage's
    protocol (default: the paper's 288 poses; the demo passes the one it ran, fitted to the
    geometry's reach).

    Returns
    -------
    dict
        ``{scenario: {"stages": {model: {stage: row}}, "assembly": {model: row},
        "verification": {model: {"z_mm", "modified_error_mm", "original_error_mm"}},
        "repeatability_mm": {stage: σ}, "by_radius": {stage: the kinematic fit's error per radius
        bin}}``, and for the load scenario ``"field"`` (per stage the
        displacement field of :func:`deflection_figure`).
    """
    out: dict = {}
    seed = seed_from(rng)
    for k, scenario in enumerate(STUDY_SCENARIOS):
        robot = VirtualRobot(geometry, scenario=scenario, rng=seed + 4001 + k)
        robot.home()
        make = stage_protocol or (lambda g: single_stage_protocol(geometry=g))
        data = {s: run_stage_protocol(robot, s, make(geometry.stage(s))) for s in _STAGES}
        asm = run_assembly_protocol(robot, assembly_protocol())
        ver_data = run_assembly_protocol(robot, verification_protocol())
        rows: dict = {"stages": {}, "assembly": {}, "verification": {},
                      "repeatability_mm": {s: robot.scenario.stage(s).repeatability_mm for s in _STAGES}}
        fits: dict = {}
        for model in STUDY_MODELS:
            cal = Calibration()
            rows["stages"][model] = {}
            for s in _STAGES:
                r = calibrate_stage(data[s], "map", geometry=geometry.stage(s), model=model)
                fits[(model, s)] = r
                cal = with_result(cal, s, r)
                rows["stages"][model][s] = _stage_row(r)
            compliant = any(compliance_of(cal, s) is not None for s in _STAGES)
            ra = calibrate_assembly(asm, cal, "map", geometry=geometry,
                                    model=model if compliant else "kinematic")
            cal = with_result(cal if ra.model == "compliance" else without_compliance(cal), "assembly", ra)
            rows["assembly"][model] = _stage_row(ra)
            rows["verification"][model] = verify(ver_data, cal, geometry).to_dict()
        rows["by_radius"] = {s: _by_radius(data[s], fits[("kinematic", s)], geometry.stage(s)) for s in _STAGES}
        if scenario != "paper":
            rows["field"] = {s: _field(data[s], fits[("compliance", s)], geometry.stage(s)) for s in _STAGES}
        out[scenario] = rows
    return out


def deflection_figure(study: dict, path: str | Path, scenario: str = "paper-load") -> Path:
    """Per stage: measured displacement (what the rigid part of the fit leaves) beside the modelled one."""
    import matplotlib.pyplot as plt

    from .figures import save
    field = study[scenario]["field"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 10), layout="constrained")
    scale = max(float(np.max(np.linalg.norm(np.array(field[s][k]), axis=-1)))
                for s in _STAGES for k in ("measured_mm", "modelled_mm"))
    for row, s in enumerate(_STAGES):
        p = np.array(field[s]["position_mm"])
        for col, (key, title) in enumerate((("measured_mm", "measured"), ("modelled_mm", "modelled"))):
            ax = axes[row, col]
            d = np.array(field[s][key])
            size = np.linalg.norm(d, axis=-1)
            q = ax.quiver(p[:, 0], p[:, 1], d[:, 0], d[:, 1], size, cmap="viridis", clim=(0, scale),
                          angles="xy", scale_units="xy", scale=scale / 8.0)
            ax.plot(0, 0, "k+", ms=12)
            ax.set_aspect("equal")
            ax.set_title(f"{s} stage: {title}")
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
            fig.colorbar(q, ax=ax, label="displacement, mm")
    fig.suptitle(f"{scenario}: the load's deflection, each pose's replicates averaged\n(arrows "
                 f"× {8.0 / scale:.1f}; + the hinged circle's centre)")
    return save(fig, path)
