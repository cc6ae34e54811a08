"""``m3p2i bench transport``: what the distributed stack costs on loopback.

1. Per-hop latency of each message type, in two topologies: ``router``
   (clients; publisher -> router -> subscriber) and ``peer`` (peers that
   find each other through the router and connect directly, as the local
   stack of ``m3p2i up`` does). A publisher process sends State, Command,
   Observation and Plan messages (the stack's own models and codec) at
   100 Hz; this process subscribes through the runtime (decode + validation
   + handler) and takes the one-way latency from the message's wall time
   (one host, one clock). Each type is measured with both dispatches of the
   runtime: ``worker`` (the handler on the subscription's worker thread, as
   most services do) and ``transport_thread`` (decoded and handled on the
   transport's thread, as the controller takes State and Plan). Plain
   zenoh-python with the same session configuration and 8-byte payloads is
   measured in the same run as the floor.
2. The stack in lock-step: push-pull episodes; per control step the
   state -> observation hop (observer) and the state -> command hop
   (controller, which includes its own iteration; the iteration time it
   reports is subtracted to give the transport overhead).
3. The controller rate in the stack (control steps per wall second, from
   the reset to the end of the episode; the services are up before) against
   the same episode in-process. The machine's speed drifts, so the two are
   measured in ``repeats`` pairs, each pair on a fresh stack, in alternating
   order (stack first, then in-process first); the ratio is the median of
   the pairs' ratios.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from ..core.scenario import state_message
from ..scenarios.registry import DEFAULT_SCENARIO, get_scenario
from ..schemas.messages import (
    Command,
    ControllerState,
    InfoRequest,
    Message,
    Observation,
    Plan,
    PlanAlternative,
    ResetRequest,
    State,
)
from ..services.launcher import LOCAL_PEER_LISTEN
from ..services.runtime import BusSettings, Publisher, Router, open_bus, to_zenoh_config
from .netutil import free_loopback_endpoint
from .progress import Progress

Topology = Literal["router", "peer"]
TOPOLOGIES: tuple[Topology, ...] = ("router", "peer")


def _start_state() -> State:
    """The default scenario's first State of its default case (its sizes and extras)."""
    scenario = get_scenario(DEFAULT_SCENARIO)
    request = ResetRequest(scenario=scenario.name, case=scenario.default_case)
    return state_message(scenario.new_world(request).read(), scenario.name, robot="robot0")


SAMPLES = {
    "state": lambda: _start_state(),
    "command": lambda: Command(
        robot="robot0", episode=1, ctrl=get_scenario(DEFAULT_SCENARIO).hold_command(None),
        for_sim_time=0.0,
    ),
    "observation": lambda: Observation(
        robot="robot0", episode=1, values={"goal": 1}, extras={"goal": np.zeros(2)}
    ),
    "plan": lambda: Plan(
        robot="robot0", episode=1, status="action",
        alternatives=[PlanAlternative(action=a, params={"obj": "box", "goal": [1.0, 2.0]}, cost=a)
                      for a in ("push", "pull")],
    ),
}  # fmt: skip
MODELS: dict[str, type[Message]] = {
    "state": State,
    "command": Command,
    "observation": Observation,
    "plan": Plan,
}


def _pct(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "n": len(values),
    }


def hop_settings(topology: Topology, endpoint: str, service_id: str) -> BusSettings:
    """Bus settings of one end of a measured hop.

    ``router``: a client of the router at ``endpoint`` (every message goes
    publisher -> router -> subscriber); ``peer``: a peer that finds the others
    through the router (gossip) and listens on loopback, so that publisher and
    subscriber connect directly (the topology of the local stack, see
    :data:`~m3p2i_aip.services.launcher.LOCAL_PEER_LISTEN`).
    """
    if topology == "router":
        return BusSettings(mode="client", connect=[endpoint], service_id=service_id)
    return BusSettings(
        mode="peer", connect=[endpoint], listen=[LOCAL_PEER_LISTEN], service_id=service_id
    )


def publish_main(argv: list[str]) -> int:
    """The publisher process: ``--connect EP --topology T --kind K --count N --rate HZ``."""
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--topology", choices=TOPOLOGIES, default="router")
    p.add_argument("--kind", required=True, choices=[*sorted(SAMPLES), "raw"])
    p.add_argument("--count", type=int, default=500)
    p.add_argument("--rate", type=float, default=100.0)
    a = p.parse_args(argv)
    settings = hop_settings(a.topology, a.connect, "pub")
    if a.kind == "raw":
        return _publish_raw(settings, a.count, a.rate)
    with open_bus(settings) as bus:
        pub: Publisher[Message] = bus.publisher(f"m3p2i/bench/{a.kind}", MODELS[a.kind])
        time.sleep(1.0)  # let the subscriber's interest (and a direct peer link) propagate
        period = 1.0 / a.rate
        sample = SAMPLES[a.kind]()
        nxt = time.perf_counter()
        for _ in range(a.count):
            msg = sample.model_copy(update={"wall_time": time.time()})
            pub.put(msg)
            nxt += period
            time.sleep(max(0.0, nxt - time.perf_counter()))
        time.sleep(0.5)
    return 0


def _publish_raw(settings: BusSettings, count: int, rate: float) -> int:
    """Plain zenoh-python, no codec: 8-byte timestamps (the transport's floor).

    The session has the same configuration as the runtime's (to_zenoh_config).
    """
    import struct

    import zenoh

    session = zenoh.open(to_zenoh_config(settings))
    try:
        pub = session.declare_publisher("m3p2i/bench/raw")
        time.sleep(1.0)
        period = 1.0 / rate
        nxt = time.perf_counter()
        for _ in range(count):
            pub.put(struct.pack("<d", time.time()))
            nxt += period
            time.sleep(max(0.0, nxt - time.perf_counter()))
        time.sleep(0.5)
    finally:
        session.close()
    return 0


def _publisher(endpoint: str, topology: Topology, kind: str, count: int) -> None:
    cmd = [sys.executable, "-m", "m3p2i_aip.bench.transport", "--connect", endpoint,
           "--topology", topology, "--kind", kind, "--count", str(count)]  # fmt: skip
    subprocess.run(cmd, check=True, timeout=60 + count / 50)


def _raw_hop(endpoint: str, topology: Topology, count: int) -> dict[str, Any]:
    import struct

    import zenoh

    lat: list[float] = []
    session = zenoh.open(to_zenoh_config(hop_settings(topology, endpoint, "bench-raw")))
    try:

        def on_sample(sample: Any) -> None:
            (t0,) = struct.unpack("<d", bytes(sample.payload.to_bytes()))
            lat.append((time.time() - t0) * 1e3)

        sub = session.declare_subscriber("m3p2i/bench/raw", on_sample)
        _publisher(endpoint, topology, "raw", count)
        sub.undeclare()
    finally:
        session.close()
    return _pct(lat) if lat else {"n": 0}


Dispatch = Literal["worker", "transport_thread"]
DISPATCHES: tuple[Dispatch, ...] = ("worker", "transport_thread")


def measure_hops(
    count: int = 500,
    topologies: tuple[Topology, ...] = TOPOLOGIES,
    dispatches: tuple[Dispatch, ...] = DISPATCHES,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """One-way latency per message type, publisher process -> subscriber in this process.

    Per topology (see :func:`hop_settings`) and dispatch (see the module
    docstring): our runtime (codec, validation, handler) for each message
    type, then plain zenoh-python with the same session configuration, in the
    same run. Returns ``{topology: {dispatch: {type: stats}, "raw_zenoh": stats}}``.
    ``progress`` is told each measurement done.
    """
    endpoint = free_loopback_endpoint()
    out: dict[str, Any] = {}
    with Router(BusSettings(mode="router", listen=[endpoint])):
        for topology in topologies:
            res: dict[str, Any] = {d: {} for d in dispatches}
            with open_bus(hop_settings(topology, endpoint, "bench")) as bus:
                for kind, model in MODELS.items():
                    for dispatch in dispatches:
                        lat: list[float] = []

                        def on_msg(m: Message, lat: list[float] = lat) -> None:
                            lat.append((time.time() - m.wall_time) * 1e3)

                        sub = bus.subscribe(
                            f"m3p2i/bench/{kind}",
                            model,
                            on_msg,
                            on_transport_thread=dispatch == "transport_thread",
                        )
                        _publisher(endpoint, topology, kind, count)
                        sub.close()
                        res[dispatch][kind] = _pct(lat) if lat else {"n": 0}
                        if progress is not None:
                            progress(f"hops {topology} {dispatch} {kind}")
            res["raw_zenoh"] = _raw_hop(endpoint, topology, count)
            out[topology] = res
            if progress is not None:
                progress(f"hops {topology} raw zenoh")
    return out


def _stack_episode(seed: int, case: str) -> dict[str, Any]:
    """One lock-step episode on a fresh stack: its hops, iteration times and rate."""
    from .stack_runner import StackRunner

    runner = StackRunner(get_scenario(DEFAULT_SCENARIO), 60.0)
    rk = runner.rk
    recv_state: dict[float, float] = {}
    obs_hop: list[float] = []
    cmd_hop: list[float] = []
    iters: list[float] = []
    lock = threading.Lock()

    def on_state(m: State) -> None:
        with lock:
            recv_state.setdefault(round(m.sim_time, 6), m.wall_time)

    def on_obs(m: Observation) -> None:
        t0 = recv_state.get(round(m.sim_time, 6))
        if t0 is not None:
            obs_hop.append((m.wall_time - t0) * 1e3)

    def on_cmd(m: Command) -> None:
        t0 = recv_state.get(round(m.for_sim_time, 6))
        if t0 is not None:
            cmd_hop.append((time.time() - t0) * 1e3)

    # states and observations through the episode's own subscriptions (no second decode)
    subs = [runner.bus.subscribe(rk.cmd, Command, on_cmd, queue_size=256)]
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(0.5):
            try:
                cs = runner.bus.get_one(
                    rk.controller_state, InfoRequest(), ControllerState, timeout=0.4
                )
            except Exception:
                continue
            if "iteration" in cs.timings_ms:
                iters.append(cs.timings_ms["iteration"])

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        runner.prepare("aip")  # the AIP process starts before the episode is timed
        t0 = time.perf_counter()
        res = runner.run(case, "aip", seed, on_state=on_state, on_observation=on_obs)
        wall = time.perf_counter() - t0
    finally:
        stop.set()
        poller.join(timeout=5)
        for s in subs:
            s.close()
        runner.close()
    return {
        "obs_hop": obs_hop,
        "cmd_hop": cmd_hop,
        "iters": iters,
        "rate": (res.time / 0.04) / wall,
        "success": res.success,
        "sim_s": res.time,
    }


def _inprocess_episode(seed: int, case: str) -> dict[str, Any]:
    """The same episode in one process: its rate and iteration time."""
    from ..services.loop import run_episode
    from ..services.plan_sources import AipSource

    scenario = get_scenario(DEFAULT_SCENARIO)
    request = ResetRequest(scenario=scenario.name, case=case, seed=seed)
    t0 = time.perf_counter()
    ref = run_episode(scenario, request, AipSource(scenario), seed=seed, timeout=60.0)
    wall = time.perf_counter() - t0
    return {
        "rate": (ref.time / 0.04) / wall,
        "iteration_ms": ref.iteration_ms_median,
        "success": ref.success,
        "sim_s": round(ref.time, 4),
    }


def measure_stack(
    seed: int = 0,
    case: str = "middle-corner",
    repeats: int = 3,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Hops and controller rate of lock-step episodes in the stack, and in-process.

    ``repeats`` pairs of one stack episode (on a fresh stack) and one
    in-process episode, the order alternating from pair to pair; ``progress`` is
    told each episode done.
    """
    stack: list[dict[str, Any]] = []
    inproc: list[dict[str, Any]] = []

    def done(what: str, ep: dict[str, Any]) -> None:
        if progress is not None:
            progress(f"{what} episode {i + 1}: {ep['rate']:.1f} steps/s")

    for i in range(repeats):
        order = ("stack", "in-process") if i % 2 == 0 else ("in-process", "stack")
        for what in order:
            if what == "stack":
                stack.append(_stack_episode(seed, case))
                done(what, stack[-1])
            else:
                inproc.append(_inprocess_episode(seed, case))
                done(what, inproc[-1])
    iters = [x for ep in stack for x in ep["iters"]]
    iteration = float(np.median(iters)) if iters else float("nan")
    cmd = _pct([x for ep in stack for x in ep["cmd_hop"]])
    stack_rates = [ep["rate"] for ep in stack]
    inproc_rates = [ep["rate"] for ep in inproc]
    ratios = [a / b for a, b in zip(stack_rates, inproc_rates, strict=True)]
    return {
        "state_to_observation": _pct([x for ep in stack for x in ep["obs_hop"]]),
        "state_to_command": cmd,
        "controller_iteration_ms_median": round(iteration, 3),
        "inprocess_iteration_ms_median": round(
            float(np.median([ep["iteration_ms"] for ep in inproc])), 3
        ),
        "state_to_command_overhead_p50_ms": round(cmd["p50_ms"] - iteration, 3),
        "stack_steps_per_s": [round(r, 2) for r in stack_rates],
        "inprocess_steps_per_s": [round(r, 2) for r in inproc_rates],
        "rate_ratios": [round(r, 3) for r in ratios],
        "rate_ratio": round(float(np.median(ratios)), 3),
        "episode": {
            "stack_success": [ep["success"] for ep in stack],
            "inprocess_success": [ep["success"] for ep in inproc],
            "stack_sim_s": [ep["sim_s"] for ep in stack],
            "inprocess_sim_s": [ep["sim_s"] for ep in inproc],
        },
    }


def run_transport(count: int = 500, repeats: int = 3) -> dict[str, Any]:
    """The benchmark's JSON document (with the load averages: the machine may be shared)."""
    load_before = os.getloadavg()
    steps = len(TOPOLOGIES) * (len(MODELS) * len(DISPATCHES) + 1) + 2 * repeats
    progress = Progress(steps, "bench transport", file=sys.stderr)
    try:
        hops = measure_hops(count, progress=progress.step)
        stack = measure_stack(repeats=repeats, progress=progress.step)
    finally:
        progress.close()
    return {
        "hops": hops,
        "stack": stack,
        "machine": {
            "cpus": os.cpu_count(),
            "loadavg_1min_before": round(load_before[0], 2),
            "loadavg_1min_after": round(os.getloadavg()[0], 2),
        },
    }


if __name__ == "__main__":
    raise SystemExit(publish_main(sys.argv[1:]))
