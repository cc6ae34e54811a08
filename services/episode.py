"""Following one episode of a running stack over the bus, to its result.

:func:`follow_episode` resets the bridge for a case, seed and episode options
and follows the episode's States, Observations, Plans and Disturbances until
the scenario's ``done`` observation, the tracker's abort, or the timeout (sim
seconds). The scenario's tracker makes the result fields, fed as in one
process (``services.loop``): each Observation with the State it was computed
from, the controller's weight shares (queried from ``controller/state`` while
the tracker wants them), the plans and the disturbances. ``m3p2i up`` and the
benchmarks over the stack use it; a status line goes to ``status`` once a
second of wall time.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import JsonValue

from ..core.scenario import Scenario
from ..core.types import CostSpec
from ..schemas import keys
from ..schemas.messages import (
    ControllerState,
    Disturbance,
    InfoRequest,
    Observation,
    Plan,
    ResetReply,
    ResetRequest,
    State,
)
from .episode_record import EpisodeRecord
from .launcher import Stack
from .runtime.bus import Bus, NoReplyError
from .runtime.order import StreamOrder

__all__ = ["EpisodeError", "StackEpisode", "follow_episode", "sim_key"]


class EpisodeError(RuntimeError):
    """The episode could not be run or followed (the reset refused, a service died, ...)."""


def sim_key(sim_time: float) -> float:
    """The key of a sim time in the maps of states (rounded to 1 us)."""
    return round(sim_time, 6)


@dataclass(frozen=True)
class StackEpisode:
    """One episode to run: case, seed, timeout (sim s) and the scenario's episode options."""

    case: str
    seed: int
    timeout: float
    options: Mapping[str, JsonValue] = field(default_factory=dict)


def _shares(cs: ControllerState) -> dict[str, float]:
    return {
        CostSpec(a.action, dict(a.params)).key: float(w)
        for a, w in zip(cs.alternatives, cs.weight_shares, strict=False)
    }


def _status_line(scenario: Scenario, st: State | None, cs: ControllerState | None) -> str:
    if st is None:
        return "waiting for the first state ..."
    plan, shares, rate = "-", "", 0.0
    if cs is not None:
        plan = ",".join(a.action for a in cs.alternatives) or "-"
        shares = " ".join(
            f"{a.action}={w:.2f}" for a, w in zip(cs.alternatives, cs.weight_shares, strict=False)
        )
        rate = cs.rate_hz
    return (
        f"t={st.sim_time:6.2f}s plan=[{plan}] share[{shares}] {scenario.status(st)} "
        f"controller={rate:.1f} Hz"
    )


def follow_episode(
    bus: Bus,
    robot: str,
    scenario: Scenario,
    episode: StackEpisode,
    *,
    stack: Stack | None = None,
    on_state: Callable[[State], None] | None = None,
    on_observation: Callable[[Observation], None] | None = None,
    status: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Reset the bridge for ``episode`` and follow it to its end; return the result.

    The States are the paced stream's (``state/paced``: those the observer observes);
    ``on_state`` / ``on_observation`` also see every one of them / every Observation of the
    episode (on the subscriptions' threads), so that a benchmark measures
    through the same subscriptions instead of adding its own. Raises
    :class:`EpisodeError` when the reset is refused, a service of ``stack`` dies
    or the episode does not end within its wall-time allowance.
    """
    follower = _Follower(bus, robot, scenario, on_state, on_observation)
    follower.reset(episode)
    try:
        t_wall = time.monotonic()
        hz = follower.follow(episode, stack, status)
        doc = follower.result(episode, hz, time.monotonic() - t_wall)
        doc["restarts"] = stack.restarts if stack is not None else {}
        return doc
    finally:
        follower.close()


class _Follower:
    """One episode's messages, gathered on the subscriptions' threads (under ``lock``)
    and matched in order: each Observation with the State it was computed from goes to
    the episode's :class:`EpisodeRecord`."""

    def __init__(
        self,
        bus: Bus,
        robot: str,
        scenario: Scenario,
        on_state: Callable[[State], None] | None,
        on_observation: Callable[[Observation], None] | None,
    ) -> None:
        self.bus, self.robot, self.scenario = bus, robot, scenario
        self.keys = keys.RobotKeys(robot)
        self.record = EpisodeRecord(scenario)
        self.on_state, self.on_observation = on_state, on_observation
        self.episode = -1  # until the reset's reply names it
        self.state: State | None = None  # the newest
        self.recent: dict[float, State] = {}  # by sim_key, the last 256
        self.pending: deque[Observation] = deque()  # not matched with their State yet
        self.goal_time: float | None = None  # sim_key of the first done observation
        self.foreign: int | None = None  # an episode someone else reset the bridge to
        self.lock = threading.Lock()
        self.changed = threading.Event()
        self.order = StreamOrder()
        # subscribed before the reset, so that the episode's first messages (the plan
        # of t = 0) are not missed: until the reply names the episode they are kept,
        # then replayed in order (the gate serialises the handlers)
        self.gate = threading.Lock()
        self.early: list[tuple[Callable[[Any], None], Any]] = []
        rk = self.keys
        self.subs = [
            bus.subscribe(rk.state_paced, State, self._gated(self._on_state), queue_size=256),
            bus.subscribe(rk.observation, Observation, self._gated(self._on_obs), queue_size=256),
            bus.subscribe(rk.plan, Plan, self._gated(self._on_plan)),
            bus.subscribe(rk.disturbance, Disturbance, self._gated(self._on_disturbance)),
        ]

    def close(self) -> None:
        for sub in self.subs:
            sub.close()

    # -- the subscriptions' handlers ---------------------------------------------------
    def _gated(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(msg: Any) -> None:
            if msg.robot != self.robot:  # put on our key by another robot's client
                return
            with self.gate:
                if self.episode < 0:
                    self.early.append((handler, msg))
                    return
                handler(msg)

        return run

    def _on_state(self, msg: State) -> None:
        if msg.episode != self.episode:
            if self.episode >= 0 and msg.episode > self.episode and self.foreign is None:
                self.foreign = msg.episode  # someone else reset the bridge
                self.changed.set()
            return
        if self.order.stale(msg.episode, msg.sim_time, msg.wall_time) is not None:
            return  # replayed or overtaken (the services drop it too)
        if self.on_state is not None:
            self.on_state(msg)
        with self.lock:
            self.state = msg
            self.recent[sim_key(msg.sim_time)] = msg
            if len(self.recent) > 256:
                del self.recent[min(self.recent)]
        self.changed.set()

    def _on_obs(self, msg: Observation) -> None:
        if msg.episode != self.episode:
            return
        if self.on_observation is not None:
            self.on_observation(msg)
        factor, done_value = self.scenario.done
        with self.lock:
            self.pending.append(msg)
            if msg.values.get(factor) == done_value and self.goal_time is None:
                self.goal_time = sim_key(msg.sim_time)  # the episode ends at this state
        self.changed.set()

    def _on_plan(self, msg: Plan) -> None:
        if msg.episode != self.episode:
            return
        specs = [(CostSpec(a.action, dict(a.params)), a.cost) for a in msg.alternatives]
        with self.lock:
            self.record.on_plan(msg.sim_time, specs)

    def _on_disturbance(self, msg: Disturbance) -> None:
        with self.lock:
            self.record.tracker.on_disturbance(msg)

    # -- the episode -------------------------------------------------------------------
    def reset(self, episode: StackEpisode) -> None:
        """Ask the bridge for ``episode``; the messages that came before its reply are
        replayed. Closes the subscriptions and raises when it refuses."""
        try:
            request = ResetRequest(
                scenario=self.scenario.name, case=episode.case, seed=episode.seed,
                options=dict(episode.options),
            )  # fmt: skip
            reply = self.bus.get_one(self.keys.bridge_reset, request, ResetReply, timeout=10.0)
            if not reply.ok:
                raise EpisodeError(f"the bridge refused the reset: {reply.error}")
            with self.gate:
                self.episode = reply.episode
                for handler, msg in self.early:
                    handler(msg)
                self.early.clear()
        except BaseException:
            self.close()
            raise

    def _match(self, final: bool) -> None:
        """Observations in order, each with the State it was computed from, to the record
        (``final``: those whose State never came are dropped)."""
        while True:
            with self.lock:
                if not self.pending:
                    return
                obs = self.pending[0]
                st = self.recent.get(sim_key(obs.sim_time))
                if st is None:
                    newer = bool(self.recent) and max(self.recent) > sim_key(obs.sim_time)
                    if not (newer or final):
                        return  # its State may still come
                    self.pending.popleft()
                    continue
                self.pending.popleft()
                self.record.observe(st, obs.values)

    def _controller(self) -> ControllerState | None:
        try:
            cs = self.bus.get_one(
                self.keys.controller_state, InfoRequest(), ControllerState, timeout=0.5
            )
        except NoReplyError:
            return None
        return cs if cs.episode == self.episode else None

    def follow(
        self, episode: StackEpisode, stack: Stack | None, status: Callable[[str], None] | None
    ) -> list[float]:
        """Until the done observation, the record's end or the timeout (sim s); returns
        the controller's rate (Hz) sampled once a second."""
        hz: list[float] = []
        t_wall = time.monotonic()
        next_status = t_wall
        wall_limit = t_wall + 60.0 + 40.0 * episode.timeout
        while True:
            self.changed.wait(0.2)
            self.changed.clear()
            st = self.state
            if self.goal_time is not None or self.record.ended:
                return hz
            if st is not None and st.sim_time >= episode.timeout - 1e-9:
                return hz
            if stack is not None and stack.failed():
                raise EpisodeError(f"a service is down for good: {', '.join(stack.failed())}")
            if self.foreign is not None:
                raise EpisodeError(
                    f"the bridge is in episode {self.foreign}, not in ours ({self.episode}): "
                    "another client reset it"
                )
            if self.record.tracker.wants_shares:
                cs = self._controller()
                if cs is not None:
                    with self.lock:
                        self.record.tracker.on_shares(cs.sim_time, _shares(cs))
            self._match(final=False)
            now = time.monotonic()
            if now > wall_limit:
                raise EpisodeError(
                    f"the episode did not end within {wall_limit - t_wall:.0f} s of wall time"
                )
            if now >= next_status:
                next_status = now + 1.0
                cs = self._controller()
                if cs is not None and cs.rate_hz > 0:
                    hz.append(cs.rate_hz)
                if status is not None:
                    line = _status_line(self.scenario, st, cs)
                    restarts = sum(stack.restarts.values()) if stack is not None else 0
                    status(f"{line} restarts={restarts}" if restarts else line)

    def result(self, episode: StackEpisode, hz: list[float], wall: float) -> dict[str, Any]:
        """The result document (the in-process loop's fields, and how it ran)."""
        if self.goal_time is not None:
            # the state that was observed at the goal (it may trail the observation)
            deadline = time.monotonic() + 2.0
            while self.goal_time not in self.recent and time.monotonic() < deadline:
                time.sleep(0.02)
            if self.goal_time not in self.recent:
                raise EpisodeError(
                    f"the state observed at the goal (t={self.goal_time}) never arrived"
                )
        self._match(final=True)
        record = self.record
        with self.lock:
            st = record.end_state or self.state
            if st is None:
                raise EpisodeError("no state was received in the episode")
            record.end_at(st.sim_time)
            fields = record.tracker.result(st, st)
            return {
                "scenario": self.scenario.name,
                "case": episode.case,
                "success": record.success,
                "time": round(st.sim_time, 4),
                **fields,
                "controller_hz_median": round(float(np.median(hz)), 2) if hz else 0.0,
                "alternatives_seen": list(record.seen),
                "plans": list(record.plans),
                "end": record.end,
                "config": {
                    "case": episode.case,
                    "seed": episode.seed,
                    "episode": self.episode,
                    "options": dict(episode.options),
                    "transport": "zenoh",
                    "wall_s": round(wall, 2),
                },
            }
