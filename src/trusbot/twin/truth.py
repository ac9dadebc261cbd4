"""The twin's default truth: the paper's positioner errors and our assumed serial-part errors.

The paper identifies only the positioner (Tables 2–5, :meth:`Calibration.paper_table5`)
and says the probe manipulator and needle driver "can be calibrated by the DH method
and least squares" without numbers. The twin's probe and needle errors are therefore
ours: each about one manufacturing standard deviation
(:class:`~trusbot.tolerances.ManufacturingTolerances`), with mixed signs, so that a
calibration has something of the right size to find. Both scenarios use them, as both
use Table 5.
"""

from __future__ import annotations

import dataclasses

from ..params import Calibration, NeedleErrors, ProbeErrors

__all__ = ["SERIAL_PROBE_TRUTH", "SERIAL_NEEDLE_TRUTH", "twin_truth"]

#: True probe-manipulator errors of the twin (rad, mm, dimensionless as each field says).
SERIAL_PROBE_TRUTH = ProbeErrors(daxis_x=0.003, daxis_y=-0.002, dc_x=0.35, dc_y=-0.25,
                                 dtrans_x=-0.0025, dtrans_y=0.0015, dscale=0.003,
                                 dalpha=0.012, ds=0.6)

#: True needle-driver errors of the twin.
SERIAL_NEEDLE_TRUTH = NeedleErrors(ds0=1.2, dscale=-0.004, dtilt_a=0.002, dtilt_b=-0.003,
                                   ecc_a=0.25, ecc_b=-0.15)


def twin_truth() -> Calibration:
    """Table 5's positioner errors plus :data:`SERIAL_PROBE_TRUTH` and :data:`SERIAL_NEEDLE_TRUTH`."""
    paper = Calibration.paper_table5()
    return dataclasses.replace(paper, probe=SERIAL_PROBE_TRUTH, needle=SERIAL_NEEDLE_TRUTH,
                               meta={"source": "paper Tables 2-5; probe and needle errors assumed by trusbot"})
