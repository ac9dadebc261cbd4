"""wait_until polls for its condition: returns as soon as it holds, fails after the timeout.

A fake clock stands in for the real one (whose sleeps stretch on a loaded machine): the
tests count polls and simulated time, so their verdict does not depend on the machine's load.
"""

import types

import pytest
import waiting
from waiting import POLL_S, wait_until


@pytest.fixture
def clock(monkeypatch):
    """A clock that moves only when slept on; ``clock.sleeps`` records each sleep (s)."""
    fake = types.SimpleNamespace(now=100.0, sleeps=[])

    def sleep(s):
        fake.sleeps.append(s)
        fake.now += s
    monkeypatch.setattr(waiting, "time", types.SimpleNamespace(monotonic=lambda: fake.now, sleep=sleep))
    return fake


def test_wait_until_returns_as_soon_as_the_condition_holds(clock):
    calls = []

    def third_call():
        calls.append(1)
        return len(calls) >= 3
    assert wait_until(third_call, timeout_s=5.0)
    assert len(calls) == 3 and clock.sleeps == [POLL_S, POLL_S]  # two polls slept, then it held


def test_wait_until_fails_naming_the_condition_after_the_timeout(clock):
    with pytest.raises(AssertionError, match=r"the robot stopping not met within 0.05 s"):
        wait_until(lambda: False, timeout_s=0.05, what="the robot stopping")
    assert sum(clock.sleeps) == pytest.approx(0.05 + POLL_S, abs=POLL_S)  # it waited the timeout, no less


def test_wait_until_with_the_real_clock_returns_for_a_condition_that_holds():
    assert wait_until(lambda: True, timeout_s=0.0)
