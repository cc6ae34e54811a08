"""Service base: liveliness, health counters, run_forever and SIGTERM shutdown."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

from m3p2i_aip.schemas import Command, Health
from m3p2i_aip.services.runtime import Bus, MemoryNetwork, Service

from tests.support import wait_for, watchdog

_watchdog = watchdog(20.0)


class EchoService(Service):
    """Counts the commands it receives."""

    def __init__(self, bus: Bus, **kwargs: object) -> None:
        super().__init__(bus, "echo", health_period=0.05, **kwargs)  # type: ignore[arg-type]
        self.count = 0
        self.torn_down = False

    def setup(self) -> None:
        self.bus.subscribe(self.keys.cmd, Command, self._on_cmd)

    def _on_cmd(self, msg: Command) -> None:
        self.count += 1

    def teardown(self) -> None:
        self.torn_down = True


def test_service_lifecycle_on_memory_bus() -> None:
    network = MemoryNetwork()
    svc = EchoService(network.bus("svc"), robot="r1", service_id="e0", owns_bus=True)
    peer = network.bus("peer")
    health: list[Health] = []
    peer.subscribe(svc.keys.health_all, Health, health.append)
    runner = threading.Thread(target=svc.run_forever, kwargs={"handle_signals": False})
    runner.start()
    try:
        assert wait_for(lambda: peer.liveliness(svc.keys.liveliness_all) == ["@m3p2i/r1/echo/e0"])
        peer.publish(svc.keys.cmd, Command(robot="r1", episode=0, ctrl=[0.0], for_sim_time=0.0))
        peer.put_bytes(svc.keys.cmd, b"garbage")
        assert wait_for(
            lambda: (
                bool(health)
                and health[-1].received.get(svc.keys.cmd) == 1
                and health[-1].rejected.get(svc.keys.cmd) == 1
            )
        )
        assert svc.count == 1
        assert health[-1].status == "ok"
        assert health[-1].service == "echo" and health[-1].id == "e0"
        assert [h.seq for h in health] == sorted(h.seq for h in health)
    finally:
        svc.stop()
        runner.join(5.0)
    assert not runner.is_alive()
    assert svc.torn_down and svc.bus.closed
    assert wait_for(lambda: health[-1].status == "stopping")
    assert peer.liveliness(svc.keys.liveliness_all) == []
    peer.close()


def test_service_context_manager_keeps_foreign_bus_open() -> None:
    network = MemoryNetwork()
    bus = network.bus()
    with EchoService(bus, robot="r2") as svc:
        assert svc.status == "ok"
        assert bus.liveliness("@m3p2i/**") == ["@m3p2i/r2/echo/0"]
    assert not bus.closed
    assert bus.liveliness("@m3p2i/**") == []
    bus.close()


SCRIPT = textwrap.dedent("""
    import logging, sys
    from m3p2i_aip.services.runtime import Service, configure_logging, load_settings
    configure_logging(logging.INFO)
    settings = load_settings(overrides={"transport": "memory", "robot": "r9"})
    svc = Service.from_settings(settings, name="sig")
    sys.exit(svc.run_forever())
""")


def test_sigterm_stops_run_forever_cleanly() -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT], stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stderr is not None
        line = ""
        deadline = time.monotonic() + 10.0
        while "started" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert "[sig/0] started" in line
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert "received SIGTERM" in err
    assert "[sig/0] stopped" in err


def test_a_repeated_refusal_logs_once_a_minute_and_counts_every_one(caplog) -> None:
    """A broken sender (a NaN sensor at 100 Hz) repeats one cause: its first refusal is
    logged, then at most one line a minute with the count since, while Health counts
    every one."""
    import logging

    from m3p2i_aip.services.runtime.dispatch import LogLimit

    now = [10_000]  # in hundredths of a second, exact
    node = Service(MemoryNetwork().bus("n"), "observer", robot="r1", health_period=0,
                   owns_bus=True)  # fmt: skip
    node.log_limit = LogLimit(60.0, clock=lambda: now[0] / 100)
    key = node.keys.state
    with caplog.at_level(logging.WARNING):
        for i in range(5000):
            node.reject(key, f"qpos[{i % 9}] is nan")
            now[0] += 1  # 100 Hz for 50 s
    lines = [r for r in caplog.records if "refused a message" in r.getMessage()]
    assert len(lines) == 1 and "(1 of this kind)" in lines[0].getMessage()
    assert node.bus.stats.get(key).rejected == 5000
    assert node.refusals() == {f"{key}: qpos[#] is nan": 5000}
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        for i in range(2000):  # 20 s more: one line at the minute, with the count since
            node.reject(key, f"qpos[{i % 9}] is nan")
            now[0] += 1
    lines = [r.getMessage() for r in caplog.records if "refused a message" in r.getMessage()]
    assert len(lines) == 1 and "6001 of this kind, 6000 in the last 60 s" in lines[0]
