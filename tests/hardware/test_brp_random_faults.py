"""Random faults in BRP sessions over ADS (issue 19): never status 1 off target, no motion after a
fault, never the needle with the positioner, no hang, START_UP always recovers.

The short run (every fault of :data:`hardware.brp_fault_sessions.FAULTS` once, at a random moment,
seeded) is in the normal suite; ``pytest -m slow`` runs 1,000 random sessions.
"""

import pytest

pytest.importorskip("pyads")
pytest.importorskip("pyigtl")

from hardware.brp_fault_sessions import FAULTS, run_sessions


def test_every_fault_once_over_ads():
    tally = run_sessions(len(FAULTS), seed=19, every_fault=True, limit_s=120.0)
    assert tally.violations == [], tally.summary()
    assert tally.sessions == len(FAULTS) and sum(tally.outcomes.values()) == len(FAULTS), tally.summary()
    assert tally.outcomes[("none", 1)] == 1, tally.summary()  # a session without a fault arrives


def test_brp_alone_holds_with_a_driver_that_trusts_the_plc(monkeypatch):
    """BRP measures for itself: with a driver of the old kind (it believes bMoving and reports no
    fault of its own) a panel stop, an HMI stop, a late flag, a drive fault or a missing bDone
    still never gives status 1 off target (they did before: 25-68 mm off)."""
    from trusbot.drivers.ads import AdsRobot
    monkeypatch.setattr(AdsRobot, "is_moving", lambda self: self.status().moving)
    monkeypatch.setattr(AdsRobot, "fault", property(lambda self: None))
    faults = ("panel_stop", "hmi_stop", "moving_flag_late", "drive_fault", "done_never")
    tally = run_sessions(len(faults), seed=20, every_fault=True, faults=faults, limit_s=120.0)
    assert tally.violations == [], tally.summary()


@pytest.mark.slow
def test_a_thousand_random_fault_sessions_over_ads():
    tally = run_sessions(1000, seed=2026, limit_s=3600.0)
    print(tally.summary())
    assert tally.violations == [], tally.summary()
    assert tally.sessions == 1000
