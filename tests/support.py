"""Helpers shared by the service-node tests."""

from __future__ import annotations

import faulthandler
import time
from collections.abc import Callable, Iterator

import pytest


@pytest.fixture(autouse=True)
def _watchdog() -> Iterator[None]:
    """Dump every thread's stack and exit if a test hangs for 30 s."""
    faulthandler.dump_traceback_later(30.0, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def wait_for(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    """Poll ``cond`` every 5 ms until it holds or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()
