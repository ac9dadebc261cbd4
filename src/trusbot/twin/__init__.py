"""The digital twin: a virtual robot with true parameters and its own clock, an optical tracker,
running protocols.

The protocols themselves live in :mod:`trusbot.protocols` (the real robot runs them too); their
names are re-exported here for existing code. Names are imported on first use
(``trusbot.twin.SCENARIOS`` loads only the scenarios).
"""

from typing import TYPE_CHECKING

from .._lazy import lazy_names

if TYPE_CHECKING:
    from ..protocols import (AssemblyProtocol, StageProtocol, assembly_protocol, grid_points,
                             neighbour_pairs, read_stage_protocol, single_stage_protocol,
                             stage_protocol_columns, verification_protocol)
    from .clock import Clock, SimulatedClock, WallClock
    from .experiments import (MARKER_MOUNTING_SD_MM, SIMULATIONS, TwinSeeds, run_assembly_protocol,
                              run_needle_protocol, run_probe_protocol, run_stage_protocol, seeds_for,
                              simulation_twin, true_marker_mm)
    from .robot import DriveConfig, HardwareFault, VirtualRobot
    from .scenarios import SCENARIOS, Scenario, StageEffects, get_scenario
    from ..trackers.optical import OpticalTracker
    from .truth import SERIAL_NEEDLE_TRUTH, SERIAL_PROBE_TRUTH, twin_truth

__all__ = [
    "VirtualRobot", "DriveConfig", "Clock", "SimulatedClock", "WallClock",
    "HardwareFault", "OpticalTracker", "Scenario", "StageEffects",
    "SCENARIOS", "get_scenario", "StageProtocol", "AssemblyProtocol", "single_stage_protocol",
    "assembly_protocol", "verification_protocol", "grid_points", "neighbour_pairs",
    "read_stage_protocol", "stage_protocol_columns",
    "run_stage_protocol", "run_assembly_protocol", "SIMULATIONS", "TwinSeeds", "seeds_for",
    "simulation_twin", "twin_truth", "SERIAL_PROBE_TRUTH", "SERIAL_NEEDLE_TRUTH",
    "run_probe_protocol", "run_needle_protocol", "true_marker_mm", "MARKER_MOUNTING_SD_MM",
]

__getattr__, __dir__ = lazy_names(__name__, {
    **dict.fromkeys(("AssemblyProtocol", "StageProtocol", "assembly_protocol", "grid_points", "neighbour_pairs",
                     "read_stage_protocol", "single_stage_protocol", "stage_protocol_columns",
                     "verification_protocol"), "..protocols"),
    **dict.fromkeys(("Clock", "SimulatedClock", "WallClock"), ".clock"),
    **dict.fromkeys(("SIMULATIONS", "TwinSeeds", "run_assembly_protocol", "run_stage_protocol", "seeds_for",
                     "simulation_twin", "run_probe_protocol", "run_needle_protocol", "true_marker_mm",
                     "MARKER_MOUNTING_SD_MM"), ".experiments"),
    **dict.fromkeys(("DriveConfig", "HardwareFault", "VirtualRobot"), ".robot"),
    **dict.fromkeys(("SCENARIOS", "Scenario", "StageEffects", "get_scenario"), ".scenarios"),
    "OpticalTracker": "..trackers.optical",
    **dict.fromkeys(("twin_truth", "SERIAL_PROBE_TRUTH", "SERIAL_NEEDLE_TRUTH"), ".truth"),
})
