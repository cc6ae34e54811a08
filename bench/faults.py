"""``m3p2i bench faults``: one fault injected into each of a set of running realtime episodes.

Each row starts a fresh supervised realtime stack (``bench/live.py``), starts
an episode, injects its fault ``inject_after`` seconds after the first command,
follows the episode to its end and says what happened:

- ``controller-kill``: SIGKILL of the controller. ``hold_ms``: from the last
  command before the kill to the first State with the robot standing still (every
  robot joint slower than :data:`STILL`), at most 200; it includes the robot's
  braking, which its actuators set (push-pull: 200 N on 10 kg). ``token_gone_ms``:
  from the last command to this process seeing the controller's liveliness token go,
  the moment the bridge holds; ``recovery_s``: to the restarted controller's first
  command, at most 5.
- ``worker-kill``: SIGKILL of one of two rollout workers. From the kill to the
  episode's end no collection may wait for replies past the iteration's deadline
  (``pool.late_waits`` stays) and no iteration may be the third in a row to lose a
  slice (``pool.long_streak_misses`` stays); ``recovery_s``: until the restarted
  worker computes samples again.
- ``aip-kill``, ``observer-kill``: the controller keeps its last plan (the
  longest gap between commands is reported); ``recovery_s``: to the restarted
  service's first Plan / Observation.
- ``router-restart``: the router is its own process; SIGKILL, and the supervisor
  starts it again. ``recovery_s``: from the kill until a fresh client of the
  router sees every service's liveliness token again, at most 5.
- ``bridge-partition``: the bridge in its own network namespace; its link down
  for 2 s. The bridge holds the robot once its command timeout passes
  (``hold_ms`` as for the controller, from the partition's States, which arrive
  once the link is back); ``recovery_s``: from the link's return to a fresh
  State of the robot driven again.
- ``replay``: the bench re-sends what it recorded a second earlier: stale and
  out-of-order Commands, States (on ``state`` and ``state/paced``), Observations and
  Plans, and duplicates of the newest Command. Every one must be refused (the
  services' Health counts) and the episode go on.

Every row needs the episode to succeed. The JSON's ``rows`` are
:class:`FaultRow`; :func:`render_markdown` makes ``docs/reliability.md``.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from ..core.scenario import Scenario
from ..schemas import keys
from ..schemas.messages import Command, Observation, Plan, State
from ..services.launcher import stack_tokens
from ..services.m3p2i.pool import LONG_STREAK
from ..services.runtime import BusSettings, open_bus
from ..services.runtime.bus import Publisher
from .live import Arrival, Kind, LiveStack, wait_listening
from .netns import netns_unavailable, veth_namespace

__all__ = ["FAULTS", "STILL", "FaultRow", "render_markdown", "run_faults", "write_markdown"]

#: A robot joint slower than this (m/s or rad/s) stands still.
STILL: Final[float] = 0.01
#: Bounds of the rows.
HOLD_MAX_MS: Final[float] = 200.0
RECOVERY_MAX_S: Final[float] = 5.0
MISS_STREAK_MAX: Final[int] = LONG_STREAK
PARTITION_S: Final[float] = 2.0
#: The bridge's default command timeout (ms): a partitioned bridge holds after it.
COMMAND_TIMEOUT_MS: Final[float] = 200.0
#: How many of each recorded message ``replay`` re-sends.
REPLAYS: Final[int] = 20


@dataclass
class FaultRow:
    """What one injected fault did.

    fault: the row's name; survived: every bound of the row held and the episode
    succeeded; episode_success / episode_time: the episode's end (sim s);
    hold_ms: last command to the robot standing still (None where the fault does
    not hold the robot); recovery_s: to the row's recovery (see the module);
    bound: the row's bounds in words; notes: what else was seen; figures: the
    row's measurements by name.
    """

    fault: str
    survived: bool = False
    episode_success: bool = False
    episode_time: float | None = None
    hold_ms: float | None = None
    recovery_s: float | None = None
    bound: str = ""
    notes: list[str] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Run:
    """What the injector sees of the row's episode."""

    live: LiveStack
    started: float
    ended: threading.Event = field(default_factory=threading.Event)

    def wait_first_command(self, timeout: float) -> float | None:
        """Monotonic arrival of the episode's first command, None if none came."""
        assert self.live.recorder is not None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.ended.is_set():
            got = self.live.recorder.after("commands", self.started)
            if got:
                return got[0].at
            time.sleep(0.02)
        return None

    def sleep(self, seconds: float) -> bool:
        """Sleep unless the episode ends first; True if it is still running."""
        return not self.ended.wait(seconds)

    def until(self, check: Callable[[], bool], timeout: float, every: float = 0.05) -> float | None:
        """Monotonic time at which ``check()`` first held (polled), None if not in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if check():
                return time.monotonic()
            time.sleep(every)
        return None


Injector = Callable[[_Run, FaultRow], None]


def _kill(live: LiveStack, name: str) -> float:
    """SIGKILL the child ``name`` and wait until it is gone; the monotonic time of the kill."""
    pid = next((st.pid(name) for st in live.stacks if st.pid(name) is not None), None)
    if pid is None:
        raise RuntimeError(f"no process {name!r} in the stack")
    t = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    while time.monotonic() - t < 5.0 and _alive(pid):
        time.sleep(0.005)
    return t


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie waiting for its parent does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _hold_ms(live: LiveStack, states: Sequence[Arrival], last_cmd: float,
             to_time: Callable[[Arrival], float]) -> float | None:  # fmt: skip
    """From ``last_cmd`` to the first of ``states`` (in sim time) with the robot still,
    its time by ``to_time`` (the arrival's, or the sim time mapped to this process's
    clock), ms; None if the robot never stood still in them."""
    for a in sorted(states, key=lambda a: a.msg.sim_time):
        if live.robot_speed(a.msg) < STILL:
            return round((to_time(a) - last_cmd) * 1e3, 1)
    return None


def _longest_gap_ms(arrivals: Sequence[Arrival]) -> float:
    at = [a.at for a in arrivals]
    return round(float(np.max(np.diff(at))) * 1e3, 1) if len(at) > 1 else float("nan")


def _controller_kill(run: _Run, row: FaultRow) -> None:
    rec = run.live.recorder
    assert rec is not None
    wall_kill = time.time()
    gone: list[float] = []  # when this process saw the controller's token go: the
    # bridge holds the robot at that moment (it watches the same token)
    token = run.live.rk.liveliness("m3p2i", "0")
    assert run.live.bus is not None
    watch = run.live.bus.subscribe_liveliness(
        token, lambda key, alive: None if alive else gone.append(time.monotonic()), history=False
    )
    t_kill = _kill(run.live, "m3p2i")

    def fresh() -> list[Arrival]:  # commands of the restarted controller
        return [a for a in rec.after("commands", t_kill) if a.msg.wall_time >= wall_kill]

    back = run.until(lambda: bool(fresh()), 30.0)
    before = rec.before("commands", t_kill)
    if not before:
        row.notes.append("no command before the kill")
        return
    last = before[-1].at
    # as they arrived: the bridge is local
    row.hold_ms = _hold_ms(run.live, rec.after("states", t_kill), last, lambda a: a.at)
    watch.close()
    if gone:
        row.figures["token_gone_ms"] = round((gone[0] - last) * 1e3, 1)
    states_before = rec.before("states", t_kill)
    # what the hold is made of: the time from the last command to the kill, and the
    # robot's speed then (it brakes from it at its actuators' force limit)
    row.figures["kill_after_last_command_ms"] = round((t_kill - last) * 1e3, 1)
    if states_before:
        row.figures["speed_at_kill"] = round(run.live.robot_speed(states_before[-1].msg), 3)
    row.recovery_s = None if back is None else round(fresh()[0].at - t_kill, 2)
    row.figures["restarts"] = run.live.stack.restarts
    row.bound = f"hold_ms <= {HOLD_MAX_MS:g}, recovery_s <= {RECOVERY_MAX_S:g}"
    row.survived = (
        row.hold_ms is not None and row.hold_ms <= HOLD_MAX_MS
        and row.recovery_s is not None and row.recovery_s <= RECOVERY_MAX_S
    )  # fmt: skip


def _worker_kill(run: _Run, row: FaultRow) -> None:
    live = run.live
    cs0 = live.controller_state()
    t0 = cs0.timings_ms if cs0 is not None else {}
    late0 = t0.get("pool.late_waits", 0.0)
    long0 = t0.get("pool.long_streak_misses", 0.0)
    over0 = t0.get("pool.overruns", 0.0)
    t_kill = _kill(live, "worker0")
    last: dict[str, float] = dict(t0)
    back: float | None = None
    seen_gone = False
    while not run.ended.is_set() and time.monotonic() - t_kill < 15.0:
        cs = live.controller_state()
        if cs is not None:
            last = dict(cs.timings_ms)
            workers = last.get("pool.workers", 0.0)
            seen_gone = seen_gone or workers < 2
            if seen_gone and back is None and workers >= 2 and last.get("pool.w0.samples", 0) > 0:
                back = time.monotonic()
        if back is not None:
            break
        time.sleep(0.1)
    # keep watching the pool to the episode's end
    while not run.ended.is_set():
        cs = live.controller_state()
        if cs is not None:
            last = dict(cs.timings_ms)
        time.sleep(0.2)
    late = last.get("pool.late_waits", 0.0) - late0
    long_misses = last.get("pool.long_streak_misses", 0.0) - long0
    row.recovery_s = None if back is None else round(back - t_kill, 2)
    row.figures.update(
        late_waits=int(late), long_streak_misses=int(long_misses),
        overruns=int(last.get("pool.overruns", 0.0) - over0),
        max_miss_streak_episode=int(last.get("pool.max_miss_streak", 0.0)),
        max_late_ms=last.get("pool.max_late_ms"), w0_timeouts=last.get("pool.w0.timeouts"),
        restarts=live.stack.restarts,
    )  # fmt: skip
    if back is None:
        row.notes.append("the restarted worker did not compute samples again before the end")
    row.bound = (
        f"no wait past the deadline, at most {MISS_STREAK_MAX} iterations in a row lose a slice"
    )
    row.survived = late == 0 and long_misses == 0


def _service_kill(service: str, kind: Kind) -> Injector:
    def inject(run: _Run, row: FaultRow) -> None:
        rec = run.live.recorder
        assert rec is not None
        wall_kill = time.time()
        t_kill = _kill(run.live, service)

        def fresh() -> list[Arrival]:  # made by the restarted process (a message of the
            # killed one may still arrive after the kill)
            return [a for a in rec.after(kind, t_kill) if a.msg.wall_time >= wall_kill]

        back = run.until(lambda: bool(fresh()), 15.0)
        first = fresh()
        row.recovery_s = round(first[0].at - t_kill, 2) if back is not None and first else None
        cmds = [
            a for a in rec.after("commands", t_kill - 0.5) if a.at <= (back or time.monotonic())
        ]
        row.figures["longest_command_gap_ms"] = _longest_gap_ms(cmds)
        row.figures["restarts"] = run.live.stack.restarts
        row.notes.append(
            f"the controller kept commanding on its last plan: longest gap "
            f"{row.figures['longest_command_gap_ms']} ms while {service} was down"
        )
        row.bound = f"recovery_s <= {RECOVERY_MAX_S:g}, commands go on"
        row.survived = (
            row.recovery_s is not None
            and row.recovery_s <= RECOVERY_MAX_S
            and (row.figures["longest_command_gap_ms"] <= HOLD_MAX_MS)
        )

    return inject


def _router_restart(run: _Run, row: FaultRow) -> None:
    live = run.live
    want = stack_tokens(live.config)
    t_kill = _kill(live, "router")
    wait_listening(live.port, 15.0)
    t_listen = time.monotonic()
    seen: set[str] = set()
    t_all: float | None = None
    while time.monotonic() - t_kill < 20.0:
        try:
            probe = open_bus(BusSettings(mode="client", connect=[live.endpoint], robot=live.robot))
        except Exception:  # the router may not accept yet
            time.sleep(0.1)
            continue
        try:
            while time.monotonic() - t_kill < 20.0:
                seen = set(probe.liveliness(keys.liveliness_all(), timeout=0.5)) & want
                if seen == want:
                    t_all = time.monotonic()
                    break
                time.sleep(0.1)
        finally:
            probe.close()
        break
    row.recovery_s = None if t_all is None else round(t_all - t_kill, 2)
    row.figures.update(
        router_back_s=round(t_listen - t_kill, 2),
        reconnected_after_router_s=None if t_all is None else round(t_all - t_listen, 2),
        missing=sorted(want - seen),
        router_restarts=live.router_stack.restarts if live.router_stack else {},
    )  # fmt: skip
    row.bound = f"every service's token at the router again within {RECOVERY_MAX_S:g} s"
    row.survived = row.recovery_s is not None and row.recovery_s <= RECOVERY_MAX_S


def _bridge_partition(link_of: Callable[[], Any]) -> Injector:
    def inject(run: _Run, row: FaultRow) -> None:
        live, rec = run.live, run.live.recorder
        assert rec is not None
        link = link_of()
        t_down = time.monotonic()
        before = rec.before("states", t_down)[-20:]
        # realtime: the bridge's sim time runs with the wall clock; its States' arrival
        # times before the partition map sim time to this process's clock
        offset = float(np.median([a.at - a.msg.sim_time for a in before])) if before else 0.0
        cmds = rec.before("commands", t_down)
        link.set_up(False)
        try:
            time.sleep(PARTITION_S)
        finally:
            link.set_up(True)
        t_up = time.monotonic()

        def moving_again() -> bool:  # a fresh State with the robot driven again
            return any(
                a.msg.sim_time + offset >= t_up - 0.05 and live.robot_speed(a.msg) >= STILL
                for a in rec.after("states", t_up)
            )

        back = run.until(moving_again, 15.0, every=0.02)
        row.recovery_s = None if back is None else round(back - t_up, 2)
        during = [
            a for a in rec.after("states", t_down - 1.0)
            if t_down < a.msg.sim_time + offset < t_up
        ]  # fmt: skip
        if cmds:
            row.hold_ms = _hold_ms(live, during, cmds[-1].at, lambda a: a.msg.sim_time + offset)
        still = sum(live.robot_speed(a.msg) < STILL for a in during)
        row.figures.update(
            partition_s=PARTITION_S, states_of_the_partition=len(during),
            of_them_still=int(still), link=f"{link.host_ip} <-> {link.ns_ip}",
        )  # fmt: skip
        if row.hold_ms is None:
            row.notes.append("no State of the robot standing still reached the bench")
        row.notes.append(
            f"{still} of the {len(during)} States of the partition (delivered once the link "
            "was back) show the robot held"
        )
        row.bound = (
            f"hold_ms <= {HOLD_MAX_MS:g} + the bridge's command timeout "
            f"({COMMAND_TIMEOUT_MS:g}), recovery_s <= {RECOVERY_MAX_S:g}"
        )
        row.survived = (
            row.hold_ms is not None and row.hold_ms <= HOLD_MAX_MS + COMMAND_TIMEOUT_MS
            and row.recovery_s is not None and row.recovery_s <= RECOVERY_MAX_S
        )  # fmt: skip

    return inject


def _replay(run: _Run, row: FaultRow) -> None:
    live, rec = run.live, run.live.recorder
    assert rec is not None and live.bus is not None
    rk = live.rk
    if not run.sleep(1.0):
        return
    now = time.monotonic()
    kinds: tuple[Kind, ...] = ("commands", "states", "observations", "plans")
    old = {k: [a.msg for a in rec.before(k, now - 0.8)][-REPLAYS:] for k in kinds}
    newest_cmd = rec.before("commands", now)[-1].msg
    time.sleep(1.2)  # a Health of every service after the snapshot
    r0 = rec.refusals()
    sent: dict[str, int] = {}
    bus = open_bus(BusSettings(mode="peer", connect=[live.endpoint], robot=live.robot,
                               service_id="replay"))  # fmt: skip
    try:
        pubs: dict[str, Publisher[Any]] = {
            "commands": bus.publisher(rk.cmd, Command),
            "states": bus.publisher(rk.state, State),
            "observations": bus.publisher(rk.observation, Observation),
            "plans": bus.publisher(rk.plan, Plan),
        }
        paced = bus.publisher(rk.state_paced, State)  # the observer's stream: the same States
        time.sleep(1.0)  # the publishers' routes
        for kind, msgs in old.items():
            for msg in reversed(msgs):  # stale, and out of order
                pubs[kind].put(msg)
                if kind == "states":
                    paced.put(msg)
            sent[kind] = len(msgs)
        for _ in range(REPLAYS):
            pubs["commands"].put(newest_cmd)  # duplicates of the newest command
        sent["commands"] += REPLAYS
    finally:
        time.sleep(0.5)
        bus.close()
    time.sleep(2.5)  # the next Health of every service
    r1 = rec.refusals()
    delta = {k: r1.get(k, 0) - r0.get(k, 0) for k in r1}
    row.figures.update(sent=sent, refused=delta)
    want = {
        "bridge/0": sent["commands"], "m3p2i/0": sent["states"] + _stale_plans(old["plans"]),
        "observer/0": sent["states"], "aip/0": sent["observations"],
    }  # fmt: skip
    short = {k: (delta.get(k, 0), n) for k, n in want.items() if delta.get(k, 0) < n}
    for k, (got, n) in short.items():
        row.notes.append(f"{k} refused {got} of the {n} replayed messages it received")
    row.bound = "every replayed message refused (Health counts), the episode goes on"
    row.survived = not short


def _stale_plans(plans: Sequence[Plan]) -> int:
    """How many of the replayed plans are older than the newest of them (the controller
    refuses those; one as new as its current plan is taken again, harmlessly)."""
    if not plans:
        return 0
    newest = max(p.sim_time for p in plans)
    return sum(1 for p in plans if p.sim_time < newest - 1e-9)


@dataclass(frozen=True)
class _Fault:
    inject: Injector | None
    workers: int = 0
    external_router: bool = False
    netns: bool = False


FAULTS: Final[tuple[str, ...]] = (
    "controller-kill", "worker-kill", "aip-kill", "observer-kill", "router-restart",
    "bridge-partition", "replay",
)  # fmt: skip


def _fault(name: str, link: list[Any]) -> _Fault:
    if name == "controller-kill":
        return _Fault(_controller_kill)
    if name == "worker-kill":
        return _Fault(_worker_kill, workers=2)
    if name == "aip-kill":
        return _Fault(_service_kill("aip", "plans"))
    if name == "observer-kill":
        return _Fault(_service_kill("observer", "observations"))
    if name == "router-restart":
        return _Fault(_router_restart, external_router=True)
    if name == "bridge-partition":
        return _Fault(_bridge_partition(lambda: link[0]), netns=True)
    if name == "replay":
        return _Fault(_replay)
    raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULTS)}")


def run_row(scenario: Scenario, fault: str, case: str, seed: int, inject_after: float) -> FaultRow:
    """Run one episode of ``case`` and ``seed`` with ``fault`` injected into it (a stack
    that does not start is the row's note, not an exception)."""
    row = FaultRow(fault)
    try:
        return _run_row(row, scenario, case, seed, inject_after)
    except Exception as exc:
        row.notes.append(f"the stack failed: {type(exc).__name__}: {exc}")
        row.survived = False
        return row


def _run_row(
    row: FaultRow, scenario: Scenario, case: str, seed: int, inject_after: float
) -> FaultRow:
    fault = row.fault
    link: list[Any] = []
    spec = _fault(fault, link)
    if spec.netns:
        why = netns_unavailable()
        if why is not None:
            row.notes.append(f"not run: {why}")
            return row
    with ExitStack() as stack:
        if spec.netns:
            link.append(stack.enter_context(veth_namespace("m3p2i-fault")))
        live = stack.enter_context(
            LiveStack(
                scenario,
                workers=spec.workers,
                external_router=spec.external_router,
                bridge_link=link[0] if link else None,
                seed=seed,
            )  # fmt: skip
        )
        run = _Run(live, time.monotonic())
        injected = threading.Event()

        def injector() -> None:
            try:
                first = run.wait_first_command(30.0)
                if first is None:
                    row.notes.append("no command came: nothing injected")
                    return
                if not run.sleep(max(0.0, inject_after - (time.monotonic() - first))):
                    row.notes.append("the episode ended before the fault")
                    return
                injected.set()
                assert spec.inject is not None
                spec.inject(run, row)
            except Exception as exc:  # the row says what failed; the bench goes on
                row.notes.append(f"injection failed: {type(exc).__name__}: {exc}")
                row.survived = False

        thread = threading.Thread(target=injector, name=f"fault:{fault}", daemon=True)
        thread.start()
        try:
            result = live.episode(case, seed)
            row.episode_success = bool(result["success"])
            row.episode_time = result["time"]
            row.figures["end"] = result["end"]
            row.figures["controller_hz_median"] = result["controller_hz_median"]
        except Exception as exc:
            row.notes.append(f"episode failed: {type(exc).__name__}: {exc}")
        finally:
            run.ended.set()
            thread.join(timeout=60.0)
        if not injected.is_set():
            row.survived = False
        row.survived = row.survived and row.episode_success
    return row


def run_faults(
    scenario: Scenario,
    *,
    faults: Sequence[str] = FAULTS,
    case: str | None = None,
    seed: int = 0,
    inject_after: float = 1.5,
    progress: Callable[[FaultRow], None] | None = None,
) -> dict[str, Any]:
    """Every row of ``faults`` on ``case`` (the scenario's default) and ``seed``."""
    case = case or scenario.default_case
    for name in faults:
        _fault(name, [])  # unknown names fail before anything runs
    rows: list[FaultRow] = []
    for name in faults:
        row = run_row(scenario, name, case, seed, inject_after)
        rows.append(row)
        if progress is not None:
            progress(row)
    return {
        "benchmark": "faults",
        "scenario": scenario.name,
        "case": case,
        "seed": seed,
        "inject_after_s": inject_after,
        "cpu_count": os.cpu_count(),
        "rows": [asdict(r) for r in rows],
        "survived": sum(r.survived for r in rows),
        "total": len(rows),
    }


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    return f"{value:g}" if isinstance(value, float) else str(value)


def render_markdown(doc: dict[str, Any]) -> str:
    """``docs/reliability.md``'s fault table from a ``bench faults`` JSON document."""
    lines = [
        "| fault | survived | episode | time (s) | hold (ms) | recovery (s) | bound |",
        "|---|---|---|---|---|---|---|",
    ]
    notes: list[str] = []
    for r in doc["rows"]:
        hold = _cell(r["hold_ms"])
        if "token_gone_ms" in r["figures"]:
            hold += f" (token gone at {r['figures']['token_gone_ms']:g})"
        lines.append(
            f"| {r['fault']} | {_cell(r['survived'])} | {_cell(r['episode_success'])} | "
            f"{_cell(r['episode_time'])} | {hold} | {_cell(r['recovery_s'])} | "
            f"{r['bound']} |"
        )
        figures = ", ".join(f"{k} {v}" for k, v in r["figures"].items())
        notes.append(f"- **{r['fault']}**: {'; '.join(r['notes']) or '-'} ({figures})")
    head = (
        f"`m3p2i bench faults --scenario {doc['scenario']}`: case {doc['case']}, seed "
        f"{doc['seed']}, each fault {doc['inject_after_s']:g} s after the first command of a "
        f"realtime episode on {doc['cpu_count']} cores; {doc['survived']} of {doc['total']} "
        "survived."
    )
    return "\n".join([head, "", *lines, "", *notes]) + "\n"


#: The markers of the fault table's section in a Markdown file (``docs/reliability.md``).
BEGIN, END = "<!-- bench faults: begin -->", "<!-- bench faults: end -->"


def write_markdown(path: Path, doc: dict[str, Any]) -> None:
    """Write the fault table of ``doc`` into ``path``: between :data:`BEGIN` and
    :data:`END` when the file has them (the rest of the file stays), else the whole file."""
    table = f"{BEGIN}\n{render_markdown(doc)}{END}\n"
    text = path.read_text() if path.exists() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1].lstrip("\n")
        path.write_text(head + table + ("\n" + tail if tail else ""))
    else:
        path.write_text(table)
