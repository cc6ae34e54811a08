"""The control stream (``Bus.publisher(..., control=True)``: the bridge's States, the
controller's Commands) is not dropped when large payloads jam the same links.

The default stream is: Zenoh drops a message whose queue is full (congestion control
``DROP``). In this set-up (eight 40 MB payloads to the subscriber while 300 States
go at 100 Hz) it lost 3, 0, 8 and 9 States in four runs here, and the control
stream none.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.schemas import RobotKeys, State
from m3p2i_aip.services.runtime import Bus, Router, load_settings, open_bus

from tests.support import watchdog

KEYS = RobotKeys("r1")
JUNK = 40_000_000  # bytes per junk payload: past the codec's bound, rejected and counted
N = 300  # States, at 100 Hz
WARM = N + 1  # the episode number of the States sent until the route is up

_watchdog = watchdog(60.0)


def _client(endpoint: str, sid: str) -> Bus:
    return open_bus(
        load_settings(overrides={"mode": "client", "connect": [endpoint], "service_id": sid})
    )


def _lost_under_jam(control: bool) -> tuple[int, int]:
    """(States lost, junk payloads the subscriber refused) of one jammed run."""
    endpoint = free_loopback_endpoint()
    with Router.on(endpoint):
        pub, jam, sub = (_client(endpoint, s) for s in ("pub", "jam", "sub"))
        try:
            got: list[int] = []
            sub.subscribe(KEYS.state, State, lambda s: got.append(s.episode))
            publisher = pub.publisher(KEYS.state, State, control=control)
            warm = State(robot="r1", scenario="x", episode=WARM, qpos=np.zeros(9), qvel=np.zeros(8))
            deadline = time.monotonic() + 10
            while not got and time.monotonic() < deadline:  # the route is up
                publisher.put(warm)
                time.sleep(0.05)
            assert got, "no route from pub to sub"
            big = b"\0" * JUNK

            def flood() -> None:  # to the subscriber, through the same router
                for _ in range(8):  # blocking: on a loaded host a jam dropped is no jam
                    jam.put_bytes(KEYS.state, big, block=True)

            th = threading.Thread(target=flood)
            th.start()
            for i in range(N):
                msg = State(robot="r1", scenario="x", episode=i, qpos=np.zeros(9), qvel=np.zeros(8))
                publisher.put(msg)
                time.sleep(0.01)
            th.join(timeout=30)
            deadline = time.monotonic() + 10

            def rejected() -> int:  # junk payloads the subscriber's codec refused
                return sub.stats.get(KEYS.state).rejected

            while (len(set(got) - {WARM}) < N or not rejected()) and time.monotonic() < deadline:
                time.sleep(0.1)
            return N - len(set(got) - {WARM}), rejected()
        finally:
            for bus in (pub, jam, sub):
                bus.close()


def test_the_control_stream_is_not_dropped_by_a_jam() -> None:
    # the jam's puts block rather than drop (put_bytes(block=True)), so that every run is
    # jammed, also on a loaded host where Zenoh would drop them at the default priority
    lost, jam_arrived = _lost_under_jam(control=True)
    assert jam_arrived >= 1, "no junk payload reached the subscriber"
    assert lost == 0
