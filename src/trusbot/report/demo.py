"""``trusbot demo``: the paper's whole experiment on the digital twin, and its report's files.

:func:`~trusbot.report.experiment.compute_demo` computes every number (a
:class:`~trusbot.report.experiment.DemoResult`, no file written); :func:`write_demo` writes
its files (results.json, report.html, the figures, the calibrations, the data); :func:`run_demo`
does both, into a hidden folder first so that a failed demo leaves an earlier report as it was.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Mapping

from .. import __version__, paper
from ..errors import OutputFileError
from ..io import (Provenance, measurement_tags, write_assembly_csv, write_calibration, write_needle_csv,
                  write_probe_csv, write_stage_csv, write_text_atomic)
from ..io.atomic import move_into_place, resolve_output
from ..io.outputs import same_file
from ..io.json_values import json_default
from ..kinematics import stage_fk
from ..params import Calibration, RobotGeometry
from ..progress import Progress
from ..protocols import assembly_protocol, grid_points
from ..randomness import RNGLike
from ..viz import PlannedInsertion, insertion_animation, insertion_figure, save_figure
from . import figures
from .chain_html import chain_figure
from .compliance import deflection_figure
from .experiment import DEMO_STEPS, DemoResult, compute_demo
from .html import render_report
from .tissue import write_tissue_figures

__all__ = ["run_demo", "write_demo", "check_demo_folder", "DEMO_STEPS", "DEMO_FILES"]


#: The files a demo writes, relative to its folder.
DEMO_FILES = ("report.html", "results.json", "calibration.json", "calibration_map.json",
              "workspace.png", "informative.png", "stage_targeting.png", "calibration_methods.png",
              "pairs.png", "targeting.png", "verification_boxplots.png", "insertion_3d.png",
              "insertion.gif", "tip_error.png", "deflection.png", "data/top_stage.csv", "data/bottom_stage.csv",
              "data/assembly.csv", "data/verification.csv", "data/probe.csv", "data/needle.csv",
              "tissue_errors.png", "tissue_frames.png", "tissue_insertion.gif")


def check_demo_folder(out_dir: str | Path, *, force: bool = False,
                      inputs: Mapping[str, str | Path | None] = {}) -> Path:
    """Check before any work that a demo may write its report into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        The report folder (created, with its parents, if missing).
    force : bool
        Replace the files of an earlier report; without it a folder holding any of
        :data:`DEMO_FILES` is refused.
    inputs : mapping of label to path or None
        The command's input files (``{"--config": ...}``), which the report must not replace.

    Raises
    ------
    OutputFileError
        ``out_dir`` is a file, or not writable, or holds a report (without ``force``),
        or one of its files is a folder or device, or an input.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputFileError(out, "--out names a file; demo writes a folder (report.html, figures, "
                              "data/): give a folder name")
    existing = [name for name in DEMO_FILES if os.path.lexists(out / name)]
    if existing and not force:
        shown = ", ".join(existing[:3]) + (", ..." if len(existing) > 3 else "")
        raise OutputFileError(out, f"holds a report already ({shown}); give --force to replace "
                              "it, or choose another folder")
    for name in existing:
        resolve_output(out / name)
        for label, path in inputs.items():
            if path is not None and same_file(out / name, path):
                raise OutputFileError(out / name, f"the demo would replace its input {label}; "
                                      "choose another folder")
    ancestor = out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputFileError(out, f"{ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputFileError(out, f"folder {ancestor} is not writable")
    return out


def run_demo(out_dir: str | Path = "trusbot-demo", *, rng: RNGLike = 0, scenario: str = "paper",
             quick: bool = False, geometry: RobotGeometry = RobotGeometry(),
             progress: Progress | None = None, force: bool = False) -> dict:
    """Run the experiment and write report.html, results.json, figures, calibration.json, data/.

    :func:`~trusbot.report.experiment.compute_demo`, then :func:`write_demo`. The files are
    made in a hidden folder inside ``out_dir`` and moved into place (each atomically) only when
    all of them are done: an interrupted or failed demo leaves an earlier report as it was and
    creates nothing.

    Parameters
    ----------
    out_dir : path
        Created if missing. A folder holding an earlier report is refused unless
        ``force`` (see :func:`check_demo_folder`).
    force : bool
        Replace an earlier report's files.
    rng : int, numpy.random.Generator or None
        Seeds the twin and the stochastic solvers: the same seed gives the same numbers
        (a Generator gives one seed, recorded in the report; :mod:`trusbot.randomness`).
    scenario : {"paper", "ideal"}
    quick : bool
        Smaller swarms and workspace grid (for tests); the protocols are unchanged.
    progress : callable, optional
        ``progress(done, total)`` as each of the ``total`` :data:`DEMO_STEPS` begins (the
        one beginning is ``DEMO_STEPS[done]``), and ``(total, total)`` at the end
        (:mod:`trusbot.progress`).

    Returns
    -------
    dict
        The contents of results.json.
    """
    final = check_demo_folder(out_dir, force=force)
    created = not final.exists()
    try:
        final.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputFileError(final, f"cannot make the folder: {exc.strerror or exc}") from None
    stage = Path(tempfile.mkdtemp(prefix=".trusbot-demo-", dir=final))
    done = False
    try:
        result = compute_demo(rng=rng, scenario=scenario, quick=quick, geometry=geometry, progress=progress)
        results = write_demo(result, stage, progress=progress)
        (final / "data").mkdir(exist_ok=True)
        for name in DEMO_FILES:
            move_into_place(stage / name, final / name)
        done = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if created and not done:
            shutil.rmtree(final, ignore_errors=True)
    return results


def write_demo(result: DemoResult, out: str | Path, *, progress: Progress | None = None) -> dict:
    """Write :data:`DEMO_FILES` of a computed demo into the empty folder ``out``.

    Parameters
    ----------
    result : DemoResult
        From :func:`~trusbot.report.experiment.compute_demo`.
    out : path
        An existing empty folder (:func:`run_demo` gives a hidden one and moves the files
        into place).
    progress : callable, optional
        ``progress(done, total)`` as the last of :data:`DEMO_STEPS` (``report``) begins, and
        ``(total, total)`` at the end.

    Returns
    -------
    dict
        The contents of results.json: ``result.to_dict()`` with the insertion's animation
        frames, this step's seconds and the ``files`` written.
    """
    out = Path(out)
    if progress is not None:
        progress(DEMO_STEPS.index("report"), len(DEMO_STEPS))
    t0 = time.perf_counter()
    seed, scenario, geometry = result.meta["seed"], result.meta["scenario"], result.geometry
    results = result.to_dict()
    _write_data(result, out)
    stages = ("top", "bottom")
    figures.workspace_figure(result.workspace, out / "workspace.png")
    figures.informative_figure(result.informative, out / "informative.png")
    figures.methods_figure({s: result.tables_2_3[s]["ours"] for s in stages}, paper.STAGE_TABLES,
                           out / "calibration_methods.png")
    protocol, grid = assembly_protocol(), grid_points()
    figures.pairs_figure(grid, grid, protocol.labels["top_point"], protocol.labels["bottom_point"],
                         geometry.z_t_mm, geometry.z_b_mm, out / "pairs.png")
    infopso = result.calibrations["infopso"]
    figures.stage_targeting_figure(
        {s: (stage_fk(result.data.stage(s).joints, geometry.stage(s)), result.data.stage(s).xy_mm,
             stage_fk(result.data.stage(s).joints, geometry.stage(s), infopso.stage(s)))
         for s in stages}, out / "stage_targeting.png")
    figures.targeting_figure(result.verifications["infopso"], out / "targeting.png")
    figures.verification_figure(result.verifications["infopso"], out / "verification_boxplots.png")
    made_from = Provenance.create(robot_id=None, geometry=geometry, data_files=tuple(
        str(out / "data" / f"{n}.csv") for n in ("top_stage", "bottom_stage", "assembly", "probe", "needle")))
    # the paths as the finished report folder holds them (out is the hidden build folder there)
    made_from = dataclasses.replace(made_from, data=tuple(
        dataclasses.replace(d, path=str(Path(d.path).relative_to(out))) for d in made_from.data))
    for name, method in (("calibration.json", "infopso"), ("calibration_map.json", "map")):
        write_calibration(out / name, _with_meta(result.calibrations[method], seed, scenario), geometry,
                          provenance=made_from)
    t1 = time.perf_counter()
    results["insertion"] = {**results["insertion"], "animation_frames": _insertion_pictures(out, result)}
    insertion_figures = time.perf_counter() - t1
    chain_figure(result.chain, out / "tip_error.png")
    deflection_figure(result.compliance, out / "deflection.png")
    write_tissue_figures(result.tissue, out)
    timing = dict(result.timing_s)
    timing["insertion figures"] = insertion_figures
    timing["figures and files"] = time.perf_counter() - t0
    timing["total_before_report"] = timing.pop("total_computed", 0.0) + timing["figures and files"]
    results["timing_s"] = timing
    results["files"] = {"figures": [f for f in DEMO_FILES if f.endswith((".png", ".gif"))],
                        "data": [f for f in DEMO_FILES if f.startswith("data/")],
                        "calibration": [f for f in DEMO_FILES if f.startswith("calibration")]}
    write_text_atomic(out / "results.json", json.dumps(results, indent=2, default=json_default) + "\n")
    write_text_atomic(out / "report.html", render_report(results, out))
    if progress is not None:
        progress(len(DEMO_STEPS), len(DEMO_STEPS))
    return results


def _write_data(result: DemoResult, out: Path) -> None:
    """The twin's measurements as data/*.csv, tagged with where they came from."""
    (out / "data").mkdir(exist_ok=True)
    seed, scenario = str(result.meta["seed"]), result.meta["scenario"]
    for stage in ("top", "bottom"):
        write_stage_csv(out / "data" / f"{stage}_stage.csv", result.data.stage(stage), tags=measurement_tags(
            "stage", stage=stage, protocol="radial", source="twin", scenario=scenario, seed=seed))
    write_assembly_csv(out / "data" / "assembly.csv", result.data.assembly, tags=measurement_tags(
        "assembly", protocol="pairs", source="twin", scenario=scenario, seed=seed))
    write_assembly_csv(out / "data" / "verification.csv", result.data.verification, tags=measurement_tags(
        "assembly", protocol="verification", source="twin", scenario=scenario, seed=seed))
    marker_nominal = result.serial["probe"]["marker_nominal_mm"]
    write_probe_csv(out / "data" / "probe.csv", result.data.probe, tags=measurement_tags(
        "probe", protocol="grid", source="twin", scenario=scenario, seed=seed,
        **{f"marker_{c}_mm": repr(float(v)) for c, v in zip("xyz", marker_nominal)}))
    write_needle_csv(out / "data" / "needle.csv", result.data.needle, tags=measurement_tags(
        "needle", protocol="poses_depths_rotations", source="twin", scenario=scenario, seed=seed))


def _with_meta(cal: Calibration, seed: int, scenario: str) -> Calibration:
    meta = dict(cal.meta)
    meta.update({"source": f"trusbot demo (twin, scenario {scenario}, seed {seed})",
                 "created_by": f"trusbot {__version__}"})
    return dataclasses.replace(cal, meta=meta)


def _insertion_pictures(out: Path, result: DemoResult) -> int:
    """The calibrated plan in 3D (from where the robot started) and its insertion animated.

    The animation's frames are :attr:`~trusbot.report.experiment.DemoResult.insertion_motion`.
    Returns the number of animation frames.
    """
    calibration, geometry = result.calibrations["infopso"], result.geometry
    picture = PlannedInsertion.from_plan(result.insertion_plan)
    save_figure(insertion_figure(picture, geometry, calibration, start_joints=result.insertion_start,
                                 start_label="before the insertion"), out / "insertion_3d.png")
    return insertion_animation(result.insertion_motion, picture, out / "insertion.gif", geometry, calibration,
                               max_frames=32)
