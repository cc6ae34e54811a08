"""Episodes of the distributed stack for the benchmarks (``--transport zenoh``).

One router in this process and the services as child processes in
lock-step (bridge, observer, m3p2i, disturbance; the AIP only while the
``aip`` skill is benchmarked). For a fixed skill this process publishes the
plan itself, as the AIP would, with the fixed alternatives.
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable

from ..cli.stack import Stack, child_command, local_peer_settings, run_episode, wait_for_tokens
from ..schemas import keys
from ..schemas.messages import Observation, Plan, PlanAlternative, State
from ..services.loop import EpisodeResult
from ..services.runtime import BusSettings, Router, open_bus
from .netutil import free_loopback_endpoint

FIXED = {"push": ("push",), "pull": ("pull",), "multi": ("push", "pull")}


class StackRunner:
    """A running stack that runs one benchmark episode at a time."""

    def __init__(self, delta: float, timeout: float, robot: str = "robot0") -> None:
        self.endpoint = free_loopback_endpoint()
        self.robot = robot
        self.rk = keys.RobotKeys(robot)
        self.timeout = timeout
        self.router = Router(BusSettings(mode="router", listen=[self.endpoint])).start()
        self.stack = Stack()
        self.aip: Stack | None = None
        ep = self.endpoint
        for name, extra in (
            (
                "bridge",
                ["--scenario", "push-pull", "--clock", "lockstep", "--lockstep-wait", "0.5"],
            ),
            ("observer", ["--scenario", "push-pull", "--delta", str(delta)]),
            ("m3p2i", ["--scenario", "push-pull", "--pace", "lockstep", "--no-remote"]),
            ("disturbance", []),
        ):
            self.stack.spawn(
                name, child_command(name, ep, robot, [*extra, "--log-level", "WARNING"])
            )
        self.bus = open_bus(local_peer_settings(ep, robot, "bench"))
        self._wait(
            {self.rk.liveliness(s, "0") for s in ("bridge", "observer", "m3p2i", "disturbance")}
        )
        self._plan_pub = self.bus.publisher(self.rk.plan, Plan)

    def _wait(self, want: set[str], timeout: float = 90.0) -> None:
        stacks = [self.stack] if self.aip is None else [self.stack, self.aip]
        wait_for_tokens(self.bus, want, stacks, timeout)

    def _use_aip(self, on: bool) -> None:
        if on and self.aip is None:
            self.aip = Stack()
            args = ["--scenario", "push-pull", "--log-level", "WARNING"]
            self.aip.spawn("aip", child_command("aip", self.endpoint, self.robot, args))
            self._wait({self.rk.liveliness("aip", "0")})
        elif not on and self.aip is not None:
            self.aip.close()
            self.aip = None

    def prepare(self, skill: str) -> None:
        """Start (or stop) the AIP process as ``skill`` needs, before an episode is timed."""
        self._use_aip(skill == "aip")

    def run(
        self,
        case: str,
        skill: str,
        seed: int,
        *,
        on_state: Callable[[State], None] | None = None,
        on_observation: Callable[[Observation], None] | None = None,
    ) -> EpisodeResult:
        """One lock-step episode of ``case`` with ``skill`` and start ``seed``.

        ``on_state`` / ``on_observation`` see the episode's messages (see
        :func:`~m3p2i_aip.cli.stack.run_episode`).
        """
        self.prepare(skill)
        args = argparse.Namespace(
            scenario="push-pull", case=case, timeout=self.timeout, quiet=True, robot=self.robot,
            clock="lockstep", workers=0, listen=self.endpoint, seed=seed, stick=False,
        )  # fmt: skip
        stop = threading.Event()
        publisher: threading.Thread | None = None
        if skill != "aip":
            publisher = threading.Thread(
                target=self._publish_fixed, args=(skill, stop), daemon=True
            )
            publisher.start()
        try:
            doc = run_episode(
                self.bus, args, seed, self.stack, on_state=on_state, on_observation=on_observation
            )
        finally:
            stop.set()
            if publisher is not None:
                publisher.join(timeout=5)
        return EpisodeResult(
            scenario=doc["scenario"],
            success=doc["success"],
            time=doc["time"],
            pos_error=doc["pos_error"],
            ori_error=doc["ori_error"],
            collisions=doc["collisions"],
            controller_hz_median=doc["controller_hz_median"],
            alternatives_seen=doc["alternatives_seen"],
            config=doc["config"],
            plans=doc["plans"],
        )

    def _publish_fixed(self, skill: str, stop: threading.Event) -> None:
        """Publish the fixed plan for the current episode until ``stop``.

        At once on the first State of each episode (the controller waits for a
        plan of the State's own episode), then every 0.2 s as the AIP would.
        """
        latest: dict[str, State] = {}
        fresh = threading.Event()

        def on_state(st: State) -> None:
            old = latest.get("s")
            latest["s"] = st
            if old is None or old.episode != st.episode:
                fresh.set()

        sub = self.bus.subscribe(self.rk.state, State, on_state, latest_only=True)
        try:
            while not stop.is_set():
                fresh.wait(0.2)
                fresh.clear()
                st = latest.get("s")
                if st is not None and not stop.is_set():
                    self._plan_pub.put(self._fixed_plan(skill, st))
        finally:
            sub.close()

    def _fixed_plan(self, skill: str, st: State) -> Plan:
        goal = [float(x) for x in st.extras["goal"][:2]]
        alts = [
            PlanAlternative(action=a, params={"obj": "box", "goal": goal}, cost=a)
            for a in FIXED[skill]
        ]
        return Plan(
            robot=self.robot,
            episode=st.episode,
            status="action",
            alternatives=alts,
            sim_time=st.sim_time,
        )

    def close(self) -> None:
        self._use_aip(False)
        self.bus.close()
        self.stack.close()
        self.router.close()


__all__ = ["FIXED", "StackRunner"]
