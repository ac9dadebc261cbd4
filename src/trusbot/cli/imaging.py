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


def add_sim_image_options(s: argparse.ArgumentParser) -> None:
    """``sim --images``: the twin's TRUS frames as an OpenIGTLink IMAGE stream (:mod:`trusbot.sim.image_stream`)."""
    from ._common import number, port
    s.add_argument("--images", action="store_true",
                   help="also stream the twin's sagittal and transverse TRUS frames as OpenIGTLink IMAGE "
                        "messages (as PLUS Server streams a probe), with the image-to-probe transform; its "
                        "igtl://... is printed third")
    s.add_argument("--image-port", type=port, default=18946,
                   help="OpenIGTLink image stream port on 127.0.0.1 (default 18946; 0: any free)")
    s.add_argument("--image-rate-hz", type=number(0, 60, low_open=True), default=10.0,
                   help="frames per plane and second (in (0, 60], default 10)")


def sim_image_stream(args: argparse.Namespace, robot, lock):
    """The image stream ``sim --images`` asked for, as a context manager (None without ``--images``)."""
    from contextlib import nullcontext

    if not getattr(args, "images", False):
        return nullcontext(None)
    from ..sim.image_stream import ImageStream
    try:
        return ImageStream(robot, lock=lock, port=args.image_port, rate_hz=args.image_rate_hz)
    except OSError as exc:
        raise TrusbotError(f"cannot listen on 127.0.0.1:{args.image_port} ({exc.strerror or exc}): "
                           "--image-port 0 chooses a free port") from None
