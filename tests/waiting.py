"""Polling for a condition in socket and hardware tests: wait for the thing, not for a guessed time."""

from __future__ import annotations

import time
from collections.abc import Callable

POLL_S = 0.005


def wait_until(predicate: Callable[[], object], timeout_s: float = 5.0, what: str = "condition") -> bool:
    """Poll ``predicate`` until it is truthy; return True, or fail the test after ``timeout_s`` s.

    The timeout is a bound for a busy machine, not a duration: a condition that holds returns at
    once (within ``POLL_S``). ``what`` names the condition in the failure message.
    """
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met within {timeout_s:g} s")
        time.sleep(POLL_S)
    return True
