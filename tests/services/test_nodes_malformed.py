"""Malformed payloads on every key and queryable of the nodes: rejected, counted, survived."""

from __future__ import annotations

import threading

import msgpack
import numpy as np
from m3p2i_aip.schemas import (
    Ack,
    Command,
    Disturbance,
    Health,
    InfoRequest,
    Observation,
    Plan,
    PlannerState,
    ResetReply,
    ResetRequest,
    RobotKeys,
    State,
    encode,
)
from m3p2i_aip.schemas.version import SCHEMA_VERSION
from m3p2i_aip.services.aip.node import AipNode
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.disturbance import DisturbanceNode, DisturbanceScript
from m3p2i_aip.services.observer import ObserverNode
from m3p2i_aip.services.runtime import Bus, MemoryNetwork, Service
from m3p2i_aip.services.runtime.bus import RawReply
from pydantic import BaseModel

from tests.support import _watchdog, scenario_bundle, wait_for  # noqa: F401 (autouse fixture)

PP = scenario_bundle("push-pull")

KEYS = RobotKeys("r1")


def bad_payloads(good: BaseModel) -> list[bytes]:
    """Random bytes, another message type, another schema version, NaN."""
    fields = msgpack.unpackb(encode(good))
    return [
        b"\xc1\xff\x00 not msgpack",
        bytes(np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8)),
        encode(Health(service="x", id="0", status="ok")),
        msgpack.packb(fields | {"schema_version": SCHEMA_VERSION + 1}),
        msgpack.packb(fields | {"sim_time": float("nan")}),
    ]


def raw_query(bus: Bus, key: str, payload: bytes) -> list[RawReply]:
    replies: list[RawReply] = []
    done = threading.Event()
    bus._get(key, payload, 1.0, replies.append, done.set)
    done.wait(2.0)
    return replies


STATE = State(
    robot="r1",
    scenario="push-pull",
    episode=1,
    qpos=np.zeros(9),
    qvel=np.zeros(8),
    extras={"goal": np.zeros(2)},
)
GOOD = {
    KEYS.cmd: Command(robot="r1", episode=1, ctrl=[0.0, 0.0, 0.0], for_sim_time=0.0),
    KEYS.bridge_disturbance: Disturbance(robot="r1", kind="stop_obstacle", target="dyn_obstacle"),
    KEYS.state_paced: STATE,
    KEYS.observation: Observation(
        robot="r1", episode=1, values={"goal": 1}, extras={"goal": np.zeros(2)}
    ),
    KEYS.bridge_reset: ResetRequest(scenario="push-pull", case="middle-corner"),
    KEYS.planner_state: InfoRequest(),
    KEYS.disturbance_inject: Disturbance(robot="r1", kind="stop_obstacle", target="dyn_obstacle"),
}
#: Valid messages the nodes must refuse by content (counted as rejected too).
SEMANTIC = {
    KEYS.cmd: [Command(robot="r1", episode=1, ctrl=[0.0, 0.0], for_sim_time=0.0)],
    KEYS.state_paced: [
        STATE.model_copy(update={"qpos": np.zeros(4), "extras": {}}),
        STATE.model_copy(update={"qpos": np.r_[np.zeros(5), 1.0, 0, 0, 0], "qvel": np.zeros(3)}),
    ],
    KEYS.observation: [
        Observation(robot="r1", episode=1, values={"nope": 0}, extras={"goal": np.zeros(2)}),
        Observation(robot="r1", episode=1, values={"goal": 7}, extras={"goal": np.zeros(2)}),
        # push-pull's planner takes the goal from the observation: none, or not (2,)
        Observation(robot="r1", episode=1, values={"goal": 1}),
        Observation(robot="r1", episode=1, values={"goal": 1}, extras={"goal": np.zeros(3)}),
    ],
}


def test_nodes_reject_count_and_keep_working() -> None:
    net = MemoryNetwork()
    bridge = BridgeNode(
        net.bus("bridge"),
        SimBridge(PP),
        BridgeConfig(clock="lockstep", lockstep_wait=0.2),
        robot="r1",
        health_period=0,
        owns_bus=True,
    )
    observer = ObserverNode(net.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True)
    aip = AipNode(net.bus("aip"), PP, robot="r1", health_period=0, owns_bus=True)
    # a script that reads both streams (an empty one subscribes neither); it never fires here
    script = DisturbanceScript.model_validate(
        {
            "disturbances": [
                {"at_time": 1e6, "kind": "stop_obstacle", "target": "dyn_obstacle"},
                {"on_observation": {"goal": 99}, "kind": "steal", "target": "box"},
            ]
        }
    )
    dist = DisturbanceNode(net.bus("dist"), PP, script, robot="r1", health_period=0, owns_bus=True)
    nodes: list[Service] = [bridge, observer, aip, dist]
    for node in nodes:
        node.start()
    test = net.bus("test")
    try:
        listeners = {
            KEYS.cmd: [bridge],
            # the paced States (not the AIP: its goal comes in the observations)
            KEYS.state_paced: [observer, dist],
            KEYS.observation: [aip, dist],
        }
        queryables = {
            KEYS.bridge_reset: bridge,
            KEYS.bridge_disturbance: bridge,
            KEYS.planner_state: aip,
            KEYS.disturbance_inject: dist,
        }
        #: who refuses the content-level (valid but wrong) messages of each key
        semantic_refusers = {
            KEYS.cmd: [bridge],
            KEYS.state_paced: [observer],
            KEYS.observation: [aip],
        }
        count: dict[tuple[str, str], int] = {}
        for key, subscribers in listeners.items():
            cases = [(p, subscribers) for p in bad_payloads(GOOD[key])]
            cases += [(encode(m), semantic_refusers[key]) for m in SEMANTIC.get(key, [])]
            for payload, refusers in cases:
                # one at a time: state subscriptions keep only the newest message
                test.put_bytes(key, payload)
                for node in refusers:
                    count[(node.name, key)] = count.get((node.name, key), 0) + 1
                    n = count[(node.name, key)]
                    assert wait_for(
                        lambda n=n, node=node, key=key: node.bus.stats.get(key).rejected >= n
                    ), (
                        node.name,
                        key,
                        n,
                    )
        for key, node in queryables.items():
            for payload in bad_payloads(GOOD[key]):
                replies = raw_query(test, key, payload)
                assert len(replies) == 1 and replies[0].payload is None and replies[0].error
            assert node.bus.stats.get(key).rejected == 5
        for node in nodes:
            assert all(s.handler_errors == 0 for s in node.bus.stats.snapshot().values())

        # every node still works: reset, state, observation, plan, queries
        plans: list[Plan] = []
        test.subscribe(KEYS.plan, Plan, plans.append)
        reply = test.get_one(KEYS.bridge_reset, GOOD[KEYS.bridge_reset], ResetReply)
        assert reply.ok
        assert wait_for(lambda: any(p.episode == reply.episode for p in plans))
        assert observer.published >= 1
        assert test.get_one(KEYS.planner_state, InfoRequest(), PlannerState).status == "action"
        assert test.get_one(KEYS.disturbance_inject, GOOD[KEYS.disturbance_inject], Ack).ok
        assert wait_for(lambda: bridge.disturbances == 1)
        health = [node.health() for node in nodes]
        assert all(h.status == "ok" for h in health)
        assert health[0].rejected[KEYS.cmd] >= 6
    finally:
        for node in nodes:
            node.shutdown()
        test.close()
