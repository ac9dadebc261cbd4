"""``register``: image-to-base registration from a fiducial file; ``simulate fiducials``."""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import TrusbotError
from ._common import (EXIT_OK, add_command, calibration, geometry, load_params, number, print_json,
                      simulation_robot)
from ._files import input_file, output_file


#: Largest a-priori fiducial localisation error, mm: a fiducial picked 20 mm off in a TRUS image
#: (a 50-mm field of view) is no fiducial.
MAX_FLE_MM = 20.0
#: Largest simulated image localisation error per axis, mm (the same bound, per axis).
MAX_IMAGE_NOISE_MM = 20.0


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "register", _cmd_register,
                    help="image-to-base rigid registration from fiducials (base_from_image, FRE, TRE)")
    input_file(s, "fiducials", metavar="FIDUCIALS.csv",
                   help="columns image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm,base_z_mm")
    s.add_argument("--fle-mm", type=number(0, MAX_FLE_MM, low_open=True, unit="mm"), nargs="+", default=None,
                   metavar="MM",
                   help="a-priori fiducial localisation error of the image (mm, each in (0, "
                        f"{MAX_FLE_MM:g}]): one value, the RMS 3-D error; three (X Y Z), its standard "
                        "deviation along each image axis (an ultrasound volume's elevation axis is the "
                        "worst, e.g. 0.15 0.15 0.6). Default: estimated from the fit, per image axis with "
                        "8 fiducials or more")
    input_file(s, "--params", metavar="CAL",
               help="the calibration the robot used: with the fiducial file's joint columns, "
                        "its modelled tip error at each fiducial shapes the FLE (default: isotropic)")
    output_file(s, "--out", metavar="REG.json", help="write the registration file "
                   "(for plan --registration; its image_from_base is the BRP CLB_ transform)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def add_simulate_fiducials(kinds: argparse._SubParsersAction, twin_options) -> None:
    """``simulate fiducials``, added to the ``simulate`` group by :mod:`.twin`."""
    s = add_command(kinds, "fiducials", _cmd_simulate_fiducials, logs=True,
                    help="needle tip at several poses seen in the twin's TRUS image: a fiducial file")
    input_file(s, "--params", metavar="CAL",
               help="calibration the robot plans with and reports its tip by (default nominal)")
    s.add_argument("--image-noise-mm", type=number(0, MAX_IMAGE_NOISE_MM, unit="mm"), default=0.3,
                   help=f"localisation error per axis in the image (mm, in [0, {MAX_IMAGE_NOISE_MM:g}], "
                        "default 0.3)")
    twin_options(s)


def _cmd_register(args: argparse.Namespace) -> int:
    from ..calibration.registration import register as fit
    from ..io.fiducials import read_fiducials_csv
    from ..calibration.registration_file import registration_to_dict, write_registration
    data = read_fiducials_csv(args.fiducials)
    base_cov = None
    joints = data.joints(args.fiducials)  # needle-tip fiducials: kept for the tip-error budget
    if args.params is not None:
        if joints is None:
            raise TrusbotError(f"{args.fiducials}: --params needs the joint columns "
                               "(probe_rotation_rad ... needle_insertion_mm) of each fiducial")
        from ..twin.robot import DriveConfig
        from ..uncertainty import robot_tip_covariance, sources_from_calibration
        cal = load_params(args.params, geometry(args), args).calibration  # another robot's: refused
        sources = sources_from_calibration(cal, joint_resolution=DriveConfig().resolution())
        base_cov = robot_tip_covariance(joints, sources, geometry=geometry(args), calibration=cal)
    if args.fle_mm is not None and len(args.fle_mm) not in (1, 3):
        raise TrusbotError(f"--fle-mm takes one value (RMS 3-D, mm) or three (σ per image axis X Y Z, mm), "
                           f"got {len(args.fle_mm)}")
    fle = None if args.fle_mm is None else (args.fle_mm[0] if len(args.fle_mm) == 1 else args.fle_mm)
    reg = fit(data.image_mm, data.base_mm, fle_mm=fle, lines=data.lines,
              base_covariance_mm2=base_cov, fiducial_joints=joints)
    if args.out:
        write_registration(args.out, reg)
    doc = registration_to_dict(reg)
    warning = reg.warning()
    doc["warning"] = warning
    if args.json:
        print_json(doc)
    else:
        T = reg.base_from_image
        axes = ("" if reg.image_sigma_axes_mm is None else
                ", σ along the image's x, y, z " + " ".join(f"{v:.3f}" for v in reg.image_sigma_axes_mm) + " mm")
        print(f"{reg.n} fiducials: FRE {reg.fre_mm:.3f} mm, FLE {reg.fle_mm:.3f} mm "
              f"({reg.sigma_source}{axes}), predicted TRE at their centroid "
              f"{doc['predicted_tre_at_centroid_mm']:.3f} mm")
        print("base_from_image (mm):")
        for row in T:
            print("  " + " ".join(f"{v:12.6f}" for v in row))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(T[:3, :3].trace()) - 1) / 2))))
        print(f"rotation {angle:.3f} deg, translation ({', '.join(f'{v:.3f}' for v in T[:3, 3])}) mm; "
              "BRP CLB_ takes its inverse, image_from_base (in --json and the file)")
        for c in reg.checks:
            flag = "ok" if c.ok else "DOES NOT FIT"
            print(f"  line {c.line:4d}: residual {c.fit_residual_mm:.3f} mm, left out "
                  f"{c.loo_residual_mm:.3f} mm (limit {c.threshold_mm:.3f}) {flag}")
        if args.out:
            print(f"wrote {args.out}")
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    return EXIT_OK


def _cmd_simulate_fiducials(args: argparse.Namespace) -> int:
    from ..io.fiducials import write_fiducials_csv
    from ..twin.imaging import TRUSImage, collect_fiducials
    robot = simulation_robot(args, "fiducials")
    image = TRUSImage.with_error(geometry(args), sigma_mm=args.image_noise_mm, rng=args.seed)
    data = collect_fiducials(robot, image, calibration(args.params))
    write_fiducials_csv(args.out, data)
    t = image.true_base_from_image[:3, 3]
    print(f"wrote {len(data)} fiducials to {args.out} (scenario {args.scenario}, seed {args.seed}; "
          f"the twin's true base_from_image translation ({', '.join(f'{v:.3f}' for v in t)}) mm)",
          file=sys.stderr)
    return EXIT_OK
