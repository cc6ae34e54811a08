"""Pick-place over the stack: the sim bridge, the state observer, the reactive hand on the
bus, a reactive episode over MemoryBus, and `m3p2i up pick-place` over Zenoh against the
in-process episode."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.cli.errors import UsageError
from m3p2i_aip.core.scenario import StateObservationError
from m3p2i_aip.scenarios.pick_place.hand import CubeHandScheduler, HandInputError
from m3p2i_aip.scenarios.pick_place.scenario import PickPlaceScenario, _holding
from m3p2i_aip.scenarios.pick_place.scene import CUBE_A, CUBE_B
from m3p2i_aip.scenarios.pick_place.world import (
    QPOS_CUBE_A,
    QPOS_CUBE_B,
    SENSOR_EXTRAS,
    PickPlaceWorld,
)
from m3p2i_aip.schemas import (
    Ack,
    Command,
    ControllerState,
    Disturbance,
    InfoRequest,
    Observation,
    Plan,
    PlanAlternative,
    ResetReply,
    ResetRequest,
    RobotKeys,
    State,
)
from m3p2i_aip.services.aip.node import AipConfig, AipNode
from m3p2i_aip.services.bridge import BridgeConfig, BridgeError, BridgeNode, SimBridge
from m3p2i_aip.services.disturbance import DisturbanceNode
from m3p2i_aip.services.launcher import StackConfig, stack_commands
from m3p2i_aip.services.loop import EpisodeResult
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions
from m3p2i_aip.services.observer import ObserverNode
from m3p2i_aip.services.runtime import MemoryNetwork, Service

from tests.support import episode, make_node, scenario_bundle, wait_for, watchdog

_watchdog = watchdog(240.0)

KEYS = RobotKeys("r1")
OPEN = {"reach": 1, "hold": 1, "preplace": 1, "placed": 1}


PP = scenario_bundle("pick-place")


@pytest.fixture(scope="module")
def scenario(pick_place: PickPlaceScenario) -> PickPlaceScenario:
    return pick_place


@pytest.fixture(scope="module")
def inproc_vanilla(scenario: PickPlaceScenario) -> EpisodeResult:
    """The in-process episode `m3p2i run pick-place --case vanilla --seed 1` runs."""
    return episode(scenario, "vanilla", 1)


def PickPlaceSimBridge(stick: bool = False) -> SimBridge:  # noqa: N802 (the bridge it names)
    """The simulated pick-place robot (every episode moving the stick with ``stick``)."""
    return SimBridge(PP, {"stick": True} if stick else {})


def world_of(bridge: SimBridge) -> PickPlaceWorld:
    world = bridge.world
    assert isinstance(world, PickPlaceWorld)
    return world


def observe(scenario: PickPlaceScenario, world: PickPlaceWorld) -> dict[str, int]:
    """The observation of ``world`` as the in-process loop reads it."""
    return scenario.observer()(State(
        robot="local", scenario="pick-place", episode=1, qpos=world.data.qpos,
        qvel=world.data.qvel, extras=world.read()[2],
    ))  # fmt: skip


def reset(bridge: SimBridge, case: str = "vanilla", seed: int = 2, **kw: object) -> int:
    return bridge.reset(ResetRequest(scenario="pick-place", case=case, seed=seed, **kw))


def to_state(bridge: SimBridge) -> State:
    qpos, qvel, extras, sim_time = bridge.read_state()
    return State(
        robot="r1", scenario="pick-place", episode=bridge.episode, sim_time=sim_time,
        qpos=qpos, qvel=qvel, extras=extras,
    )  # fmt: skip


def set_fingers(world: PickPlaceWorld, q: float) -> None:
    for name in ("finger_joint_left", "finger_joint_right"):
        world.data.qpos[world.model.joint(name).qposadr[0]] = q
    mujoco.mj_forward(world.model, world.data)


# -- bridge -----------------------------------------------------------------------------
def test_bridge_reset_state_and_commands(scenario: PickPlaceScenario) -> None:
    bridge = PickPlaceSimBridge()
    with pytest.raises(BridgeError) as err:
        bridge.read_state()
    assert err.value.field == "episode"
    assert reset(bridge) == 1
    qpos, qvel, extras, t = bridge.read_state()
    assert qpos.shape == (23,) and qvel.shape == (21,) and t == 0.0
    start = scenario.start_of("vanilla", 2)
    np.testing.assert_array_equal(qpos[QPOS_CUBE_A], start.cube_a)
    np.testing.assert_array_equal(qpos[QPOS_CUBE_B], start.cube_b)
    assert set(SENSOR_EXTRAS) | {"stick_pos", "stick_vel", "place_error"} <= set(extras)
    np.testing.assert_allclose(extras["cube_a_pos"], start.cube_a[:3], atol=1e-9)
    assert extras["reactive"][0] == 0.0 and extras["episode_seed"][0] == 2.0
    assert extras["cube_moves"][0] == 0.0 and extras["stick_hits"][0] == 0.0
    for bad in (np.zeros(7), np.full(9, np.nan)):
        with pytest.raises(BridgeError) as err:
            bridge.apply_command(bad)
        assert err.value.field == "ctrl"
    bridge.apply_command(np.r_[np.full(7, 0.3), 1.5, 1.5])
    bridge.advance(0.04)
    q1, _, _, t1 = bridge.read_state()
    assert t1 == pytest.approx(0.04) and q1[0] > qpos[0] + 0.005, "joint 1 turned"
    bridge.hold()
    bridge.advance(0.2)
    q2 = bridge.read_state()[0]
    bridge.advance(0.04)
    assert np.abs(bridge.read_state()[0][:7] - q2[:7]).max() < 2e-3, "held still"
    assert reset(bridge, "reactive", 7) == 2
    extras = bridge.read_state()[2]
    assert extras["reactive"][0] == 1.0 and extras["episode_seed"][0] == 7.0
    assert bridge.read_state()[3] == 0.0


def test_bridge_hold_keeps_a_held_cube() -> None:
    """Holding (stale commands) stops the arm but keeps the grip: with the finger channels
    at zero too the cube fell out of the hand within 0.2 s."""
    bridge = PickPlaceSimBridge()
    reset(bridge)
    world = world_of(bridge)
    _holding(world)  # cube A squeezed between the fingers, in the air
    squeeze = np.r_[np.full(7, 0.3), -1.5, -1.5]
    bridge.apply_command(squeeze)
    bridge.hold()
    before = world.sensor("ee_pos")
    bridge.advance(0.5)
    assert np.abs(world.data.qvel[:7]).max() < 1e-2  # the arm stopped
    np.testing.assert_allclose(world.sensor("ee_pos"), before, atol=5e-3)  # sags 3 mm
    gap = world.sensor("cube_a_pos") - world.sensor("ee_pos")
    assert np.linalg.norm(gap) < 3e-3  # still in the hand
    # a new episode starts with the fingers idle, not with the last grip
    reset(bridge)
    bridge.hold()
    world = world_of(bridge)
    q0 = world.data.qpos[7:9].copy()
    bridge.advance(0.2)
    np.testing.assert_allclose(world.data.qpos[7:9], q0, atol=1e-4)


def test_bridge_refuses_bad_resets_and_keeps_the_episode() -> None:
    bridge = PickPlaceSimBridge()
    reset(bridge)
    world = bridge.world
    cases = [
        (ResetRequest(scenario="push-pull", case="vanilla"), "scenario"),
        (ResetRequest(scenario="pick-place", case="kitchen"), "case"),
        (ResetRequest(scenario="pick-place", case="vanilla", box_pose=np.zeros(3)), "box_pose"),
        (ResetRequest(scenario="pick-place", case="vanilla", goal_pose=np.zeros(3)), "goal_pose"),
    ]
    for request, field in cases:
        for call in (bridge.check_reset, bridge.reset):
            with pytest.raises(BridgeError) as err:
                call(request)
            assert err.value.field == field, (request, err.value)
    assert "vanilla" in str(pytest.raises(BridgeError, bridge.reset, cases[1][0]).value)
    assert bridge.world is world and bridge.episode == 1


def test_bridge_moves_cubes_and_refuses_bad_disturbances() -> None:
    bridge = PickPlaceSimBridge()
    reset(bridge)
    world = world_of(bridge)
    yaw = 0.3
    pose = np.array([0.05, -0.15, 1.025, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    bridge.apply_disturbance(Disturbance(robot="r1", kind="move_object", target=CUBE_A, pose=pose))
    np.testing.assert_allclose(world.cube_pose(CUBE_A), pose, atol=1e-12)
    b_quat = world.cube_pose(CUBE_B)[3:]
    bridge.apply_disturbance(
        Disturbance(robot="r1", kind="steal", target=CUBE_B, pose=np.array([-0.1, 0.3, 1.1]))
    )
    np.testing.assert_allclose(world.cube_pose(CUBE_B)[:3], [-0.1, 0.3, 1.1])
    np.testing.assert_allclose(world.cube_pose(CUBE_B)[3:], b_quat, atol=1e-9)
    assert bridge.read_state()[2]["cube_moves"][0] == 2.0
    bad = [
        (Disturbance(robot="r1", kind="stop_obstacle", target="stick"), "kind"),
        (Disturbance(robot="r1", kind="move_object", target="box", pose=pose), "target"),
        (Disturbance(robot="r1", kind="steal", target=CUBE_A), "pose"),
        (
            Disturbance(
                robot="r1", kind="move_object", target=CUBE_A, pose=np.array([0.9, 0, 1.1])
            ),
            "pose",
        ),
        (
            Disturbance(
                robot="r1", kind="move_object", target=CUBE_A, pose=np.array([0.0, 0, 0.5])
            ),
            "pose",
        ),
        (
            Disturbance(
                robot="r1", kind="move_object", target=CUBE_A, pose=np.array([-0.1, 0.3, 1.1])
            ),
            "pose",
        ),
    ]
    before = world.cube_pose(CUBE_A)
    for disturbance, field in bad:
        with pytest.raises(BridgeError) as err:
            bridge.apply_disturbance(disturbance)
        assert err.value.field == field, (disturbance, err.value)
    np.testing.assert_array_equal(world.cube_pose(CUBE_A), before)
    assert "overlap" in str(err.value)
    assert world.cube_moves == 2


# -- observer ---------------------------------------------------------------------------
def test_observer_matches_the_in_process_observe(scenario: PickPlaceScenario) -> None:
    bridge = PickPlaceSimBridge()
    reset(bridge)
    world = world_of(bridge)
    observer = scenario.observer()
    edge = scenario.cfg.scene.cube_edge
    seen: list[dict[str, int]] = []
    sensors = {n: s for n, s in world.layout.slices.items()}

    def check() -> None:
        got = observer(to_state(bridge))
        from m3p2i_aip.scenarios.pick_place.observer import observe_sensordata

        assert got == observe_sensordata(world.data.sensordata, world.layout, scenario.cfg.observer)
        assert sensors  # the world's own sensordata, as in-process
        seen.append(got)

    def yaw_quat(yaw: float) -> np.ndarray:
        return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])

    check()  # the start
    ee = world.ee_pos()
    world.place_cube(CUBE_A, ee, world.cube_pose(CUBE_A)[3:7])
    check()  # the grasp point at cube A, fingers open: reached
    set_fingers(world, edge / 2)
    check()  # the fingers on the cube: held
    set_fingers(world, 0.04)
    b = world.cube_pose(CUBE_B)
    b_yaw = 2 * np.arctan2(b[6], b[3])
    world.place_cube(CUBE_A, b[:3] + [0, 0, edge], yaw_quat(float(b_yaw)))
    check()  # on top of B, gripper open: placed
    h = scenario.cfg.observer.preplace_height
    world.place_cube(CUBE_A, b[:3] + [0, 0, h], yaw_quat(float(b_yaw)))
    check()  # above B
    for factor in ("reach", "hold", "preplace", "placed"):
        assert any(o[factor] == 0 for o in seen), (factor, seen)
    assert seen[0] == OPEN

    state = to_state(bridge)
    broken = [
        ({k: v for k, v in state.extras.items() if k != "cube_b_quat"}, "cube_b_quat"),
        ({**state.extras, "ee_pos": np.zeros(2)}, "ee_pos"),
        ({**state.extras, "fingertip_left_pos": np.full(3, np.nan)}, "fingertip_left_pos"),
        ({**state.extras, "cube_a_quat": np.zeros(4)}, "cube_a_quat"),
    ]
    for extras, name in broken:
        with pytest.raises(StateObservationError, match=name):
            observer(state.model_copy(update={"extras": extras}))


# -- the reactive hand on the bus -------------------------------------------------------
def test_cube_hand_scheduler_pairs_decides_as_in_process_and_waits(
    scenario: PickPlaceScenario,
) -> None:
    bridge = PickPlaceSimBridge()
    reset(bridge, "reactive", 2)
    world = world_of(bridge)
    sched = CubeHandScheduler("r1")
    state = to_state(bridge)
    obs = Observation(robot="r1", episode=1, sim_time=0.0, values=observe(scenario, world))
    assert sched.on_observation(obs) == []  # waits for its State
    assert sched.on_state(state) == []  # paired: the gripper is far from cube A
    assert sched.hand is not None and sched.hand.stage == 0
    # cube A just under the grasp point (as if reached)
    ee = world.ee_pos()
    world.place_cube(CUBE_A, ee - [0, 0, 0.03], world.cube_pose(CUBE_A)[3:7])
    sent = sched.on_state(to_state(bridge)) + sched.on_observation(
        Observation(robot="r1", episode=1, sim_time=0.0, values=OPEN)
    )
    assert len(sent) == 1
    move = sent[0]
    assert (move.kind, move.target) == ("move_object", CUBE_A)
    assert move.pose is not None
    # until a State shows the move applied the hand decides nothing more
    stale = to_state(bridge).model_copy(update={"sim_time": 0.04})
    assert sched.on_state(stale) == []
    assert (
        sched.on_observation(Observation(robot="r1", episode=1, sim_time=0.04, values=OPEN)) == []
    )
    assert sched._wait_moves == 1.0  # noqa: SLF001
    bridge.apply_disturbance(move)
    np.testing.assert_array_equal(world.cube_pose(CUBE_A), move.pose)  # bit for bit
    applied = to_state(bridge).model_copy(update={"sim_time": 0.08})
    sched.on_state(applied)
    sched.on_observation(Observation(robot="r1", episode=1, sim_time=0.08, values=OPEN))
    assert sched._wait_moves is None  # noqa: SLF001
    # bad input is refused by name; a vanilla episode gets no hand
    with pytest.raises(HandInputError, match="hold"):
        sched.on_observation(Observation(robot="r1", episode=1, values={"goal": 1}))
    unflagged = {k: v for k, v in applied.extras.items() if k != "reactive"}
    with pytest.raises(HandInputError, match="reactive"):
        CubeHandScheduler("r1").on_state(applied.model_copy(update={"extras": unflagged}))
    reset(bridge, "vanilla", 2)
    calm = CubeHandScheduler("r1")
    calm.on_state(to_state(bridge))
    assert calm.hand is None


def test_options_name_the_bad_field(tmp_path) -> None:  # type: ignore[no-untyped-def]
    script = tmp_path / "s.json"
    script.write_text(json.dumps({"disturbances": [
        {"at_time": 1.0, "kind": "stop_obstacle", "target": "dyn_obstacle"}]}))  # fmt: skip
    net = MemoryNetwork()
    bad = [
        ("disturbance", ["--scenario", "pick-place", "--script", str(script)], "--script"),
        ("disturbance", ["--scenario", "kitchen"], "scenario"),
        ("bridge", ["--scenario", "pick-place", "--autostart", "kitchen,1"], "--autostart"),
        ("m3p2i", ["--scenario", "pick-place", "--plan-sync"], "--plan-sync"),
    ]
    for name, argv, field in bad:
        with pytest.raises(UsageError) as err:
            make_node(name, argv, net.bus("x"))
        assert err.value.field == field, err.value
    assert isinstance(
        make_node("bridge", ["--scenario", "pick-place", "--autostart", "shelf,1"], net.bus("b")),
        BridgeNode,
    )
    with pytest.raises(ValueError, match="plan_sync"):
        ControllerOptions(plan_sync=True, pace="realtime")
    for text, words in (
        ("{nope", "not JSON"),
        ("[1]", "a JSON object"),
        ('{"sampling": {"fine_samples": 5}}', "sampling.fine_samples"),
        ('{"sampling": {"fine": -1}}', "sampling.fine"),
        ('{"weights": {"wave": 1}}', "weights.wave"),
    ):
        with pytest.raises(UsageError) as err:
            make_node(
                "m3p2i", ["--scenario", "pick-place", "--scenario-config", text], net.bus("c")
            )
        assert err.value.field == "scenario-config" and words in str(err.value), err.value
    text = '{"sampling": {"fine_samples": 40}, "weights": {"place": 12}}'
    node = make_node(
        "m3p2i",
        ["--scenario", "pick-place", "--no-remote", "--threads", "1", "--scenario-config", text],
        net.bus("c"),
    )
    assert isinstance(node, ControllerNode)
    cfg = node.logic.scenario.cfg
    assert isinstance(cfg, type(PP.cfg))
    assert cfg.sampling.fine_samples == 40 and cfg.weights.place == 12
    assert cfg.weights.reach == PP.cfg.weights.reach  # the rest default
    assert node.logic.spec["config"]["sampling"]["fine_samples"] == 40  # what workers rebuild


def test_up_checks_the_scenario_config_at_start(capsys: pytest.CaptureFixture[str]) -> None:
    """``m3p2i up --scenario-config`` stops before starting anything, naming the field;
    a good one reaches the controller's command line."""
    from m3p2i_aip.cli.main import main

    assert main(["up", "pick-place", "--scenario-config", '{"sampling": {"fine": 0}}']) == 2
    assert "error: scenario-config: sampling.fine" in capsys.readouterr().err
    good = '{"sampling": {"fine_samples": 40}}'
    children = dict(
        stack_commands(StackConfig("pick-place", "tcp/1.2.3.4:5", scenario_config=good), PP)
    )
    ctrl = children["m3p2i"]
    assert ctrl[ctrl.index("--scenario-config") + 1] == good
    assert "--scenario-config" not in children["bridge"]


def test_nodes_reject_and_count_malformed_pick_place_messages() -> None:
    net = MemoryNetwork()
    bridge = PickPlaceSimBridge()
    services: list[Service] = [
        BridgeNode(net.bus("bridge"), bridge, BridgeConfig(clock="lockstep"), robot="r1",
                   health_period=0, owns_bus=True),
        ObserverNode(net.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True),
        DisturbanceNode(net.bus("dist"), PP, robot="r1", health_period=0, owns_bus=True),
    ]  # fmt: skip
    test = net.bus("test")
    try:
        for node in services:
            node.start()
        assert test.get_one(
            KEYS.bridge_reset, ResetRequest(scenario="pick-place", case="vanilla"), ResetReply
        ).ok
        bad_cmd = Command(robot="r1", episode=1, ctrl=np.zeros(3), for_sim_time=0)
        bad_state = State(robot="r1", scenario="pick-place", episode=1, qpos=np.zeros(9),
                          qvel=np.zeros(8))  # fmt: skip
        bad_obs = Observation(robot="r1", episode=1, values={"goal": 1})
        bad_move = Disturbance(robot="r1", kind="steal", target="box")
        ack = test.get_one(
            KEYS.disturbance_inject, Disturbance(robot="r1", kind="steal", target="box"), Ack
        )
        assert not ack.ok and ack.error.startswith("target:"), ack
        ack = test.get_one(
            KEYS.disturbance_inject, Disturbance(robot="r1", kind="steal", target=CUBE_A), Ack
        )
        assert not ack.ok and ack.error.startswith("pose:"), ack

        def rejected(node: Service, key: str) -> int:
            return node.bus.stats.get(key).rejected

        b, o, d = services
        # State and Observation mailboxes keep the latest message: a valid State the
        # bridge publishes can replace a bad one before it is read, so each bad
        # message is sent again until its receiver has rejected (and counted) one
        checks = [
            (b, KEYS.cmd, bad_cmd), (o, KEYS.state_paced, bad_state),
            (d, KEYS.state_paced, bad_state), (d, KEYS.observation, bad_obs),
        ]  # fmt: skip
        for node, key, msg in checks:

            def counted(node: Service = node, key: str = key, msg: object = msg) -> bool:
                if rejected(node, key) >= 1:
                    return True
                test.publish(key, msg)
                return False

            assert wait_for(counted), (node.name, key, node.bus.stats.snapshot())
        ack = test.get_one(KEYS.bridge_disturbance, bad_move, Ack)
        assert not ack.ok and ack.error.startswith("target:"), ack
        assert b.bus.stats.get(KEYS.bridge_disturbance).rejected == 1
        assert world_of(bridge).cube_moves == 0
    finally:
        for node in reversed(services):
            node.shutdown()
        test.close()


# -- episodes ---------------------------------------------------------------------------
def test_controller_state_lists_the_sampled_alternatives() -> None:
    """A plan of one (prePlace) is sampled as two (the fine copy): ``controller/state``
    lists both, one weight share each, and the shares sum to 1."""
    net = MemoryNetwork()
    bridge = PickPlaceSimBridge()
    reset(bridge, "vanilla", 1)
    opts = ControllerOptions(pace="lockstep", remote=False, threads=1)
    client = net.bus("client")
    cmds: list[Command] = []
    client.subscribe(KEYS.cmd, Command, cmds.append, queue_size=16)
    with ControllerNode(net.bus("ctl"), PP, robot="r1", options=opts, health_period=0):
        client.publish(KEYS.plan, Plan(
            robot="r1", episode=bridge.episode, status="action",
            alternatives=[PlanAlternative(action="prePlace", params={"obj": "cube"}, cost="prePlace")],
        ))  # fmt: skip
        client.publish(KEYS.state, to_state(bridge))
        assert wait_for(lambda: bool(cmds), timeout=20.0)
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
    sampling = PP.cfg.sampling
    fine = {"obj": "cube", "noise": sampling.fine}
    assert [(a.action, a.params, a.cost) for a in cs.alternatives] == [
        ("prePlace", {"obj": "cube"}, "prePlace"),
        ("prePlace", fine, "prePlace"),
    ]
    assert cs.weight_shares.shape == cs.eta.shape == (2,)
    assert cs.weight_shares.sum() == pytest.approx(1.0)


class Stack:
    """The five pick-place services on one memory network (lock-step, plans synced)."""

    def __init__(self, seed: int) -> None:
        self.net = MemoryNetwork()
        self.bridge = PickPlaceSimBridge()
        self.bridge_node = BridgeNode(
            self.net.bus("bridge"), self.bridge,
            BridgeConfig(clock="lockstep", lockstep_wait=0.5), robot="r1", health_period=0,
            owns_bus=True,
        )  # fmt: skip
        self.disturbance = DisturbanceNode(
            self.net.bus("dist"), PP, robot="r1", health_period=0, owns_bus=True
        )
        options = ControllerOptions(pace="lockstep", remote=False, seed=seed, plan_sync=True)
        self.nodes: list[Service] = [
            self.bridge_node,
            ObserverNode(self.net.bus("obs"), PP, robot="r1", health_period=0, owns_bus=True),
            AipNode(
                self.net.bus("aip"), PP, AipConfig(every_observation=True), robot="r1",
                health_period=0, owns_bus=True,
            ),
            self.disturbance,
            ControllerNode(
                self.net.bus("ctrl"), PP, robot="r1", options=options, health_period=0,
                owns_bus=True,
            ),
        ]  # fmt: skip
        self.test = self.net.bus("test")
        self.sent: list[Disturbance] = []
        self.states: list[State] = []
        self.test.subscribe(KEYS.disturbance, Disturbance, self.sent.append, queue_size=64)
        self.test.subscribe(KEYS.state, State, self.states.append, latest_only=True)
        for node in self.nodes:
            node.start()

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.shutdown()
        self.test.close()


@pytest.fixture
def stack() -> Iterator[Stack]:
    s = Stack(seed=5)
    yield s
    s.close()


def test_reactive_hand_over_the_memory_bus(stack: Stack, scenario: PickPlaceScenario) -> None:
    """Seed 5 over the bus: the three cube moves are sent in order and applied; the first is
    the in-process loop's (until then the lock-step episodes are the same)."""
    reply = stack.test.get_one(
        KEYS.bridge_reset, ResetRequest(scenario="pick-place", case="reactive", seed=5), ResetReply
    )
    assert reply.ok
    assert wait_for(
        lambda: (
            (stack.bridge_node.disturbances >= 3 and len(stack.sent) >= 3)  # sent may trail
            or (bool(stack.states) and stack.states[-1].sim_time > 16.0)
        ),
        timeout=150.0,
    )
    assert [(d.kind, d.target) for d in stack.sent] == [
        ("move_object", CUBE_A),
        ("steal", CUBE_A),
        ("move_object", CUBE_B),
    ]
    assert world_of(stack.bridge).cube_moves == 3 and stack.bridge_node.disturbances == 3
    stats = stack.disturbance.bus.stats.snapshot()
    assert sum(st.rejected + st.handler_errors for st in stats.values()) == 0, stats
    inproc = episode(scenario, "reactive", 5, timeout=stack.sent[0].sim_time + 0.1)
    first = inproc.value("disturbances")[0]
    assert first["name"] == "move_a_reaching"
    assert stack.sent[0].sim_time == pytest.approx(first["time"], abs=1e-6)
    assert stack.sent[0].pose is not None
    np.testing.assert_allclose(stack.sent[0].pose[:3], first["to"], atol=1e-4)


def test_up_pick_place_over_zenoh_repeats_the_in_process_episode(
    tmp_path, inproc_vanilla: EpisodeResult
) -> None:
    endpoint = free_loopback_endpoint()
    out_json = tmp_path / "up.json"
    cmd = [sys.executable, "-m", "m3p2i_aip.cli.main", "up", "pick-place", "--case", "vanilla",
           "--seed", "1", "--until-done", "--quiet", "--listen", endpoint, "--json", str(out_json)]  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=200)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "result: SUCCESS" in out and "grasp=" in out
    doc = json.loads(out_json.read_text())
    ref = inproc_vanilla.to_json()
    assert inproc_vanilla.success and doc["success"]
    assert doc["scenario"] == "pick-place" and doc["case"] == "vanilla"
    # lock-step with plans synced: the same episode as in-process
    assert doc["time"] == pytest.approx(ref["time"], abs=1e-6)
    assert doc["pos_error_at_success"] == pytest.approx(ref["pos_error_at_success"], abs=1e-5)
    assert doc["grasp"] == ref["grasp"] and doc["grasp_tilt"] == ref["grasp_tilt"]
    assert doc["collisions"] == ref["collisions"] == 0
    assert [(p["time"], [a["action"] for a in p["alternatives"]]) for p in doc["plans"]][
        : len(ref["plans"])
    ] == [(p["time"], [a["action"] for a in p["alternatives"]]) for p in ref["plans"]]
    assert doc["config"]["transport"] == "zenoh" and doc["disturbances"] == []
    assert time.monotonic() - t0 < 200


def test_the_stack_moves_the_stick_with_stick(capsys: pytest.CaptureFixture[str]) -> None:
    """``--stick`` is a pick-place episode option: ``up`` sends it with every reset and a
    bridge's ``--stick`` makes it the default of its episodes (as ``run pick-place
    --stick``); push-pull has no stick, for ``up`` nor for the bridge."""
    from m3p2i_aip.cli.main import main

    assert main(["up", "push-pull", "--stick"]) == 2
    assert "unrecognized arguments: --stick" in capsys.readouterr().err
    net = MemoryNetwork()
    with pytest.raises(SystemExit):
        make_node("bridge", ["--scenario", "push-pull", "--stick"], net.bus("x"))
    node = make_node("bridge", ["--scenario", "pick-place", "--stick"], net.bus("y"))
    assert isinstance(node, BridgeNode) and isinstance(node.bridge, SimBridge)
    sim = node.bridge
    sim.reset(ResetRequest(scenario="pick-place", case="reactive", seed=0))
    assert np.linalg.norm(sim.read_state()[2]["stick_vel"]) > 0.05  # m/s, crossing
    parked = PickPlaceSimBridge()
    parked.reset(ResetRequest(scenario="pick-place", case="reactive", seed=0))
    assert np.linalg.norm(parked.read_state()[2]["stick_vel"]) == 0.0
    moving = PickPlaceSimBridge()
    moving.reset(
        ResetRequest(scenario="pick-place", case="reactive", seed=0, options={"stick": True})
    )
    assert np.linalg.norm(moving.read_state()[2]["stick_vel"]) > 0.05
