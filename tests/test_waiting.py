import time

import pytest
from waiting import wait_until


def test_wait_until_returns_as_soon_as_the_condition_holds():
    calls = []

    def third_call():
        calls.append(1)
        return len(calls) >= 3
    start = time.monotonic()
    assert wait_until(third_call, timeout_s=5.0)
    assert len(calls) == 3 and time.monotonic() - start < 1.0


def test_wait_until_fails_naming_the_condition_after_the_timeout():
    start = time.monotonic()
    with pytest.raises(AssertionError, match=r"the robot stopping not met within 0.05 s"):
        wait_until(lambda: False, timeout_s=0.05, what="the robot stopping")
    assert time.monotonic() - start >= 0.05
