"""The paper's published numbers, for side-by-side comparison (never used as results).

Source: ../shared/paper/infopso-prostate-robot.md, Tables 1–5 and §4.3 (Fig. 18).
"""

from __future__ import annotations

from typing import Any

__all__ = ["TABLE1", "TABLE2", "TABLE3", "TABLE4", "TABLE5", "FIG18", "STAGE_TABLES"]

#: Table 1: maximum informative values.
TABLE1 = {"dtheta1": 269.1, "dtheta2": 269.1, "dd1": 9.1, "dd2": 1.6, "dr": 4.9, "dx": 1.0, "dy": 1.0}

_NAMES = ("dtheta1", "dtheta2", "dr", "dd1", "dd2", "dx", "dy")


def _row(values, error):
    return {"parameters": dict(zip(_NAMES, values)), "average_error_mm": error}


#: Table 2: top stage. Rows: initial value, InfoPSO, traditional PSO.
TABLE2 = {
    "initial": _row((0, 0, 0, 0, 0, 0, 0), 2.778),
    "infopso": _row((-0.012, -0.015, 1.466, 0.966, -0.009, 0.355, -1.752), 1.499),
    "pso": _row((-0.011, -0.017, 59.296, 35.221, 12.157, 0.251, -1.777), 1.395),
}
#: Table 3: bottom stage.
TABLE3 = {
    "initial": _row((0, 0, 0, 0, 0, 0, 0), 1.543),
    "infopso": _row((0.002, -0.007, 2.193, 1.395, 0.001, 0.426, 0.130), 0.975),
    "pso": _row((0.002, -0.008, 48.382, 28.037, 10.239, 0.351, 0.112), 0.899),
}
STAGE_TABLES = {"top": TABLE2, "bottom": TABLE3}

#: Table 4: two-stage calibration (z_t*, z_b*, offsets, average error).
TABLE4 = {
    "designed": {"z_t_mm": -25.0, "z_b_mm": -130.0, "dx_t": 0.0, "dy_t": 0.0, "dx_b": 0.0,
                 "dy_b": 0.0, "average_error_mm": 3.198},
    "identified": {"z_t_mm": -27.150, "z_b_mm": -134.850, "dx_t": 0.084, "dy_t": 0.073,
                   "dx_b": 0.028, "dy_b": 0.034, "average_error_mm": 1.594},
}

#: Table 5: final parameters per stage (δx, δy include the assembly offsets; z* absolute).
TABLE5 = {
    "top": {"dtheta1": -0.012, "dtheta2": -0.015, "r_mm": 67.466, "d1_mm": 30.966, "d2_mm": 44.991,
            "dx": 0.4381, "dy": -1.6791, "z_mm": -27.150},
    "bottom": {"dtheta1": 0.002, "dtheta2": -0.007, "r_mm": 68.193, "d1_mm": 31.395, "d2_mm": 45.001,
               "dx": 0.4535, "dy": 0.1635, "z_mm": -134.850},
}

#: §4.3 / Fig. 18: average errors of the original and modified kinematics, and the stated
#: reduction (43.8 % = (2.654 − 1.846)/1.846; as (before − after)/before it is 30.4 %).
FIG18: dict[str, Any] = {"z_mm": [-140.0, -200.0], "original_error_mm": [1.497, 2.654],
         "modified_error_mm": [0.963, 1.846], "stated_reduction": 0.438}
