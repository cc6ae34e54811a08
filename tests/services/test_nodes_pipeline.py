"""Bridge + observer + aip + disturbance nodes together over MemoryBus."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.schemas import (
    Ack,
    Command,
    Disturbance,
    InfoRequest,
    Observation,
    Plan,
    PlannerState,
    ResetReply,
    ResetRequest,
    RobotKeys,
    State,
)
from m3p2i_aip.services.aip.node import AipNode
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.disturbance import DisturbanceNode, DisturbanceScript
from m3p2i_aip.services.observer import ObserverNode
from m3p2i_aip.services.runtime import Bus, MemoryNetwork, Service

from tests.support import _watchdog, scenario_bundle, wait_for  # noqa: F401 (autouse fixture)

PP = scenario_bundle("push-pull")

KEYS = RobotKeys("r1")
GOAL = np.array([-3.75, -3.75, 0.0])


class Rig:
    """Nodes on one memory network, a test bus recording states, observations and plans."""

    def __init__(self) -> None:
        self.net = MemoryNetwork()
        self.nodes: list[Service] = []
        self.test = self.net.bus("test")
        self.states: list[State] = []
        self.observations: list[Observation] = []
        self.plans: list[Plan] = []
        self.test.subscribe(KEYS.state, State, self.states.append, queue_size=1024)
        self.test.subscribe(
            KEYS.observation, Observation, self.observations.append, queue_size=1024
        )
        self.test.subscribe(KEYS.plan, Plan, self.plans.append, queue_size=1024)

    def bus(self, name: str) -> Bus:
        return self.net.bus(name)

    def add(self, node: Service) -> Service:
        node.start()
        self.nodes.append(node)
        return node

    def hold_controller(self, after_observation: bool = False) -> None:
        """Answer every state with a zero command, so lockstep sim time advances.

        ``after_observation``: answer each state's observation instead, so that the
        observer sees every state (its latest-only State mailbox drops none).
        """

        def answer(msg: State | Observation) -> None:
            self.test.publish(
                KEYS.cmd,
                Command(
                    robot="r1",
                    episode=msg.episode,
                    ctrl=[0.0, 0.0, 0.0],
                    for_sim_time=msg.sim_time,
                ),
            )

        if after_observation:
            self.test.subscribe(KEYS.observation, Observation, answer, latest_only=True)
        else:
            self.test.subscribe(KEYS.state, State, answer, latest_only=True)

    def reset(self, **update: object) -> ResetReply:
        request = ResetRequest(scenario="push-pull", case="middle-corner", seed=0).model_copy(
            update=update
        )
        return self.test.get_one(KEYS.bridge_reset, request, ResetReply)

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.shutdown()
        self.test.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def bridge(rig: Rig, wait: float = 0.2) -> BridgeNode:
    node = BridgeNode(
        rig.bus("bridge"),
        SimBridge(PP),
        BridgeConfig(clock="lockstep", lockstep_wait=wait),
        robot="r1",
        health_period=0,
        owns_bus=True,
    )
    rig.add(node)
    return node


def test_observer_flags_goal_reached(rig: Rig) -> None:
    bridge(rig)
    observer = rig.add(ObserverNode(rig.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True))
    assert rig.reset(goal_pose=GOAL).ok
    assert wait_for(lambda: bool(rig.observations))
    first = rig.observations[-1]
    assert first.values == {"goal": 1} and first.episode == 1 and first.sim_time == 0.0
    # box on the goal, within delta (0.1 m < 0.15 m) and aligned
    assert rig.reset(goal_pose=GOAL, box_pose=GOAL + [0.1, 0.0, 0.05]).ok
    assert wait_for(lambda: rig.observations[-1].episode == 2)
    assert rig.observations[-1].values == {"goal": 0}
    assert isinstance(observer, ObserverNode) and observer.published >= 2
    # beyond delta: not at the goal
    assert rig.reset(goal_pose=GOAL, box_pose=GOAL + [0.2, 0.0, 0.05]).ok
    assert wait_for(lambda: rig.observations[-1].episode == 3)
    assert rig.observations[-1].values == {"goal": 1}


def test_aip_plans_push_pull_then_idle_success(rig: Rig) -> None:
    bridge(rig)
    rig.add(ObserverNode(rig.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True))
    aip = rig.add(AipNode(rig.bus("aip"), PP, robot="r1", health_period=0, owns_bus=True))
    rig.hold_controller(after_observation=True)  # every state observed: 1 Hz exactly
    assert rig.reset(goal_pose=GOAL).ok
    assert wait_for(lambda: bool(rig.plans))
    plan = rig.plans[0]
    assert plan.status == "action" and plan.episode == 1
    assert [a.action for a in plan.alternatives] == ["push", "pull"]
    assert [a.cost for a in plan.alternatives] == ["push", "pull"]
    assert plan.alternatives[0].params == {"obj": "box", "goal": [-3.75, -3.75]}
    # the goal came in the observations (the observer passes it on): the AIP takes no State
    assert wait_for(lambda: bool(rig.observations))  # the test's own copy may trail the plan
    assert rig.observations[0].extras["goal"].tolist() == [-3.75, -3.75]
    assert aip.bus.stats.get(KEYS.state).received == 0
    assert aip.bus.stats.get(KEYS.state_paced).received == 0
    # 1 Hz of sim time: sim time advances with the hold controller, the plan repeats
    assert wait_for(lambda: len(rig.plans) >= 2, timeout=5.0)
    assert rig.plans[1].sim_time - rig.plans[0].sim_time == pytest.approx(1.0, abs=0.05)
    state = rig.test.get_one(KEYS.planner_state, InfoRequest(), PlannerState)
    assert state.status == "action" and state.episode == 1
    assert state.beliefs["goal"].shape == (2,) and state.beliefs["goal"][1] > 0.9
    assert state.free_energies and all(np.isfinite(list(state.free_energies.values())))
    assert [a.action for a in state.alternatives] == ["push", "pull"]
    # the box reaches the goal: the plan changes at once
    move = Disturbance(robot="r1", kind="move_object", target="box", pose=GOAL + [0, 0, 0.05])
    assert rig.test.get_one(KEYS.bridge_disturbance, move, Ack).ok
    assert wait_for(lambda: rig.plans[-1].status == "idle_success", timeout=10.0)
    assert rig.plans[-1].alternatives == []
    assert isinstance(aip, AipNode)
    assert (
        rig.test.get_one(KEYS.planner_state, InfoRequest(), PlannerState).status == "idle_success"
    )


def test_disturbance_node_injects_and_runs_its_script(rig: Rig, tmp_path: Path) -> None:
    bridge_node = bridge(rig)
    script = tmp_path / "script.json"
    script.write_text(
        json.dumps(
            {
                "seed": 5,
                "disturbances": [
                    {
                        "at_time": 0.2,
                        "kind": "move_object",
                        "target": "box",
                        "random_free_place": True,
                    },
                    {"on_observation": {"goal": 0}, "kind": "steal", "target": "box"},
                ],
            }
        )
    )
    rig.add(ObserverNode(rig.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True))
    dist = DisturbanceNode(
        rig.bus("dist"),
        PP,
        DisturbanceScript.load(script),
        robot="r1",
        health_period=0,
        owns_bus=True,
    )
    rig.add(dist)
    sent: list[Disturbance] = []
    rig.test.subscribe(KEYS.disturbance, Disturbance, sent.append)
    assert rig.reset(goal_pose=GOAL).ok
    assert wait_for(lambda: bool(rig.states))
    start_box = rig.states[-1].qpos[2:4].copy()

    # on demand: validated and forwarded; the bridge moves the box
    ack = rig.test.get_one(
        KEYS.disturbance_inject,
        Disturbance(robot="r1", kind="move_object", target="box", pose=[1.0, -1.0, 0.05]),
        Ack,
    )
    assert ack.ok
    assert wait_for(lambda: np.allclose(rig.states[-1].qpos[2:4], [1.0, -1.0]), timeout=10.0)
    for bad, field in (
        (
            Disturbance(robot="r1", kind="move_object", target="dyn_obstacle", pose=[0, 0, 0]),
            "target",
        ),
        (Disturbance(robot="r9", kind="stop_obstacle", target="dyn_obstacle"), "robot"),
    ):
        ack = rig.test.get_one(KEYS.disturbance_inject, bad, Ack)
        assert not ack.ok and ack.error.startswith(field)
    # the injector's check passes, the bridge refuses: the reply is the bridge's verdict
    onto_robot = Disturbance(robot="r1", kind="move_object", target="box",
                             pose=np.r_[rig.states[-1].qpos[0:2], 0.05])  # fmt: skip
    ack = rig.test.get_one(KEYS.disturbance_inject, onto_robot, Ack)
    assert not ack.ok and ack.error == "pose: overlaps the box", ack  # the box onto the robot

    # scripted by observation: the box put on the goal is stolen at once (once per episode)
    move = Disturbance(robot="r1", kind="move_object", target="box", pose=GOAL + [0, 0, 0.05])
    assert rig.test.get_one(KEYS.bridge_disturbance, move, Ack).ok
    assert wait_for(lambda: any(d.kind == "steal" for d in sent), timeout=10.0)
    assert wait_for(lambda: rig.observations[-1].values == {"goal": 1}, timeout=10.0)
    # the observer's Observation and the test's State subscription are separate streams
    assert wait_for(lambda: np.linalg.norm(rig.states[-1].qpos[2:4] - GOAL[:2]) > 1.0)

    # scripted by time: sim time advances with commands, the box jumps to a random free place
    rig.hold_controller()
    assert wait_for(lambda: rig.states[-1].sim_time >= 0.3, timeout=10.0)

    def random_moves() -> list[Disturbance]:
        return [
            d for d in sent
            if d.kind == "move_object" and d.pose is not None and d.pose[0] != 1.0
            and not np.allclose(d.pose[:2], GOAL[:2])
        ]  # fmt: skip

    assert wait_for(lambda: len(random_moves()) == 1)  # the applied stream may trail the State
    moved = random_moves()
    box = moved[0].pose[:2]
    assert np.all(np.abs(box) < 3.95 - 0.2)
    assert not np.allclose(box, start_box)
    assert wait_for(lambda: np.allclose(rig.states[-1].qpos[2:4], box, atol=0.05), timeout=10.0)
    time.sleep(0.2)
    assert sum(d.kind == "steal" for d in sent) == 1
    assert bridge_node.disturbances >= 4


AT_TIME = {"at_time": 5.0, "kind": "stop_obstacle", "target": "dyn_obstacle"}
ON_OBS = {"on_observation": {"goal": 0}, "kind": "steal", "target": "box"}


@pytest.mark.parametrize(
    ("entries", "reads"),
    [
        ([], set()),
        ([AT_TIME], {KEYS.state_paced}),
        ([ON_OBS], {KEYS.observation}),
        ([ON_OBS | {"random_free_place": True}], {KEYS.state_paced, KEYS.observation}),
    ],
)
def test_disturbance_node_subscribes_what_its_script_reads(
    entries: list[dict[str, object]], reads: set[str]
) -> None:
    net = MemoryNetwork()
    script = DisturbanceScript.model_validate({"disturbances": entries})
    dist = DisturbanceNode(net.bus("dist"), PP, script, robot="r1", health_period=0, owns_bus=True)
    dist.start()
    test = net.bus("test")
    try:
        state = State(
            robot="r1", scenario="push-pull", episode=1, qpos=np.zeros(9), qvel=np.zeros(8)
        )
        test.publish(KEYS.state_paced, state)
        test.publish(KEYS.observation, Observation(robot="r1", episode=1, values={"goal": 1}))
        assert wait_for(lambda: all(dist.bus.stats.get(k).received == 1 for k in reads))
        time.sleep(0.1)
        for key in {KEYS.state_paced, KEYS.observation} - reads:
            assert dist.bus.stats.get(key).received == 0, key
    finally:
        dist.shutdown()
        test.close()


def test_aip_replans_at_once_when_the_observed_goal_moves(rig: Rig) -> None:
    aip = rig.add(AipNode(rig.bus("aip"), PP, robot="r1", health_period=0, owns_bus=True))

    def observe(t: float, goal: list[float]) -> None:
        rig.test.publish(
            KEYS.observation,
            Observation(
                robot="r1", episode=1, sim_time=t, values={"goal": 1}, extras={"goal": goal}
            ),
        )

    observe(0.0, [1.0, 2.0])
    assert wait_for(lambda: len(rig.plans) == 1)
    observe(0.04, [1.0, 2.0])  # within the planner period, same goal: no new plan
    observe(0.08, [-1.0, 0.5])  # the goal moved: planned at once
    assert wait_for(lambda: len(rig.plans) == 2)
    assert rig.plans[0].alternatives[0].params["goal"] == [1.0, 2.0]
    assert rig.plans[1].sim_time == pytest.approx(0.08)
    assert rig.plans[1].alternatives[0].params["goal"] == [-1.0, 0.5]
    assert isinstance(aip, AipNode) and aip.planned == 2
