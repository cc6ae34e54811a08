"""Helpers shared by the service-node tests."""

from __future__ import annotations

import faulthandler
import time
from collections.abc import Callable, Iterator

import pytest


def watchdog(seconds: float) -> Callable[[], Iterator[None]]:
    """An autouse fixture that dumps every thread's stack and exits if a test hangs
    for ``seconds``; bind it to a module-level name (``_watchdog = watchdog(20.0)``)."""

    @pytest.fixture(autouse=True)
    def _watchdog() -> Iterator[None]:
        faulthandler.dump_traceback_later(seconds, exit=True)
        yield
        faulthandler.cancel_dump_traceback_later()

    return _watchdog


_watchdog = watchdog(30.0)


def wait_for(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    """Poll ``cond`` every 5 ms until it holds or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()
