"""``m3p2i up``: the whole stack as local processes around an embedded router.

The router runs inside this process, listening on ``--listen`` (default
tcp/127.0.0.1:7447, multicast off); every service is a child process
(``m3p2i serve <service> --mode client --connect <endpoint>``), so the stack
on one machine is the same set of processes as in containers or across
hosts. This process then joins as a local peer too (see
:func:`local_peer_settings`): it resets the bridge for each episode, follows
states and observations, prints a status line and, with ``--until-done``,
exits after one episode with its result. Every child is
stopped on exit, Ctrl-C or SIGTERM.

Scenarios: ``push-pull`` and ``pick-place``; what differs between them (cases,
defaults, the observation that ends an episode, status line, result fields)
is in :mod:`.stack_views`.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from ..schemas import keys
from ..schemas.messages import (
    ControllerState,
    InfoRequest,
    Observation,
    Plan,
    ResetReply,
    ResetRequest,
    State,
)
from ..services.runtime import BusSettings, NoReplyError, Router, open_bus
from .errors import UsageError
from .output import write_json
from .stack_views import VIEWS, EpisodeView, make_view, sim_key

log = logging.getLogger("m3p2i.up")

SERVICES = ("bridge", "observer", "aip", "m3p2i", "disturbance")


def add_up_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario name: push-pull | pick-place")
    p.add_argument(
        "--case",
        default=None,
        help="push-pull: middle-corner|corner-corner (corner-corner); "
        "pick-place: vanilla|reactive|shelf|table (vanilla)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="endpoint of the embedded router")
    p.add_argument("--robot", default="robot0", help="robot namespace")
    p.add_argument("--until-done", action="store_true", help="exit after one episode")
    p.add_argument("--json", type=Path, help="write the (last) episode result here")
    p.add_argument("--workers", type=int, default=0, help="remote rollout worker processes")
    p.add_argument("--clock", default="lockstep", choices=["lockstep", "realtime"])
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="episode timeout, sim seconds (push-pull 60, pick-place 20)",
    )
    p.add_argument(
        "--episodes", type=int, default=0, help="stop after N episodes (0: until Ctrl-C)"
    )
    p.add_argument("--threads", type=int, default=None, help="controller's local rollout threads")
    p.add_argument(
        "--scenario-config",
        default=None,
        help="JSON overrides of the scenario's config for the controller (and its workers), "
        'e.g. \'{"sampling": {"fine_samples": 40}}\'',
    )
    p.add_argument(
        "--stick",
        action="store_true",
        help="pick-place: every episode moves the stick across the table once "
        "(as `m3p2i run pick-place --stick`)",
    )
    p.add_argument(
        "--predict",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="realtime: the controller plans from the State predicted at the time its "
        "command takes effect (default: the scenario's; pick-place on, push-pull off)",
    )
    p.add_argument("--start-timeout", type=float, default=60.0, help="seconds to wait for services")
    p.add_argument(
        "--skip",
        action="append",
        default=[],
        metavar="SERVICE",
        help="do not start SERVICE here (it joins from elsewhere, e.g. a robot's bridge)",
    )
    p.add_argument("--quiet", action="store_true")


@dataclass
class EpisodeWatch:
    """What the stack reported during one episode (filled by subscribers)."""

    episode: int = -1
    state: State | None = None
    goal_time: float | None = None
    recent: dict[float, State] = field(default_factory=dict)
    goal_reached: bool = False
    plans: list[dict[str, Any]] = field(default_factory=list)
    last_plan_keys: tuple[str, ...] = ()
    seen: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Event = field(default_factory=threading.Event)


#: Where a local service listens as a peer: an ephemeral loopback port.
LOCAL_PEER_LISTEN = "tcp/127.0.0.1:0"
#: Niceness of the local services off the control path (the bridge waits only
#: for the controller's command; observations and plans may trail a step).
OFF_PATH_NICE = 10
OFF_PATH = ("observer", "aip", "disturbance")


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


def child_command(service: str, endpoint: str, robot: str, extra: Sequence[str]) -> list[str]:
    """The command line of one service process.

    A local peer (see :func:`_peer_flags`); the services of :data:`OFF_PATH`
    run at niceness :data:`OFF_PATH_NICE`, so that on a machine with fewer
    cores than busy threads the bridge and the controller (whose rollout
    threads take every core) are scheduled first.
    """
    nice = ["--nice", str(OFF_PATH_NICE)] if service in OFF_PATH else []
    return [
        sys.executable,
        "-m",
        "m3p2i_aip.cli.main",
        "serve",
        service,
        *_peer_flags(endpoint),
        "--robot",
        robot,
        *nice,
        *extra,
    ]


class Stack:
    """The child processes of one stack; stops them all on close."""

    def __init__(self) -> None:
        self.children: list[tuple[str, subprocess.Popen[bytes]]] = []

    def spawn(self, name: str, cmd: list[str]) -> None:
        env = dict(os.environ)
        proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, start_new_session=True)
        self.children.append((name, proc))
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(cmd))

    def dead(self) -> list[str]:
        return [f"{n} (exit {p.returncode})" for n, p in self.children if p.poll() is not None]

    def close(self, grace: float = 5.0) -> None:
        for _, p in self.children:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for name, p in self.children:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s; killing it", name, grace)
                p.kill()
                p.wait(timeout=5)
        self.children.clear()


def _robot_keys(robot: str) -> keys.RobotKeys:
    try:
        return keys.RobotKeys(robot)
    except ValueError as err:
        raise UsageError("robot", str(err)) from None


def _validate(args: argparse.Namespace) -> EpisodeView:
    """Check the options and fill the scenario's defaults; return the scenario's view."""
    if args.scenario not in VIEWS:
        raise UsageError(
            "scenario", f"unknown scenario {args.scenario!r}; known: {', '.join(sorted(VIEWS))}"
        )
    view = make_view(args.scenario)
    if args.case is None:
        args.case = view.default_case
    if args.timeout is None:
        args.timeout = view.default_timeout
    if args.case not in view.cases:
        raise UsageError(
            "case",
            f"unknown {args.scenario} case {args.case!r}; known: {', '.join(view.cases)}",
        )
    if args.workers < 0:
        raise UsageError("workers", "must be >= 0")
    if args.seed < 0:
        raise UsageError("seed", "must be >= 0")
    if not args.timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    if args.threads is not None and args.threads < 0:
        raise UsageError("threads", "must be >= 0")
    if args.episodes < 0:
        raise UsageError("episodes", "must be >= 0")
    from ..services.nodes import NodeOptionError as BridgeOptionError
    from ..services.nodes import check_stick

    try:
        check_stick(args.scenario, args.stick)
    except BridgeOptionError as exc:
        raise UsageError("stick", str(exc).removeprefix("--stick: ")) from None
    if args.scenario_config is not None:
        from ..services.controller_nodes import NodeOptionError, configured_scenario

        try:
            configured_scenario(args.scenario, args.scenario_config)
        except NodeOptionError as exc:
            msg = str(exc).removeprefix("--scenario-config: ")
            raise UsageError("scenario-config", msg) from None
    for name in args.skip:
        if name not in SERVICES:
            raise UsageError("skip", f"unknown service {name!r}; known: {', '.join(SERVICES)}")
    if not args.listen.startswith(("tcp/", "tls/", "udp/", "quic/")):
        raise UsageError(
            "listen", f"expected an endpoint like tcp/127.0.0.1:7447, got {args.listen!r}"
        )
    return view


def _children(args: argparse.Namespace, view: EpisodeView) -> list[tuple[str, list[str]]]:
    ep, robot = args.listen, args.robot
    lock = args.clock == "lockstep"
    sc = ["--scenario", args.scenario]

    def extra(service: str) -> list[str]:
        return view.child_args(service, args.seed, args.clock)

    bridge = [*sc, "--clock", args.clock, "--lockstep-wait", "0.5", *extra("bridge")]
    if args.stick:
        bridge.append("--stick")
    disturbance = [*sc] if args.scenario != "push-pull" else []
    out = [
        ("bridge", child_command("bridge", ep, robot, bridge)),
        ("observer", child_command("observer", ep, robot, [*sc, *extra("observer")])),
        ("aip", child_command("aip", ep, robot, [*sc, *extra("aip")])),
        (
            "disturbance",
            child_command("disturbance", ep, robot, [*disturbance, *extra("disturbance")]),
        ),
    ]
    ctrl = [*sc, "--pace", "lockstep" if lock else "realtime", *extra("m3p2i")]
    ctrl += ["--remote"] if args.workers > 0 else ["--no-remote"]
    if args.threads is not None:
        ctrl += ["--threads", str(args.threads)]
    if args.scenario_config is not None:
        ctrl += ["--scenario-config", args.scenario_config]
    if args.predict is not None:
        ctrl += ["--predict" if args.predict else "--no-predict"]
    out.append(("m3p2i", child_command("m3p2i", ep, robot, ctrl)))
    out.extend(
        (f"worker{i}", child_command("worker", ep, robot, ["--id", f"w{i}", "--threads", "1"]))
        for i in range(args.workers)
    )
    return out


def wait_for_tokens(bus: Any, want: set[str], stacks: Sequence[Stack], timeout: float) -> None:
    """Wait until every liveliness token in ``want`` is alive; fail early if a child died."""
    deadline = time.monotonic() + timeout
    while True:
        alive = set(bus.liveliness(keys.liveliness_all(), timeout=1.0))
        missing = sorted(want - alive)
        if not missing:
            return
        dead = [d for st in stacks for d in st.dead()]
        if dead:
            raise RuntimeError(f"services exited during start: {', '.join(dead)}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"services not up after {timeout:.0f} s: {', '.join(missing)}")
        time.sleep(0.2)


def _wait_for_services(bus: Any, args: argparse.Namespace, stack: Stack) -> None:
    rk = _robot_keys(args.robot)
    want = {rk.liveliness(s, "0") for s in SERVICES}
    want |= {keys.worker_liveliness("default", f"w{i}") for i in range(args.workers)}
    wait_for_tokens(bus, want, [stack], args.start_timeout)


def _result(
    args: argparse.Namespace,
    watch: EpisodeWatch,
    view: EpisodeView,
    hz: list[float],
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
            raise RuntimeError(
                f"the state observed at the goal (t={watch.goal_time}) never arrived"
            )
    if st is None:
        raise RuntimeError("no state was received in the episode")
    with watch.lock:
        recent = dict(watch.recent)
    head: dict[str, Any] = {"scenario": args.scenario}
    if args.scenario != "push-pull":
        head["case"] = args.case
    return {
        **head,
        "success": watch.goal_reached,
        "time": round(st.sim_time, 4),
        **view.result(st, recent),
        "controller_hz_median": round(float(np.median(hz)), 2) if hz else 0.0,
        "alternatives_seen": list(watch.seen),
        "plans": list(watch.plans),
        "config": {
            "case": args.case,
            "seed": watch_seed(args),
            "clock": args.clock,
            "stick": args.stick,
            "workers": args.workers,
            "endpoint": args.listen,
            "transport": "zenoh",
            "wall_s": round(wall, 2),
        },
    }


def watch_seed(args: argparse.Namespace) -> int:
    return int(getattr(args, "_current_seed", args.seed))


def run_episode(
    bus: Any,
    args: argparse.Namespace,
    seed: int,
    stack: Stack | None,
    *,
    on_state: Callable[[State], None] | None = None,
    on_observation: Callable[[Observation], None] | None = None,
) -> dict[str, Any]:
    """Reset the bridge for (case, seed) and follow the episode to its end.

    The episode ends on the scenario's success observation (``goal == 0``,
    ``placed == 0``; see :mod:`.stack_views`) or at ``args.timeout`` s of sim time.
    ``on_state`` / ``on_observation`` also see every State / Observation of
    the episode (on the subscriptions' threads), so that a benchmark measures
    through the same subscriptions instead of adding its own.
    """
    rk = _robot_keys(args.robot)
    view = make_view(args.scenario)
    done_factor, done_value = view.done
    args._current_seed = seed
    watch = EpisodeWatch()
    # subscribed before the reset, so that the episode's first messages (the
    # plan of t = 0) are not missed: until the reply names the episode they are
    # kept, then replayed in order (the gate serialises the handlers)
    gate = threading.Lock()
    early: list[tuple[Callable[[Any], None], Any]] = []

    def gated(handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(msg: Any) -> None:
            with gate:
                if watch.episode < 0:
                    early.append((handler, msg))
                    return
                handler(msg)

        return run

    def on_state_msg(msg: State) -> None:
        if msg.episode == watch.episode:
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
        view.on_observation(msg)
        if msg.values.get(done_factor) == done_value and not watch.goal_reached:
            watch.goal_time = sim_key(msg.sim_time)  # the episode ends at this state
            watch.goal_reached = True
            watch.changed.set()

    def on_plan(msg: Plan) -> None:
        if msg.episode != watch.episode:
            return
        view.on_plan(msg)
        ks = tuple(f"{a.action}({a.params})" for a in msg.alternatives)
        with watch.lock:
            if ks != watch.last_plan_keys:
                watch.last_plan_keys = ks
                watch.plans.append(
                    {
                        "time": round(msg.sim_time, 4),
                        "alternatives": [
                            {"action": a.action, "params": a.params, "cost": a.cost}
                            for a in msg.alternatives
                        ],
                    }
                )
                for a in msg.alternatives:
                    if a.action not in watch.seen:
                        watch.seen.append(a.action)

    subs = [
        bus.subscribe(rk.state, State, gated(on_state_msg), queue_size=256),
        bus.subscribe(rk.observation, Observation, gated(on_obs), queue_size=256),
        bus.subscribe(rk.plan, Plan, gated(on_plan)),
    ]
    try:
        reply = bus.get_one(
            rk.bridge_reset,
            ResetRequest(scenario=args.scenario, case=args.case, seed=seed),
            ResetReply,
            timeout=10.0,
        )
        if not reply.ok:
            raise UsageError("reset", reply.error)
        with gate:
            watch.episode = reply.episode
            for handler, msg in early:
                handler(msg)
            early.clear()
        subs.extend(view.subscribe(bus, rk))
    except BaseException:
        for sub in subs:
            sub.close()
        raise
    hz: list[float] = []
    t_wall = time.monotonic()
    next_status = t_wall
    wall_limit = t_wall + 60.0 + 40.0 * args.timeout
    try:
        while True:
            watch.changed.wait(0.2)
            watch.changed.clear()
            st = watch.state
            if watch.goal_reached:
                break
            if st is not None and st.sim_time >= args.timeout - 1e-9:
                break
            if stack is not None and stack.dead():
                raise RuntimeError(f"a service died: {', '.join(stack.dead())}")
            with watch.lock:
                recent = dict(watch.recent)
            view.poll(bus, rk, recent)
            now = time.monotonic()
            if now > wall_limit:
                raise RuntimeError(
                    f"episode did not end within {wall_limit - t_wall:.0f} s of wall time"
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
                if not args.quiet:
                    print(_status_line(st, cs, view), flush=True)
        return _result(args, watch, view, hz, time.monotonic() - t_wall)
    finally:
        for s in subs:
            s.close()


def _status_line(st: State | None, cs: ControllerState | None, view: EpisodeView) -> str:
    if st is None:
        return "waiting for the first state ..."
    plan = "-"
    shares = ""
    rate = 0.0
    if cs is not None:
        plan = ",".join(a.action for a in cs.alternatives) or "-"
        shares = " ".join(
            f"{a.action}={w:.2f}" for a, w in zip(cs.alternatives, cs.weight_shares, strict=False)
        )
        rate = cs.rate_hz
    return (
        f"t={st.sim_time:6.2f}s plan=[{plan}] share[{shares}] {view.status(st, cs)} "
        f"controller={rate:.1f} Hz"
    )


def cmd_up(args: argparse.Namespace) -> int:
    """Start router and services, run episodes, stop everything."""
    view = _validate(args)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_signal)
    stack = Stack()
    result: dict[str, Any] | None = None
    try:
        router_settings = BusSettings(mode="router", listen=[args.listen])
        with Router(router_settings):
            for name, cmd in _children(args, view):
                if name not in args.skip:
                    stack.spawn(name, cmd)
            with open_bus(local_peer_settings(args.listen, args.robot, "up")) as bus:
                _wait_for_services(bus, args, stack)
                if not args.quiet:
                    print(
                        f"stack up on {args.listen}: {', '.join(n for n, _ in stack.children)}",
                        flush=True,
                    )
                seed = args.seed
                done = 0
                while not stop.is_set():
                    result = run_episode(bus, args, seed, stack)
                    done += 1
                    print(
                        f"result: {'SUCCESS' if result['success'] else 'FAIL'} "
                        f"episode={done} seed={seed} "
                        f"time={result['time']:.2f}s pos_error={result['pos_error']:.4f}m "
                        f"{view.result_line(result)} "
                        f"controller_hz_median={result['controller_hz_median']:.1f}",
                        flush=True,
                    )
                    write_json(args.json, result)
                    if args.until_done or (args.episodes and done >= args.episodes):
                        break
                    seed += 1
    except KeyboardInterrupt:
        print("stopping ...", file=sys.stderr, flush=True)
    finally:
        stack.close()
        signal.signal(signal.SIGTERM, old_term)
    if result is None:
        return 1
    return 0 if result["success"] else 1
