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


@dataclass
class _Watch:
    episode: int = -1
    state: State | None = None
    goal_time: float | None = None
    recent: dict[float, State] = field(default_factory=dict)
    pending: deque[Observation] = field(default_factory=deque)
    done: bool = False
    abort: str | None = None
    foreign: int | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Event = field(default_factory=threading.Event)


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
    rk = keys.RobotKeys(robot)
    record = EpisodeRecord(scenario)
    tracker = record.tracker
    factor, done_value = scenario.done
    watch = _Watch()
    # subscribed before the reset, so that the episode's first messages (the
    # plan of t = 0) are not missed: until the reply names the episode they are
    # kept, then replayed in order (the gate serialises the handlers)
    gate = threading.Lock()
    early: list[tuple[Callable[[Any], None], Any]] = []

    def gated(handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(msg: Any) -> None:
            if msg.robot != robot:  # put on our key by another robot's client: not ours
                return
            with gate:
                if watch.episode < 0:
                    early.append((handler, msg))
                    return
                handler(msg)

        return run

    order = StreamOrder()

    def on_state_msg(msg: State) -> None:
        if msg.episode != watch.episode:
            if watch.episode >= 0 and msg.episode > watch.episode and watch.foreign is None:
                watch.foreign = msg.episode  # someone else reset the bridge
                watch.changed.set()
            return
        if order.stale(msg.episode, msg.sim_time, msg.wall_time) is not None:
            return  # replayed or overtaken (the services drop it too)
        if on_state is not None:
            on_state(msg)
        with watch.lock:
            watch.state = msg
            watch.recent[sim_key(msg.sim_time)] = msg
            if len(watch.recent) > 256:
                del watch.recent[min(watch.recent)]
        watch.changed.set()

    def on_obs(msg: Observation) -> None:
        if msg.episode != watch.episode:
            return
        if on_observation is not None:
            on_observation(msg)
        with watch.lock:
            watch.pending.append(msg)
            if msg.values.get(factor) == done_value and not watch.done:
                watch.goal_time = sim_key(msg.sim_time)  # the episode ends at this state
                watch.done = True
        watch.changed.set()

    def on_plan(msg: Plan) -> None:
        if msg.episode != watch.episode:
            return
        specs = [(CostSpec(a.action, dict(a.params)), a.cost) for a in msg.alternatives]
        with watch.lock:
            record.on_plan(msg.sim_time, specs)

    def on_disturbance(msg: Disturbance) -> None:
        with watch.lock:
            tracker.on_disturbance(msg)

    subs = [
        bus.subscribe(rk.state_paced, State, gated(on_state_msg), queue_size=256),
        bus.subscribe(rk.observation, Observation, gated(on_obs), queue_size=256),
        bus.subscribe(rk.plan, Plan, gated(on_plan)),
        bus.subscribe(rk.disturbance, Disturbance, gated(on_disturbance)),
    ]
    try:
        request = ResetRequest(
            scenario=scenario.name, case=episode.case, seed=episode.seed,
            options=dict(episode.options),
        )  # fmt: skip
        reply = bus.get_one(rk.bridge_reset, request, ResetReply, timeout=10.0)
        if not reply.ok:
            raise EpisodeError(f"the bridge refused the reset: {reply.error}")
        with gate:
            watch.episode = reply.episode
            for handler, msg in early:
                handler(msg)
            early.clear()
    except BaseException:
        for sub in subs:
            sub.close()
        raise

    def process(final: bool) -> None:
        """Observations in order, each with the State it was computed from."""
        while True:
            with watch.lock:
                if not watch.pending:
                    return
                obs = watch.pending[0]
                st = watch.recent.get(sim_key(obs.sim_time))
                if st is None:
                    newer = bool(watch.recent) and max(watch.recent) > sim_key(obs.sim_time)
                    if not (newer or final):
                        return  # its State may still come
                    watch.pending.popleft()
                    continue
                watch.pending.popleft()
                tracker.on_observation(st, obs.values)
                why = tracker.abort(st)
                if why is not None and watch.abort is None:
                    watch.abort = why

    hz: list[float] = []
    t_wall = time.monotonic()
    next_status = t_wall
    wall_limit = t_wall + 60.0 + 40.0 * episode.timeout
    try:
        while True:
            watch.changed.wait(0.2)
            watch.changed.clear()
            st = watch.state
            if watch.done or watch.abort is not None:
                break
            if st is not None and st.sim_time >= episode.timeout - 1e-9:
                break
            if stack is not None and stack.failed():
                raise EpisodeError(f"a service is down for good: {', '.join(stack.failed())}")
            if watch.foreign is not None:
                raise EpisodeError(
                    f"the bridge is in episode {watch.foreign}, not in ours ({watch.episode}): "
                    "another client reset it"
                )
            if tracker.wants_shares:
                try:
                    cs = bus.get_one(
                        rk.controller_state, InfoRequest(), ControllerState, timeout=0.5
                    )
                except NoReplyError:
                    cs = None
                if cs is not None and cs.episode == watch.episode:
                    with watch.lock:
                        tracker.on_shares(cs.sim_time, _shares(cs))
            process(final=False)
            now = time.monotonic()
            if now > wall_limit:
                raise EpisodeError(
                    f"the episode did not end within {wall_limit - t_wall:.0f} s of wall time"
                )
            if now >= next_status:
                next_status = now + 1.0
                try:
                    cs = bus.get_one(
                        rk.controller_state, InfoRequest(), ControllerState, timeout=0.5
                    )
                except NoReplyError:
                    cs = None
                if cs is not None and cs.rate_hz > 0:
                    hz.append(cs.rate_hz)
                if status is not None:
                    line = _status_line(scenario, st, cs)
                    restarts = sum(stack.restarts.values()) if stack is not None else 0
                    status(f"{line} restarts={restarts}" if restarts else line)
        doc = _result(scenario, episode, watch, record, hz, process, time.monotonic() - t_wall)
        doc["restarts"] = stack.restarts if stack is not None else {}
        return doc
    finally:
        for s in subs:
            s.close()


def _result(
    scenario: Scenario,
    episode: StackEpisode,
    watch: _Watch,
    record: EpisodeRecord,
    hz: list[float],
    process: Callable[[bool], None],
    wall: float,
) -> dict[str, Any]:
    st = watch.state
    if watch.goal_time is not None:
        # the state that was observed at the goal (it may trail the observation)
        deadline = time.monotonic() + 2.0
        while watch.goal_time not in watch.recent and time.monotonic() < deadline:
            time.sleep(0.02)
        st = watch.recent.get(watch.goal_time)
        if st is None:
            raise EpisodeError(
                f"the state observed at the goal (t={watch.goal_time}) never arrived"
            )
    if st is None:
        raise EpisodeError("no state was received in the episode")
    process(True)
    with watch.lock:
        record.end_at(st.sim_time)
        fields = record.tracker.result(st, st)
        end = "success" if watch.done else watch.abort or "timeout"
        return {
            "scenario": scenario.name,
            "case": episode.case,
            "success": watch.done,
            "time": round(st.sim_time, 4),
            **fields,
            "controller_hz_median": round(float(np.median(hz)), 2) if hz else 0.0,
            "alternatives_seen": list(record.seen),
            "plans": list(record.plans),
            "end": end,
            "config": {
                "case": episode.case,
                "seed": episode.seed,
                "episode": watch.episode,
                "options": dict(episode.options),
                "transport": "zenoh",
                "wall_s": round(wall, 2),
            },
        }
