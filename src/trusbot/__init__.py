"""trusbot: kinematics, planning, calibration (InfoPSO) and a digital twin of an 8-DOF
TRUS-guided prostate needle-intervention robot.

Units are mm and rad throughout (DESIGN.md §2). The main entry points:

- :mod:`trusbot.params` — geometry and error parameters (frozen dataclasses);
- :mod:`trusbot.kinematics` — eqs. (1)–(4), Jacobians, IK, all 8 joints;
- :mod:`trusbot.planning` — target to joints, with every limit checked;
- :mod:`trusbot.workspace` — the paper's workspace requirements;
- :mod:`trusbot.calibration` — informative values, PSO, InfoPSO, LM, MAP, verification;
- :mod:`trusbot.twin` — the virtual robot and tracker;
- :mod:`trusbot.io` — files.
"""

import pkgutil as _pkgutil

from ._lazy import lazy_names
from .errors import (ConfigError, DataFileError, EmergencyStopError, InterlockError,
                     JointLimitError, ShapeError, SingularityError, TrusbotError,
                     UnreachableError)
from .params import (JOINT_NAMES, AssemblyErrors, Calibration, NeedleDriverGeometry, NeedleErrors,
                     ProbeErrors, ProbeGeometry, RobotGeometry, StageErrors, StageGeometry)

__version__ = "0.1.0"

# Every module and subpackage is an attribute (``trusbot.kinematics.stage_fk``), imported on
# first use so that ``import trusbot`` loads neither scipy nor matplotlib.
__getattr__, __dir__ = lazy_names(
    __name__, submodules=(m.name for m in _pkgutil.iter_modules(__path__) if not m.name.startswith("_")))

__all__ = [
    "TrusbotError", "UnreachableError", "JointLimitError", "SingularityError", "DataFileError",
    "ConfigError", "ShapeError", "InterlockError", "EmergencyStopError",
    "StageGeometry", "StageErrors", "AssemblyErrors", "Calibration", "NeedleDriverGeometry",
    "ProbeGeometry", "RobotGeometry", "ProbeErrors", "NeedleErrors", "JOINT_NAMES",
]
