"""The local stack as processes: the command line of each service and the process group.

``m3p2i up`` and the benchmarks that run episodes over the stack share this:
every service is a child process (``m3p2i serve <service>``) that joins an
embedded router as a peer, so the stack on one machine is the same set of
processes as in containers or across hosts. :func:`stack_commands` makes the
command lines of a scenario's stack from a typed :class:`StackConfig`;
:class:`Stack` starts them, reports the dead and stops them all on close.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from ..core.scenario import Scenario
from ..schemas import keys
from .manifest import NODES, STACK
from .runtime.bus import Bus
from .runtime.config import BusSettings

__all__ = [
    "LOCAL_PEER_LISTEN",
    "ChildHost",
    "OFF_PATH_NICE",
    "Stack",
    "StackConfig",
    "StackError",
    "child_command",
    "local_peer_settings",
    "skipped_tokens",
    "stack_commands",
    "stack_tokens",
    "wait_for_tokens",
]

log = logging.getLogger("m3p2i.launcher")


class StackError(RuntimeError):
    """The stack could not be started or kept up (the message says which services)."""


#: Where a local service listens as a peer: an ephemeral loopback port.
LOCAL_PEER_LISTEN = "tcp/127.0.0.1:0"
#: Niceness of the local services off the control path (the bridge waits only
#: for the controller's command; observations and plans may trail a step).
OFF_PATH_NICE = 10


def _peer_flags(endpoint: str) -> list[str]:
    """Bus flags of a local child: a peer that joins through the router at ``endpoint``.

    The router tells the peers about each other (gossip scouting) and they
    connect directly on loopback, so a message between two local services
    takes one hop instead of two through the router; services elsewhere
    (a robot's bridge, ``zenoh-cli``) still reach everything through the router.
    """
    return ["--mode", "peer", "--connect", endpoint, "--listen", LOCAL_PEER_LISTEN]


def local_peer_settings(endpoint: str, robot: str, service_id: str) -> BusSettings:
    """Bus settings of a session in the router's own process (``m3p2i up``, benchmarks).

    A peer like the local children (see :func:`_peer_flags`): they send it the
    States, Observations, Plans and Commands it follows directly, instead of
    through the router, which as a client's only link would receive and
    forward each of them again (its CPU, in this process, at the start of
    every control step, when the controller's rollouts need the cores).
    """
    return BusSettings(
        mode="peer",
        connect=[endpoint],
        listen=[LOCAL_PEER_LISTEN],
        robot=robot,
        service_id=service_id,
    )


@dataclass(frozen=True)
class ChildHost:
    """Where a service of the stack runs when not as a plain local process.

    prefix: the command that runs it there (e.g. ``ip netns exec <ns>``: a robot's
    computer across a link, see ``bench/netns.py``); endpoint: the router's
    endpoint as seen from there; listen: its own listen endpoint, one the other
    peers can reach (``tcp/<its address>:0``).
    """

    prefix: tuple[str, ...]
    endpoint: str
    listen: str


def child_command(
    service: str,
    endpoint: str,
    robot: str,
    extra: Sequence[str],
    host: ChildHost | None = None,
) -> list[str]:
    """The command line of one service process.

    A local peer (see :func:`_peer_flags`), or one on ``host``; the services
    off the control path (the manifest's ``off_path``) run at niceness
    :data:`OFF_PATH_NICE`, so that on a machine with fewer cores than busy
    threads the bridge and the controller (whose rollout threads take every
    core) are scheduled first.
    """
    spec = NODES.get(service)
    off_path = spec is not None and spec.off_path
    nice = ["--nice", str(OFF_PATH_NICE)] if off_path else []
    # `nice -n` too: the process is niced from its first instruction, so its start (a
    # second of imports, again at every restart) does not take a core from the controller
    nice_prefix = ["nice", "-n", str(OFF_PATH_NICE)] if off_path else []
    peer = _peer_flags(endpoint)
    if host is not None:
        peer = ["--mode", "peer", "--connect", host.endpoint, "--listen", host.listen]
    return [
        *nice_prefix,
        *(host.prefix if host is not None else ()),
        sys.executable,
        "-m",
        "m3p2i_aip.cli.main",
        "serve",
        service,
        *peer,
        "--robot",
        robot,
        *nice,
        *extra,
    ]


@dataclass(frozen=True)
class StackConfig:
    """What a local stack runs.

    clock: ``lockstep`` (the bridge waits for each command) or ``realtime``;
    seed: the controller's sampler seed; workers: remote rollout worker
    processes (0: the controller's local threads only); threads: the
    controller's local rollout threads (None: all cores); scenario_config:
    JSON overrides of the scenario's config for the controller and its
    workers; observer: the observer's threshold flags (``--delta 0.1``);
    predict: the controller's latency prediction (None: the scenario's);
    skip: services not started here (they join from elsewhere); extra:
    more arguments per service; hosts: services that run elsewhere than as
    local processes (a bridge in its own network namespace).
    """

    scenario: str
    endpoint: str
    robot: str = "robot0"
    clock: Literal["lockstep", "realtime"] = "lockstep"
    seed: int = 0
    workers: int = 0
    threads: int | None = None
    scenario_config: str | None = None
    observer: tuple[str, ...] = ()
    predict: bool | None = None
    skip: tuple[str, ...] = ()
    extra: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    hosts: Mapping[str, ChildHost] = field(default_factory=dict)


def stack_commands(config: StackConfig, scenario: Scenario) -> list[tuple[str, list[str]]]:
    """``(name, command line)`` of every service of the stack, workers last.

    In lock-step a scenario with ``lockstep_plan_sync`` has the controller wait
    for the plan of each State's observation (the AIP answers every one), so that
    a lock-step episode repeats the in-process one.
    """
    lock = config.clock == "lockstep"
    sync = lock and scenario.lockstep_plan_sync
    sc = ["--scenario", config.scenario]
    args: dict[str, list[str]] = {
        "bridge": [*sc, "--clock", config.clock, "--lockstep-wait", "0.5"],
        "observer": [*sc, *config.observer],
        "aip": [*sc, *(["--every-observation"] if sync else [])],
        "disturbance": [*sc],
    }
    ctrl = [*sc, "--pace", config.clock, "--seed", str(config.seed)]
    ctrl += ["--plan-sync"] if sync else []
    ctrl += ["--remote"] if config.workers > 0 else ["--no-remote"]
    if config.threads is not None:
        ctrl += ["--threads", str(config.threads)]
    if config.scenario_config is not None:
        ctrl += ["--scenario-config", config.scenario_config]
    if config.predict is not None:
        ctrl += ["--predict" if config.predict else "--no-predict"]
    args["m3p2i"] = ctrl
    out: list[tuple[str, list[str]]] = []
    for name in STACK:
        if name in config.skip:
            continue
        extra = [*args.get(name, []), *config.extra.get(name, ())]
        host = config.hosts.get(name)
        out.append((name, child_command(name, config.endpoint, config.robot, extra, host)))
    out.extend(
        (
            f"worker{i}",
            child_command(
                "worker", config.endpoint, config.robot,
                ["--id", f"w{i}", "--threads", "1", *config.extra.get("worker", ())],
            ),
        )
        for i in range(config.workers)
    )  # fmt: skip
    return out


def stack_tokens(config: StackConfig) -> set[str]:
    """The liveliness tokens of the services :func:`stack_commands` starts."""
    rk = keys.RobotKeys(config.robot)
    want = {rk.liveliness(s, "0") for s in STACK if s not in config.skip}
    want |= {keys.worker_liveliness("default", f"w{i}") for i in range(config.workers)}
    return want


def skipped_tokens(config: StackConfig) -> set[str]:
    """The liveliness tokens of the services that ``config`` skips (they join from
    elsewhere: a robot's bridge), of instance id 0 (the default)."""
    rk = keys.RobotKeys(config.robot)
    return {rk.liveliness(s, "0") for s in config.skip}


@dataclass
class _Child:
    name: str
    cmd: list[str]
    proc: subprocess.Popen[bytes]
    restarts: int = 0
    next_try: float = 0.0  # monotonic s before which it is not restarted again
    backoff: float = 0.2
    given_up: bool = False
    exits: list[int] = field(default_factory=list)


class Stack:
    """The child processes of one stack; supervises them and stops them all on close.

    With ``restart`` (``m3p2i up``'s default) a child that exits or is killed is
    started again with the same command line, after a backoff that doubles from
    0.2 s to 8 s, at most ``max_restarts`` times per service; each restart is
    counted (``restarts``) and logged. :meth:`failed` lists the children that are
    down for good (exited without restart, or out of restarts); :meth:`dead` lists
    every child down at the moment (a restarting one included).
    """

    def __init__(self, *, restart: bool = False, max_restarts: int = 5) -> None:
        self.restart = restart
        self.max_restarts = max_restarts
        self._children: list[_Child] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.events: list[str] = []

    @property
    def children(self) -> list[tuple[str, subprocess.Popen[bytes]]]:
        with self._lock:
            return [(c.name, c.proc) for c in self._children]

    def _popen(self, cmd: list[str]) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            cmd, env=dict(os.environ), stdin=subprocess.DEVNULL, start_new_session=True
        )

    def spawn(self, name: str, cmd: list[str]) -> None:
        proc = self._popen(cmd)
        with self._lock:
            self._children.append(_Child(name, cmd, proc))
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(cmd))
        if self.restart and self._thread is None:
            self._thread = threading.Thread(
                target=self._supervise, name="stack:supervisor", daemon=True
            )
            self._thread.start()

    def pid(self, name: str) -> int | None:
        """The process id of child ``name`` now (None if it has none)."""
        with self._lock:
            return next((c.proc.pid for c in self._children if c.name == name), None)

    @property
    def restarts(self) -> dict[str, int]:
        """Restarts so far, per service that had any."""
        with self._lock:
            return {c.name: c.restarts for c in self._children if c.restarts}

    def _supervise(self) -> None:
        while not self._stop.wait(0.1):
            now = time.monotonic()
            with self._lock:
                for child in self._children:
                    code = child.proc.poll()
                    if code is None or child.given_up or self._stop.is_set():
                        continue
                    if child.next_try == 0.0:  # just found dead: schedule the restart
                        child.exits.append(code)
                        if child.restarts >= self.max_restarts:
                            child.given_up = True
                            msg = f"{child.name} exited ({code}) and is out of restarts"
                            self.events.append(msg)
                            log.error("%s", msg)
                            continue
                        child.next_try = now + child.backoff
                        log.warning(
                            "%s exited (%d): restarting in %.1f s", child.name, code, child.backoff
                        )
                        continue
                    if now < child.next_try:
                        continue
                    child.proc = self._popen(child.cmd)
                    child.restarts += 1
                    child.backoff = min(child.backoff * 2, 8.0)
                    child.next_try = 0.0
                    msg = (
                        f"restarted {child.name} (exit {child.exits[-1]}; restart {child.restarts})"
                    )
                    self.events.append(msg)
                    log.warning("%s, pid %d", msg, child.proc.pid)

    def dead(self) -> list[str]:
        """Every child down right now (restarting ones too)."""
        with self._lock:
            return [
                f"{c.name} (exit {c.proc.returncode})"
                for c in self._children
                if c.proc.poll() is not None
            ]

    def failed(self) -> list[str]:
        """The children down for good: without restarts, any dead one; with them, the
        ones out of restarts."""
        with self._lock:
            return [
                f"{c.name} (exit {c.proc.returncode})"
                for c in self._children
                if c.proc.poll() is not None and (not self.restart or c.given_up)
            ]

    def close(self, grace: float = 5.0) -> None:
        """Stop every child (SIGTERM, then SIGKILL after ``grace`` s): the bridge first,
        so that an orderly stop holds the robot before its controller goes (and the
        bridge does not report a controller lost), then the rest together."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            children = list(self._children)
            self._children.clear()
        first = [c for c in children if c.name == "bridge"]
        self._terminate(first, grace)
        self._terminate([c for c in children if c not in first], grace)

    @staticmethod
    def _terminate(children: Sequence[_Child], grace: float) -> None:
        for c in children:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for c in children:
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s; killing it", c.name, grace)
                c.proc.kill()
                c.proc.wait(timeout=5)


def wait_for_tokens(bus: Bus, want: set[str], stacks: Sequence[Stack], timeout: float) -> None:
    """Wait until every liveliness token in ``want`` is alive; fail early if a child died."""
    deadline = time.monotonic() + timeout
    while True:
        alive = set(bus.liveliness(keys.liveliness_all(), timeout=1.0))
        missing = sorted(want - alive)
        if not missing:
            return
        dead = [d for st in stacks for d in st.failed()]
        if dead:
            raise StackError(f"services exited during start: {', '.join(dead)}")
        if time.monotonic() > deadline:
            raise StackError(f"services not up after {timeout:.0f} s: {', '.join(missing)}")
        time.sleep(0.2)
