"""The paper's whole experiment on the digital twin, computed: :class:`DemoResult`.

Homing; the workspace requirements (§2); informative values (Table 1, Fig. 12);
single-stage data and calibration of both stages by InfoPSO, traditional PSO, LM
and MAP (Tables 2–3); the assembly protocol and its calibration (Table 4); the
final parameters (Table 5); verification at z = −140 and −200 mm (Figs. 18–19);
the probe manipulator and the needle driver; one planned insertion from a TRUS image
target, moved on the twin with the interlocks in force; the whole chain (registration,
tip-error budget); the load; the needle in tissue. Every number in the outputs is computed
here, and no file is written: :mod:`trusbot.report.demo` writes the report's files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import __version__, paper
from ..calibration import (METHODS, CalibrationOptions, InfoPSOOptions, InformativeValues, PSOOptions,
                           VerificationResult, calibrate_assembly, calibrate_stage, calibration_from_results,
                           informative_values, verify, with_result)
from ..calibration.serial import calibrate_needle, calibrate_probe
from ..errors import InterlockError
from ..insertion import execute_insertion, retract_needle
from ..io import AssemblyData, NeedleData, ProbeData, StageData
from ..kinematics import joints_to_mapping, robot_fk, sagittal_to_base
from ..params import Calibration, RobotGeometry, StageGeometry
from ..planning import Plan, plan_from_image
from ..progress import Progress
from ..protocols import (assembly_protocol, needle_protocol, probe_protocol, single_stage_protocol,
                         verification_protocol)
from ..randomness import RNGLike, seed_from
from ..safety import retracted
from ..twin import (VirtualRobot, run_assembly_protocol, run_needle_protocol, run_probe_protocol,
                    run_stage_protocol, true_marker_mm)
from ..twin.chain import run_chain
from ..twin.imaging import turn_probe
from ..uncertainty import ImageTarget
from ..viz import record_insertion
from ..viz.motion import Motion
from ..workspace import WorkspaceReport, analyse_workspace
from .compliance import run_compliance_study
from .tissue import TissueResult

__all__ = ["DEMO_STEPS", "DemoData", "DemoResult", "compute_demo", "WEAK_SD_MM"]

#: The demo's steps, in order (``progress`` reports each as it begins); the last, ``report``,
#: is :func:`trusbot.report.demo.write_demo`'s.
DEMO_STEPS = ("homing", "workspace", "informative values", "top stage", "bottom stage",
              "assembly", "verification", "probe and needle", "insertion", "registration and tip error",
              "load and compliance", "in tissue", "report")


def _quick_options() -> CalibrationOptions:
    return CalibrationOptions(pso=PSOOptions(n_particles=20, max_iter=120, patience=20),
                              infopso=InfoPSOOptions(max_sweeps=4))


@dataclass(frozen=True)
class DemoData:
    """The measurements the demo took on its twin (base frame, mm; joints in rad and mm)."""

    top_stage: StageData
    bottom_stage: StageData
    assembly: AssemblyData
    verification: AssemblyData
    probe: ProbeData
    needle: NeedleData

    def stage(self, name: str) -> StageData:
        """The single-stage data of ``name`` ("top" or "bottom")."""
        return {"top": self.top_stage, "bottom": self.bottom_stage}[name]


@dataclass(frozen=True)
class DemoResult:
    """What :func:`compute_demo` found: the sections of results.json and what the figures show.

    Each ``dict`` field is the results.json section of its name (JSON-ready numbers, mm and
    rad unless a key says otherwise); :meth:`to_dict` gives them in order.

    Attributes
    ----------
    meta : dict
        Version, seed, scenario, quick, the twin's tracker σ (mm) and stage repeatability (mm).
    homing, table1, tables_2_3, table4, table5, verification, serial, insertion, chain, compliance : dict
        The sections of those names.
    workspace : WorkspaceReport
        The workspace requirements (§2); its ``to_dict`` is the ``workspace`` section.
    informative : InformativeValues
        Table 1's informative values (Fig. 12).
    verifications : dict of str to VerificationResult
        The verification of each positioner calibration (``infopso``, ``map``).
    calibrations : dict of str to Calibration
        The final calibrations (``infopso``, ``map``): stages, assembly, probe and needle driver.
    data : DemoData
        The twin's measurements.
    geometry : RobotGeometry
        The designed robot the demo ran with.
    insertion_start : ndarray, shape (8,)
        The joints before the calibrated insertion (rad, mm).
    insertion_plan : Plan
        The calibrated insertion's plan.
    insertion_motion : Motion
        That insertion sampled on a fresh ideal twin (the animation's frames).
    tissue : TissueResult
        Open against closed loop in tissue; its ``summary`` is the ``tissue`` section.
    timing_s : dict of str to float
        Seconds per step (wall clock).
    """

    meta: dict
    homing: dict
    workspace: WorkspaceReport
    informative: InformativeValues
    table1: dict
    tables_2_3: dict
    table4: dict
    table5: dict
    verification: dict
    verifications: dict[str, VerificationResult]
    serial: dict
    insertion: dict
    insertion_start: np.ndarray
    insertion_plan: Plan
    insertion_motion: Motion
    chain: dict
    compliance: dict
    tissue: TissueResult
    calibrations: dict[str, Calibration]
    data: DemoData
    geometry: RobotGeometry
    timing_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The results.json sections, in the report's order (without its ``files``)."""
        return {"meta": self.meta, "homing": self.homing, "workspace": self.workspace.to_dict(),
                "table1": self.table1, "tables_2_3": self.tables_2_3, "table4": self.table4,
                "table5": self.table5, "verification": self.verification, "serial": self.serial,
                "insertion": self.insertion, "chain": self.chain, "compliance": self.compliance,
                "tissue": self.tissue.summary, "timing_s": self.timing_s}


def compute_demo(*, rng: RNGLike = 0, scenario: str = "paper", quick: bool = False,
                 geometry: RobotGeometry = RobotGeometry(), progress: Progress | None = None) -> DemoResult:
    """Run the paper's experiment on a twin; no file is written.

    Parameters
    ----------
    rng : int, numpy.random.Generator or None
        Seeds the twin and the stochastic solvers: the same seed gives the same numbers
        (a Generator gives one seed, recorded in ``meta``; :mod:`trusbot.randomness`).
    scenario : {"paper", "ideal"}
    quick : bool
        Smaller swarms and workspace grid (for tests); the protocols are unchanged.
    geometry : RobotGeometry
        The designed robot (the twin's nominal model).
    progress : callable, optional
        ``progress(done, total)`` as each of :data:`DEMO_STEPS` but the last begins
        (:mod:`trusbot.progress`); :func:`trusbot.report.demo.write_demo` reports the last.

    Returns
    -------
    DemoResult
    """
    seed = seed_from(rng)

    def say(name: str) -> None:
        if progress is not None:
            progress(DEMO_STEPS.index(name), len(DEMO_STEPS))
    options = _quick_options() if quick else CalibrationOptions()
    t_start = time.perf_counter()
    timing: dict[str, float] = {}
    meta: dict = {"trusbot_version": __version__, "seed": seed, "scenario": scenario, "quick": quick}

    def clock(name, t0):
        timing[name] = time.perf_counter() - t0

    # 1. homing ------------------------------------------------------------------------
    say("homing")
    t0 = time.perf_counter()
    robot = VirtualRobot(geometry, scenario=scenario, rng=seed)
    meta["tracker_sigma_mm"] = robot.tracker.sigma_mm
    meta["repeatability_mm"] = {s: robot.scenario.stage(s).repeatability_mm for s in ("top", "bottom")}
    robot.home()
    res = robot.drive.disc_rad_per_count
    found = robot.true_calibration
    homing = {
        "encoder_rad_per_count": res,
        "home_joints": robot.read_joints().tolist(),
        "home_error_counts": {
            f"{s}.{k}": (getattr(found.stage(s), k) - getattr(robot.truth.stage(s), k)) / res
            for s in ("top", "bottom") for k in ("dtheta1", "dtheta2")},
        "true_home_offsets_rad": {f"{s}.{k}": getattr(robot.truth.stage(s), k)
                                  for s in ("top", "bottom") for k in ("dtheta1", "dtheta2")},
    }
    clock("homing", t0)

    # 2. workspace ---------------------------------------------------------------------
    say("workspace")
    t0 = time.perf_counter()
    ws = analyse_workspace(geometry, grid_points=41 if quick else 101, azimuths=60 if quick else 180)
    clock("workspace", t0)

    # 3. informative values --------------------------------------------------------------
    say("informative values")
    t0 = time.perf_counter()
    low, high = geometry.top.delta_limits_rad
    limits_deg = (math.degrees(low), math.degrees(high))
    iv = informative_values(geometry.top, delta_range_deg=limits_deg)
    k_theta = iv.names.index("dtheta1")
    peak = np.unravel_index(np.argmax(np.abs(iv.components[..., k_theta])), iv.components.shape[:-1])
    table1 = {"ours": iv.maximum, "paper": paper.TABLE1, "groups": [list(g) for g in iv.groups],
              "tolerance_scaled_mm": iv.tolerance_scaled, "collinearity_index": iv.collinearity,
              "delta_range_deg": list(limits_deg),
              "dtheta_peak_delta_deg": math.degrees(iv.delta_rad[peak[1]]),
              "delta_singular_deg": math.degrees(geometry.top.delta_singular_rad)}
    clock("informative", t0)

    # 4. single stages -----------------------------------------------------------------------
    stage_results, stage_objs, stage_variants, stage_data, stage_delta_deg = {}, {}, {}, {}, {}
    for stage in ("top", "bottom"):
        say(f"{stage} stage")
        t0 = time.perf_counter()
        data = run_stage_protocol(robot, stage, _stage_protocol(geometry.stage(stage)))
        rows, objs = {}, {}
        for k, method in enumerate(METHODS):
            r = calibrate_stage(data, method, geometry=geometry.stage(stage), rng=seed + k,
                                options=options)
            objs[method] = r
            rows[method] = _stage_row(r)
        stage_results[stage] = rows
        stage_objs[stage] = objs
        stage_variants[stage] = _stage_variants(data, geometry.stage(stage), objs["infopso"], seed, options)
        stage_data[stage] = data
        delta = np.degrees(data.joints[:, 1] - data.joints[:, 0])
        stage_delta_deg[stage] = [float(delta.min()), float(delta.max())]
        clock(f"{stage} stage", t0)
    tables_2_3 = {
        stage: {"ours": stage_results[stage], "paper": paper.STAGE_TABLES[stage],
                "variants": stage_variants[stage], "protocol_delta_deg": stage_delta_deg[stage],
                "truth": robot.true_calibration.stage(stage).as_dict(), "n_poses": len(stage_data[stage])}
        for stage in ("top", "bottom")}

    # 5. assembly ---------------------------------------------------------------------------
    say("assembly")
    t0 = time.perf_counter()
    asm_data = run_assembly_protocol(robot, assembly_protocol())
    calibrations, asm_rows = {}, {}
    for method in ("infopso", "map"):
        stages = calibration_from_results(stage_objs["top"][method], stage_objs["bottom"][method])
        r = calibrate_assembly(asm_data, stages, method, geometry=geometry, rng=seed + 7, options=options)
        calibrations[method] = calibration_from_results(stage_objs["top"][method],
                                                        stage_objs["bottom"][method], r)
        asm_rows[method] = {**_assembly_row(r, geometry)}
    truth_asm = robot.truth.assembly.as_dict()
    prior_sd = options.tolerances.assembly_dict()
    asm_rows["map"]["weakly_identified"] = _weakly_identified(asm_rows["map"], truth_asm, prior_sd)
    paper_dz_b = paper.TABLE4["identified"]["z_b_mm"] - paper.TABLE4["designed"]["z_b_mm"]
    table4 = {"ours": asm_rows, "paper": paper.TABLE4,
              "truth": truth_asm, "n_pairs": len(asm_data),
              "designed_z_mm": {"z_t_mm": geometry.z_t_mm, "z_b_mm": geometry.z_b_mm},
              "alpha1": options.alpha1,
              "paper_dz_b_mm": paper_dz_b,
              "paper_initial_lower_bound_mm": math.sqrt(1.0 - options.alpha1) * abs(paper_dz_b)}
    clock("assembly", t0)
    table5 = {"ours": {m: c.table5(geometry) for m, c in calibrations.items()},
              "paper": paper.TABLE5, "truth": robot.truth.table5(geometry)}

    # 6. verification -------------------------------------------------------------------------
    say("verification")
    t0 = time.perf_counter()
    ver_data = run_assembly_protocol(robot, verification_protocol())
    ver = {m: verify(ver_data, c, geometry) for m, c in calibrations.items()}
    original, modified = paper.FIG18["original_error_mm"], paper.FIG18["modified_error_mm"]
    verification = {
        "ours": {m: v.to_dict() for m, v in ver.items()},
        "paper": {**paper.FIG18,
                  "reduction_computed": [(a - b) / a for a, b in zip(original, modified)],
                  "stated_reduction_as_computed_by_paper": (original[1] - modified[1]) / modified[1]},
        "groups": [[g.to_dict() for g in ver["infopso"].groups(p)] for p in range(len(ver["infopso"].z_mm))],
        "n_poses": len(ver_data)}
    clock("verification", t0)

    # 7. the serial parts: probe manipulator and needle driver, simulated and calibrated ---------
    # (after the positioner's experiments, so that their numbers are those of a demo without them)
    say("probe and needle")
    t0 = time.perf_counter()
    serial, calibrations, probe_data, needle_data = _serial(robot, calibrations, geometry, seed=seed,
                                                            options=options)
    clock("probe and needle", t0)

    # 8. one planned insertion ------------------------------------------------------------------
    say("insertion")
    t0 = time.perf_counter()
    planned: dict = {}
    insertion = _insertion(robot, calibrations["infopso"], geometry, planned)
    clock("insertion", t0)
    t0 = time.perf_counter()
    start, plan = planned["calibrated"]
    motion = _insertion_motion(start, plan, calibrations["infopso"], geometry, seed)
    clock("insertion motion", t0)

    # 9. the whole chain: registration from needle-tip fiducials, the tip-error budget ------------
    say("registration and tip error")
    t0 = time.perf_counter()
    chain = run_chain(robot, calibrations["map"], geometry, rng=seed)
    clock("registration and tip error", t0)

    # 10. the load: kinematic against compliance model on paper and paper-load twins (their own
    # twins and seeds, after everything else: the numbers above are those of a demo without it)
    say("load and compliance")
    t0 = time.perf_counter()
    compliance = run_compliance_study(geometry, rng=seed, stage_protocol=_stage_protocol)
    clock("load and compliance", t0)

    # 11. in tissue: open loop against the image-guided closed loop (trusbot.report.tissue) -----------
    say("in tissue")
    t0 = time.perf_counter()
    from .tissue import tissue_experiment
    tissue = tissue_experiment(rng=seed, n_targets=1 if quick else 3)
    clock("in tissue", t0)
    timing["total_computed"] = time.perf_counter() - t_start
    return DemoResult(
        meta=meta, homing=homing, workspace=ws, informative=iv, table1=table1, tables_2_3=tables_2_3,
        table4=table4, table5=table5, verification=verification, verifications=ver, serial=serial,
        insertion=insertion, insertion_start=start, insertion_plan=plan, insertion_motion=motion, chain=chain,
        compliance=compliance, tissue=tissue, calibrations=calibrations,
        data=DemoData(stage_data["top"], stage_data["bottom"], asm_data, ver_data, probe_data, needle_data),
        geometry=geometry, timing_s=timing)


def _stage_row(r) -> dict:
    row = {"parameters": r.parameters.as_dict(), "initial_error_mm": r.initial_error_mm,
           "average_error_mm": r.average_error_mm, "physical": r.physical,
           "max_length_error_mm": r.parameters.max_length_error_mm(), "nfev": r.nfev,
           "seconds": r.seconds, "warnings": r.warnings, "success": r.success, "message": r.message,
           "condition_number_scaled": r.observability.condition_number,
           "condition_number_unscaled": r.observability.condition_number_unscaled,
           "o1": r.observability.o1}
    if r.std is not None:
        row["std"] = r.std
        row["residual_sigma_mm"] = r.residual_sigma_mm
    return row


def _stage_protocol(geometry: StageGeometry):
    """The paper's radial protocol, its outer radius kept at the same share of the stage's reach
    as the design's 32 of 34.9 mm (so a user geometry with less reach still runs it)."""
    return single_stage_protocol(geometry=geometry)


def _stage_variants(data, geometry: StageGeometry, infopso_result, seed: int,
                    options: CalibrationOptions) -> dict:
    """What the stage tables rest on: InfoPSO under the paper's own stopping rule, and the
    traditional PSO given exactly InfoPSO's budget of fitness evaluations."""
    paper_rule = dataclasses.replace(options, infopso=dataclasses.replace(options.infopso, rule="paper"))
    budget = infopso_result.nfev
    n = options.pso.n_particles
    equal = dataclasses.replace(options, pso=dataclasses.replace(
        options.pso, max_iter=max(1, budget // n - 1)))
    return {
        "infopso_paper_rule": _stage_row(calibrate_stage(data, "infopso", geometry=geometry, rng=seed,
                                                         options=paper_rule)),
        "pso_equal_budget": _stage_row(calibrate_stage(data, "pso", geometry=geometry, rng=seed + 1,
                                                       options=equal)),
        "pso_max_iter": options.pso.max_iter, "pso_particles": n, "infopso_nfev": budget,
    }


#: A parameter whose posterior sd exceeds this is flagged as weakly identified: its 95 %
#: interval is then wider than ±1 mm, half the paper's 2-mm targeting requirement.
WEAK_SD_MM = 0.5


def _weakly_identified(row: dict, truth: dict, prior_sd: dict) -> list[dict]:
    """Offsets the data determine to worse than :data:`WEAK_SD_MM` (posterior sd), with the truth."""
    return [{"name": name, "found": row["parameters"][name], "truth": truth[name], "std": sd,
             "prior_sd": prior_sd[name], "limit_sd_mm": WEAK_SD_MM}
            for name, sd in row.get("std", {}).items() if sd > WEAK_SD_MM]


def _assembly_row(r, geometry: RobotGeometry) -> dict:
    p = r.parameters
    row = {"parameters": p.as_dict(), "z_t_mm": geometry.z_t_mm + p.dz_t, "z_b_mm": geometry.z_b_mm + p.dz_b,
           "initial_error_mm": r.initial_error_mm, "average_error_mm": r.average_error_mm,
           "seconds": r.seconds}
    if r.std is not None:
        row["std"] = r.std
    return row


def _serial(robot: VirtualRobot, calibrations: dict[str, Calibration], geometry: RobotGeometry, *,
            seed: int, options: CalibrationOptions
            ) -> tuple[dict, dict[str, Calibration], ProbeData, NeedleData]:
    """Probe and needle protocols on the twin, their MAP calibrations, added to each calibration.

    The marker sits where ``trusbot simulate probe --seed SEED`` mounts it (off its nominal place;
    the fit finds it). The needle protocol is planned with the MAP positioner calibration and
    reads, at each pose, the guide line (T2 and the guide point) before the tip: the needle is
    calibrated against that measured guide, so the positioner's pose errors cancel and every
    positioner calibration gets the same needle result. (Against the positioner's model instead,
    for data without the guide, the same data are also fitted to the twin's true positioner, to
    show what the model costs.) Returns the results.json rows, the calibrations with the serial
    parts, and the two data sets.
    """
    protocol = probe_protocol(geometry=geometry.probe)
    marker = true_marker_mm(seed, protocol.marker_mm)
    probe_data = run_probe_protocol(robot, protocol, marker_mm=marker)
    rp = calibrate_probe(probe_data, "map", geometry=geometry, marker_mm=protocol.marker_mm, options=options)
    needle_data = run_needle_protocol(robot, needle_protocol(geometry=geometry), calibrations["map"])
    # one residual scale per axis (trusbot.twin.coverage.calibrate_needle_on_twin says why)
    needle_options = dataclasses.replace(options, sigma_per_component=True)
    rn = {m: calibrate_needle(needle_data, c, "map", geometry=geometry, options=needle_options)
          for m, c in calibrations.items()}
    new = {m: with_result(with_result(c, "probe", rp), "needle", rn[m]) for m, c in calibrations.items()}
    truth = robot.true_calibration  # with the homing switches' phase in the zero offsets
    against_model = rn["map"].reference == "positioner"
    if against_model:  # the same data against the twin's true positioner: what its model costs
        true_positioner = Calibration(top=truth.top, bottom=truth.bottom, assembly=truth.assembly)
        rn_true = calibrate_needle(needle_data, true_positioner, "map", geometry=geometry,
                                   options=needle_options)
    tol = options.tolerances
    results = {"probe": {**_serial_row(rp, truth.probe.as_dict(), tol.probe_dict()),
                         "marker_true_mm": marker.tolist(), "marker_nominal_mm": list(protocol.marker_mm),
                         "n_poses": len(probe_data)},
               "needle": {**_serial_row(rn["map"], truth.needle.as_dict(), tol.needle_dict()),
                          "n_poses": len(needle_data), "reference": rn["map"].reference}}
    if against_model:
        results["needle"].update(positioner="map", infopso_positioner=rn["infopso"].parameters.as_dict(),
                                 with_true_positioner=rn_true.parameters.as_dict())
    return results, new, probe_data, needle_data


def _serial_row(r, truth: dict, prior_sd: dict) -> dict:
    """A serial calibration's rows for the report: found, true, sd, prior sd; residuals; identifiability."""
    held = {h["parameter"]: h for h in r.held}
    return {"method": r.method, "parameters": r.parameters.as_dict(), "truth": truth,
            "std": r.std, "prior_sd": prior_sd, "held": r.held,
            "identifiable": {n: n not in held for n in r.parameters.NAMES},
            "units": dict(zip(r.parameters.NAMES, r.parameters.UNITS)),
            "initial_error_mm": r.initial_error_mm, "average_error_mm": r.average_error_mm,
            "residual_sigma_mm": r.residual_sigma_mm, "warnings": r.warnings,
            "identifiability": r.identifiability.to_dict() if r.identifiability is not None else None,
            "nuisance": r.nuisance, "nuisance_std": r.nuisance_std,
            "pose_jackknife_std": getattr(r, "pose_jackknife_std", None)}


def _insertion_motion(start: np.ndarray, plan: Plan, calibration: Calibration, geometry: RobotGeometry,
                      seed: int) -> Motion:
    """The calibrated insertion sampled for its animation, on a fresh twin.

    A fresh ideal twin (truth = the calibration drawn) homed, brought to the same start pose,
    then sampled while it runs the insertion sequence; the demo's own twin is left untouched,
    so no number of the report changes.
    """
    twin = VirtualRobot(geometry, truth=calibration, scenario="ideal", rng=seed)
    twin.home()
    twin.move_joints(retracted(start))
    twin.move_joints(start)
    return record_insertion(twin, plan.joints, max_frames=32)


def _insertion(robot: VirtualRobot, calibration: Calibration, geometry: RobotGeometry,
               planned: dict | None = None) -> dict:
    """Plan from a sagittal image point and execute on the twin: align, then insert.

    ``planned``, if given, receives ``{label: (start joints, Plan)}`` for each run.
    """
    probe_rotation, probe_translation = 0.0, 40.0
    image_point = (45.0, 52.0)
    entry = [2.0, 3.0, geometry.insertion_plane_z_mm]
    # the image is taken with the probe at these joints (needle out first): the lesion is where
    # the TRUE probe puts the image point; each plan maps it with its own model of the probe
    read = turn_probe(robot, probe_rotation, probe_translation)
    picked = ImageTarget("sagittal", np.asarray(image_point), float(read[0]), float(read[1]))
    target = robot.true_probe_point(picked.in_probe_frame(geometry.probe))
    out = {"image": {"plane": "sagittal", "u_mm": image_point[0], "v_mm": image_point[1],
                     "probe_rotation_rad": picked.probe_rotation_rad,
                     "probe_translation_mm": picked.probe_translation_mm},
           "target_mm": target.tolist(), "entry_mm": entry, "runs": {},
           "design_probe_target_mm": sagittal_to_base(image_point, picked.probe_rotation_rad,
                                                      picked.probe_translation_mm, geometry.probe).tolist()}
    for label, cal in (("calibrated", calibration), ("nominal", Calibration())):
        p = plan_from_image(image_point, "sagittal", picked.probe_rotation_rad, picked.probe_translation_mm,
                            entry=entry, geometry=geometry, calibration=cal, current=robot.read_joints())
        if planned is not None:
            planned[label] = (robot.read_joints(), p)
        seconds = execute_insertion(robot, p.joints)
        tip = robot.true_needle_tip()
        out["runs"][label] = {"joints": joints_to_mapping(p.joints),
                              "tilt_deg": math.degrees(p.tilt_rad), "depth_mm": p.depth_mm,
                              "planned_tip_mm": robot_fk(p.joints, geometry, cal).needle_tip_mm.tolist(),
                              "true_tip_mm": tip.tolist(), "planned_target_mm": p.target_mm.tolist(),
                              "tip_error_mm": float(np.linalg.norm(tip - target)),
                              "move_seconds": {"align": seconds["align"], "insert": seconds["insert"]}}
    # the interlock in force: the positioner may not move while the needle is in
    q = robot.read_joints()
    q[2] += 0.01
    try:
        robot.move_joints(q)
        out["interlock"] = {"refused": False}
    except InterlockError as exc:
        out["interlock"] = {"refused": True, "message": str(exc)}
    retract_needle(robot)
    return out
