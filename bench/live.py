"""A realtime stack for the benchmarks that run it live (``bench faults``, ``bench soak``).

:class:`LiveStack` starts a scenario's services as supervised child processes
(``services/launcher.py``, restarted when they die, as ``m3p2i up`` does) around
a router that is either embedded in this process or its own child process (so
that it can be killed), optionally with the bridge in its own network
namespace across a veth link (``bench/netns.py``), as a robot's computer
joins over the network. This process joins as a local peer and runs episodes
with :func:`~m3p2i_aip.services.episode.follow_episode`.

:class:`Recorder` keeps what the benchmark sees of the stream, each message
with the monotonic time it arrived here: the controller's Commands, the
bridge's States, the Plans and Observations, and every service's Health.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import JsonValue

from ..core.scenario import Scenario
from ..schemas import keys
from ..schemas.messages import (
    Command,
    ControllerState,
    Health,
    InfoRequest,
    Observation,
    Plan,
    State,
)
from ..services.episode import StackEpisode, follow_episode
from ..services.launcher import (
    ChildHost,
    Stack,
    StackConfig,
    local_peer_settings,
    stack_commands,
    stack_tokens,
    wait_for_tokens,
)
from ..services.runtime import BusSettings, Router, open_bus
from ..services.runtime.bus import Bus, NoReplyError, Subscription
from .netns import NetnsLink

__all__ = ["Arrival", "Kind", "LiveStack", "Recorder", "rss_kib", "wait_listening"]

#: The kinds of message a :class:`Recorder` keeps.
Kind = Literal["commands", "states", "plans", "observations"]
#: How many messages of each kind the recorder keeps (the newest).
KEEP = 50_000


@dataclass(frozen=True)
class Arrival:
    """One message and the monotonic time (s) it arrived at this process."""

    at: float
    msg: Any


class Recorder:
    """The stack's messages as this process receives them, with arrival times.

    ``commands``, ``states``, ``plans``, ``observations``: deques of
    :class:`Arrival` (the newest :data:`KEEP`); ``health``: the newest Health of
    each service, by ``"<service>/<id>"``; ``gaps``: messages missing by sequence
    number, per stream (``cmd``, ``state``, ..., ``health/<service>/<id>``);
    ``restarts``: times a stream's numbering started again (its sender restarted,
    or a message came twice or out of order). With ``paced`` the States are the paced
    stream's (``state/paced``, numbered with gaps by design: not counted in ``gaps``).
    """

    def __init__(self, bus: Bus, robot: str, *, paced: bool = False) -> None:
        rk = keys.RobotKeys(robot)
        state_key = rk.state_paced if paced else rk.state
        self.lock = threading.Lock()
        self.commands: deque[Arrival] = deque(maxlen=KEEP)
        self.states: deque[Arrival] = deque(maxlen=KEEP)
        self.plans: deque[Arrival] = deque(maxlen=KEEP)
        self.observations: deque[Arrival] = deque(maxlen=KEEP)
        self.health: dict[str, Health] = {}

        self.gaps: dict[str, int] = {}  # messages missing by sequence, per stream
        self.restarts: dict[str, int] = {}  # times a stream's sequence started again
        self._last_seq: dict[str, int] = {}

        def keep(into: deque[Arrival], stream: str | None) -> Callable[[Any], None]:
            def on(msg: Any) -> None:
                now = time.monotonic()
                with self.lock:
                    into.append(Arrival(now, msg))
                    if stream is not None:
                        self._sequence(stream, msg.seq)

            return on

        def on_health(h: Health) -> None:
            with self.lock:
                self.health[f"{h.service}/{h.id}"] = h
                self._sequence(f"health/{h.service}/{h.id}", h.seq)

        self._subs: list[Subscription] = [
            bus.subscribe(rk.cmd, Command, keep(self.commands, "cmd"), queue_size=1024),
            bus.subscribe(
                state_key, State, keep(self.states, None if paced else "state"), queue_size=1024
            ),
            bus.subscribe(rk.plan, Plan, keep(self.plans, "plan"), queue_size=256),
            bus.subscribe(
                rk.observation,
                Observation,
                keep(self.observations, "observation"),
                queue_size=1024,
            ),  # fmt: skip
            bus.subscribe(rk.health_all, Health, on_health, queue_size=256),
        ]

    def _sequence(self, stream: str, seq: int) -> None:
        """Count the messages of ``stream`` missing between ``seq`` and the one before
        (lock held): a sender numbers its messages 1, 2, ... and starts again at 1 when
        it restarts."""
        last = self._last_seq.get(stream)
        self._last_seq[stream] = seq
        if last is None:
            return
        if seq > last + 1:
            self.gaps[stream] = self.gaps.get(stream, 0) + seq - last - 1
        elif seq <= last:
            self.restarts[stream] = self.restarts.get(stream, 0) + 1

    def after(self, kind: Kind, t: float) -> list[Arrival]:
        """The messages of ``kind`` that arrived after monotonic time ``t``."""
        with self.lock:
            return [a for a in getattr(self, kind) if a.at > t]

    def before(self, kind: Kind, t: float) -> list[Arrival]:
        """The messages of ``kind`` that arrived at or before monotonic time ``t``."""
        with self.lock:
            return [a for a in getattr(self, kind) if a.at <= t]

    def refusals(self) -> dict[str, int]:
        """Per service, its Health's rejected plus dropped counts over all its keys."""
        with self.lock:
            return {
                name: sum(h.rejected.values()) + sum(h.dropped.values())
                for name, h in self.health.items()
            }

    def close(self) -> None:
        for sub in self._subs:
            sub.close()


def rss_kib(pid: int) -> int | None:
    """The resident set size of process ``pid`` (KiB, from /proc), None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system, s, every thread) process ``pid`` used so far (/proc), None
    if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("0.0.0.0", 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout: float) -> None:
    """Wait until something accepts TCP connections on loopback ``port``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"the router did not listen on port {port} within {timeout:.0f} s")


class LiveStack:
    """A realtime stack of ``scenario``, supervised, that runs one episode at a time.

    Args:
        scenario: the scenario bundle.
        workers: remote rollout worker processes (0: the controller's threads only).
        threads: the controller's local rollout threads (None: all cores).
        external_router: run the router as a child process (``m3p2i serve
            router``, restarted when it dies) instead of in this process.
        bridge_link: run the bridge in this network namespace, joined over its
            veth link to a router that also listens on the link's host address.
        seed: the controller's sampler seed.
        robot: robot namespace.
        start_timeout: seconds to wait for every service's liveliness token.
        paced_states: the recorder takes the paced State stream (``state/paced``, as the
            observer and a follower do) instead of every State.
        controller_args: more options of the controller (``--iterate state``).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        workers: int = 0,
        threads: int | None = None,
        external_router: bool = False,
        bridge_link: NetnsLink | None = None,
        seed: int = 0,
        robot: str = "robot0",
        start_timeout: float = 90.0,
        paced_states: bool = False,
        controller_args: tuple[str, ...] = (),
    ) -> None:
        self.scenario = scenario
        self.robot = robot
        self.rk = keys.RobotKeys(robot)
        self.port = _free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        listen = [self.endpoint]
        hosts: dict[str, ChildHost] = {}
        if bridge_link is not None:
            listen.append(f"tcp/{bridge_link.host_ip}:{self.port}")
            hosts["bridge"] = ChildHost(
                prefix=tuple(bridge_link.exec_argv([])),
                endpoint=f"tcp/{bridge_link.host_ip}:{self.port}",
                listen=f"tcp/{bridge_link.ns_ip}:0",
            )
        self.router: Router | None = None
        self.router_stack: Stack | None = None
        self.stack = Stack(restart=True)
        self.bus: Bus | None = None
        self.recorder: Recorder | None = None
        try:
            if external_router:
                self.router_stack = Stack(restart=True)
                cmd = [sys.executable, "-m", "m3p2i_aip.cli.main", "serve", "router"]
                for ep in listen:
                    cmd += ["--listen", ep]
                if bridge_link is not None:  # the bench's own veth link to the bridge
                    cmd += ["--insecure"]
                self.router_stack.spawn("router", cmd)
                wait_listening(self.port, 30.0)
            else:
                self.router = Router(BusSettings(mode="router", listen=listen)).start()
            quiet = ("--log-level", "WARNING")
            self.config = StackConfig(
                scenario=scenario.name, endpoint=self.endpoint, robot=robot, clock="realtime",
                seed=seed, workers=workers, threads=threads, hosts=hosts,
                extra={**{n: quiet for n in ("bridge", "observer", "aip", "disturbance",
                                             "worker")},
                       "m3p2i": (*quiet, *controller_args)},
            )  # fmt: skip
            for name, cmd in stack_commands(self.config, scenario):
                self.stack.spawn(name, cmd)
            self.bus = open_bus(local_peer_settings(self.endpoint, robot, "bench"))
            wait_for_tokens(self.bus, stack_tokens(self.config), [self.stack], start_timeout)
            self.recorder = Recorder(self.bus, robot, paced=paced_states)
        except BaseException:
            self.close()
            raise

    @property
    def stacks(self) -> list[Stack]:
        """The stack's process groups (the router's too when it is a child)."""
        return [self.stack, *([self.router_stack] if self.router_stack else [])]

    def pids(self) -> dict[str, int]:
        """Every child's process id now, by name."""
        return {name: proc.pid for st in self.stacks for name, proc in st.children}

    def episode(
        self,
        case: str,
        seed: int,
        timeout: float | None = None,
        options: Mapping[str, JsonValue] | None = None,
        *,
        on_state: Callable[[State], None] | None = None,
    ) -> dict[str, Any]:
        """Run one realtime episode to its end; its result (``follow_episode``'s)."""
        assert self.bus is not None
        episode = StackEpisode(
            case, seed, timeout or self.scenario.default_timeout, dict(options or {})
        )
        return follow_episode(
            self.bus, self.robot, self.scenario, episode, stack=self.stack, on_state=on_state
        )

    def cpu_seconds(self) -> dict[str, float]:
        """CPU seconds each service has used so far, by name, and ``up`` for this process
        (the router, the recorder and the episode's follower)."""
        out = {"up": time.process_time()}
        for name, proc in self.stack.children:
            used = cpu_seconds(proc.pid)
            if used is not None:
                out[name] = used
        return out

    def controller_state(self, timeout: float = 0.5) -> ControllerState | None:
        """The controller's ``controller/state`` reply, None without one."""
        assert self.bus is not None
        try:
            return self.bus.get_one(
                self.rk.controller_state, InfoRequest(), ControllerState, timeout=timeout
            )
        except NoReplyError:
            return None

    def robot_speed(self, state: State) -> float:
        """The fastest of the robot's joints in ``state`` (m/s or rad/s)."""
        dofs = list(self.scenario.robot_dofs)
        return float(np.max(np.abs(state.qvel[dofs]))) if dofs else 0.0

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self.stack.close()
        if self.router_stack is not None:
            self.router_stack.close()
        if self.router is not None:
            self.router.close()

    def __enter__(self) -> LiveStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
