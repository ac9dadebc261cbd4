"""``detect-needle``: the needle's shaft and tip in a sagittal TRUS frame (PNG or NRRD)."""

from __future__ import annotations

import argparse
import math

from ..errors import TrusbotError
from ._common import EXIT_OK, add_command, print_json


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "detect-needle", _cmd_detect,
                    help="find the needle's shaft and tip in a sagittal TRUS frame (PNG or NRRD)")
    s.add_argument("image", metavar="IMAGE", help="a grey frame: rows depth, columns along the probe axis")
    s.add_argument("--pixel-mm", type=float, default=None,
                   help="pixel size (mm; default: the file's own, from a trusbot PNG or an NRRD)")
    s.add_argument("--insertion-direction", choices=("right", "left"), default="right",
                   help="the needle advances towards increasing (right, default) or decreasing column")
    s.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def _cmd_detect(args: argparse.Namespace) -> int:
    from ..imaging.detect import detect_needle
    from ..imaging.files import read_image

    if args.pixel_mm is not None and not (math.isfinite(args.pixel_mm) and args.pixel_mm > 0):
        raise TrusbotError(f"--pixel-mm {args.pixel_mm} must be a positive finite size in mm")
    frame, pixel = read_image(args.image, args.pixel_mm)
    result = detect_needle(frame, pixel, args.insertion_direction)
    if args.json:
        print_json(result.to_dict() | {"pixel_mm": pixel, "image": str(args.image)})
    elif result.found:
        assert result.tip_mm is not None and result.covariance_mm2 is not None
        sd = [math.sqrt(result.covariance_mm2[i, i]) for i in range(2)]
        print(f"needle found: tip at column {result.tip_mm[0]:.2f} mm, row {result.tip_mm[1]:.2f} mm "
              f"(sd {sd[0]:.2f}, {sd[1]:.2f} mm), shaft {result.length_mm:.1f} mm, "
              f"contrast-to-noise {result.cnr:.1f}, confidence {result.confidence:.2f}")
    else:
        print(f"no needle found: {result.reason}")
    return EXIT_OK
