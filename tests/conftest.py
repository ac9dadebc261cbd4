"""Shared twin data: simulated once per test session; hypothesis derandomised under CI."""

import os

import numpy as np
import pytest
from hypothesis import settings

from trusbot.twin import (VirtualRobot, assembly_protocol, run_assembly_protocol,
                          run_stage_protocol, single_stage_protocol, verification_protocol)

# CI (CI=true) draws the same examples every run, so that a submission's verdict does not depend
# on the draw; a developer's run keeps exploring new examples (and hypothesis's database keeps
# any failure found for replay).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")



class TwinData:
    def __init__(self, scenario: str, seed: int) -> None:
        self.robot = VirtualRobot(scenario=scenario, rng=seed)
        self.top = run_stage_protocol(self.robot, "top", single_stage_protocol())
        self.bottom = run_stage_protocol(self.robot, "bottom", single_stage_protocol())
        self.assembly = run_assembly_protocol(self.robot, assembly_protocol())
        self.verification = run_assembly_protocol(self.robot, verification_protocol())
        self.truth = self.robot.true_calibration

    def stage(self, name):
        return self.top if name == "top" else self.bottom


@pytest.fixture(scope="session")
def ideal():
    return TwinData("ideal", seed=11)


@pytest.fixture(scope="session")
def paper():
    return TwinData("paper", seed=12)


@pytest.fixture(scope="session")
def held_out_joints():
    """Joint poses inside the protocol's Δ range but not on its traces."""
    rng = np.random.default_rng(99)
    th1 = rng.uniform(-np.pi, np.pi, 400)
    return np.stack([th1, th1 + rng.uniform(np.radians(32.5), np.radians(44.0), 400)], axis=-1)
