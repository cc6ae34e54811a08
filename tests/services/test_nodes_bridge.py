"""Bridge node over MemoryBus: lockstep protocol, realtime hold, resets, disturbances."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from m3p2i_aip.schemas import (
    Ack,
    Command,
    Disturbance,
    Estop,
    ResetReply,
    ResetRequest,
    RobotKeys,
    State,
)
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.runtime import Bus, MemoryNetwork

from tests.support import _watchdog, scenario_bundle, wait_for  # noqa: F401 (autouse fixture)

PP = scenario_bundle("push-pull")

KEYS = RobotKeys("r1")
RESET = ResetRequest(scenario="push-pull", case="middle-corner", seed=0)


@pytest.fixture
def rig() -> Iterator[Callable[[BridgeConfig], tuple[BridgeNode, Bus, list[State]]]]:
    nodes: list[BridgeNode] = []
    buses: list[Bus] = []

    def make(config: BridgeConfig) -> tuple[BridgeNode, Bus, list[State]]:
        net = MemoryNetwork()
        node = BridgeNode(
            net.bus("bridge"), SimBridge(PP), config, robot="r1", health_period=0, owns_bus=True
        )
        test = net.bus("test")
        states: list[State] = []
        test.subscribe(KEYS.state, State, states.append, queue_size=1024)
        node.start()
        nodes.append(node)
        buses.append(test)
        return node, test, states

    yield make
    for node in nodes:
        node.shutdown()
    for bus in buses:
        bus.close()


def command(state: State, ctrl: list[float], for_time: float | None = None) -> Command:
    return Command(
        robot="r1",
        episode=state.episode,
        ctrl=ctrl,
        for_sim_time=state.sim_time if for_time is None else for_time,
    )


def test_lockstep_one_period_per_command_and_republish(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=0.3))
    time.sleep(0.2)
    assert states == [], "nothing is published before the first reset"
    reply = test.get_one(KEYS.bridge_reset, RESET, ResetReply)
    assert reply.ok and reply.episode == 1
    assert wait_for(lambda: len(states) >= 1)
    first = states[-1]
    assert first.sim_time == 0.0 and first.episode == 1 and first.scenario == "push-pull"
    assert first.qpos.shape == (9,) and first.qvel.shape == (8,)
    assert {"goal", "dyn_pos", "dyn_vel", "box_pose"} <= set(first.extras)
    assert first.extras["goal"].shape == (2,) and first.extras["box_pose"].shape == (7,)

    times = [first.sim_time]
    for _ in range(4):
        last = states[-1]
        n = len(states)
        test.publish(KEYS.cmd, command(last, [1.0, 0.0, 0.0]))
        assert wait_for(lambda n=n, t=last.sim_time: len(states) > n and states[-1].sim_time > t)
        times.append(states[-1].sim_time)
    assert np.allclose(np.diff(times), 0.04, atol=1e-9)
    assert node.steps == 4
    assert states[-1].qpos[0] > first.qpos[0] + 0.01, "the robot moved along +x"

    # a command for another sim time or episode does not step; the state is republished
    last = states[-1]
    test.publish(KEYS.cmd, command(last, [1.0, 0.0, 0.0], for_time=last.sim_time + 1.0))
    test.publish(KEYS.cmd, command(last, [1.0, 0.0, 0.0]).model_copy(update={"episode": 7}))
    assert wait_for(lambda: node.republished >= 2, timeout=2.0)
    assert node.steps == 4
    assert all(s.sim_time == last.sim_time for s in states[-2:])
    assert states[-1].seq > last.seq
    np.testing.assert_array_equal(states[-1].qpos, last.qpos)


def test_lockstep_reset_interrupts_the_wait(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=5.0))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: bool(states))
    reply = test.get_one(KEYS.bridge_reset, RESET.model_copy(update={"seed": 3}), ResetReply)
    assert reply.ok and reply.episode == 2
    assert wait_for(lambda: states[-1].episode == 2, timeout=1.0)
    assert states[-1].sim_time == 0.0


def test_realtime_holds_the_robot_when_commands_stop(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="realtime", command_timeout=0.1, state_rate=100))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: len(states) >= 3)
    assert node.holding, "no command yet: held"
    episode = states[-1].episode
    end = time.monotonic() + 0.4
    while time.monotonic() < end:  # a controller answers newer and newer States
        t = states[-1].sim_time
        test.publish(
            KEYS.cmd, Command(robot="r1", episode=episode, ctrl=[1.0, 0.5, 0.0], for_sim_time=t)
        )
        time.sleep(0.02)
    assert not node.holding
    assert states[-1].qvel[0] > 0.5, "driving at about 1 m/s"
    assert wait_for(lambda: node.holding, timeout=1.0)
    time.sleep(0.2)  # the velocity actuators settle within a few tens of ms
    held = states[-1]
    assert np.abs(held.qvel[:2]).max() < 0.02
    time.sleep(0.2)
    assert np.abs(states[-1].qpos[:2] - held.qpos[:2]).max() < 0.01
    assert states[-1].sim_time > held.sim_time, "the world keeps running while held"


def test_reset_with_bad_positions_names_the_field(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=0.5))
    bad = {
        "robot_pose": RESET.model_copy(update={"robot_pose": np.array([9.0, 0.0, 0.0])}),
        "goal_pose": RESET.model_copy(update={"goal_pose": np.array([0.0, -7.0, 0.0])}),
        "box_pose": RESET.model_copy(update={"box_pose": np.array([2.0, 2.0, 0.05])}),
        "case": RESET.model_copy(update={"case": "nowhere"}),
        "scenario": RESET.model_copy(update={"scenario": "pick-place"}),
    }
    for field, request in bad.items():
        reply = test.get_one(KEYS.bridge_reset, request, ResetReply)
        assert not reply.ok and reply.episode == 0
        assert reply.error.startswith(f"{field}:"), reply.error
    assert node.episode == 0 and states == []
    good = RESET.model_copy(
        update={
            "robot_pose": np.array([1.0, 1.0, 0.0]),
            "box_pose": np.array([-1.0, 1.0, 0.05, np.cos(0.2), 0.0, 0.0, np.sin(0.2)]),
            "goal_pose": np.array([3.0, -3.0, 0.0]),
        }
    )
    assert test.get_one(KEYS.bridge_reset, good, ResetReply).ok
    assert wait_for(lambda: bool(states))
    s = states[-1]
    np.testing.assert_allclose(s.qpos[:4], [1.0, 1.0, -1.0, 1.0])
    np.testing.assert_allclose(s.extras["goal"], [3.0, -3.0])
    w, z = s.qpos[5], s.qpos[8]
    assert abs(2 * np.arctan2(z, w) - 0.4) < 1e-9


def test_disturbances_move_the_box_and_the_obstacle(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=0.2))
    applied: list[Disturbance] = []
    test.subscribe(KEYS.disturbance, Disturbance, applied.append)
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: bool(states))
    for ok in (
        Disturbance(robot="r1", kind="move_object", target="box", pose=[-2.0, 1.5, 0.3]),
        Disturbance(robot="r1", kind="start_obstacle", target="dyn_obstacle", velocity=[0.5, 0, 0]),
    ):
        ack = test.get_one(KEYS.bridge_disturbance, ok, Ack)
        assert ack.ok, ack
    assert node.disturbances == 2
    assert wait_for(lambda: len(applied) == 2)  # what the bridge applied, for everyone
    assert [d.kind for d in applied] == ["move_object", "start_obstacle"]
    assert wait_for(lambda: abs(states[-1].qpos[2] + 2.0) < 1e-9, timeout=1.0)
    s = states[-1]
    np.testing.assert_allclose(s.extras["box_pose"][:3], [-2.0, 1.5, 0.05])
    np.testing.assert_allclose(s.extras["dyn_vel"], [0.5, 0.0])
    # impossible ones are refused with the robot's reason, counted; the world is unchanged
    for bad, field in (
        (Disturbance(robot="r1", kind="move_object", target="box", pose=[9.0, 0.0, 0.0]), "pose"),
        (Disturbance(robot="r1", kind="move_object", target="dyn_obstacle", pose=[0.0, 0, 0]),
         "target"),
        (Disturbance(robot="r2", kind="stop_obstacle", target="dyn_obstacle"), "robot"),
        (Disturbance(robot="r1", kind="start_obstacle", target="dyn_obstacle",
                     velocity=[0.1, 0, 0], pose=[float(s.qpos[0]), float(s.qpos[1]), 0.05]),
         "pose"),  # onto the robot
        (Disturbance(robot="r1", kind="move_object", target="box", pose=[0, 0, 0, 1e300, 1e300,
                     0, 0]), "pose"),  # a quaternion that is not one
    ):  # fmt: skip
        ack = test.get_one(KEYS.bridge_disturbance, bad, Ack)
        assert not ack.ok and ack.error.startswith(f"{field}:"), (bad, ack)
    assert node.bus.stats.get(KEYS.bridge_disturbance).rejected == 5
    assert node.disturbances == 2 and len(applied) == 2


def test_commands_are_clamped_and_none_runs_ahead_of_the_clock(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=0.2))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: bool(states))
    assert node.limits is not None and node.limits[1][0] == 3.0  # the scenario's bounds
    first = states[-1]
    future = command(first, [1.0, 0.0, 0.0]).model_copy(update={"for_sim_time": 1e9})
    test.publish(KEYS.cmd, future)
    assert wait_for(lambda: node.bus.stats.get(KEYS.cmd).rejected == 1)
    assert node.steps == 0  # the world did not step on it
    test.publish(KEYS.cmd, command(first, [1e9, -1e9, 1.0]))
    assert wait_for(lambda: node.steps == 1)
    assert node.clamped == 1
    assert wait_for(lambda: states[-1].sim_time > first.sim_time)
    vel = states[-1].qvel[:2]
    assert np.all(np.abs(vel) <= 3.0 + 1e-6), vel  # at most the robot's 3 m/s


def test_the_emergency_stop_holds_until_cleared(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="realtime", state_rate=100))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: len(states) >= 3)
    assert test.get_one(KEYS.bridge_estop, Estop(robot="r1", reason="test"), Ack).ok
    assert node.estopped and node.holding
    for _ in range(5):
        test.publish(KEYS.cmd, command(states[-1], [2.0, 0.0, 0.0]))
    assert wait_for(lambda: node.bus.stats.get(KEYS.cmd).dropped >= 5)
    n = len(states)
    assert wait_for(lambda: len(states) >= n + 10)
    assert np.abs(states[-1].qvel[:2]).max() < 1e-3  # held still, commands dropped
    assert not test.get_one(KEYS.bridge_estop, Estop(robot="r2"), Ack).ok
    assert test.get_one(KEYS.bridge_estop, Estop(robot="r1", engage=False), Ack).ok
    assert not node.estopped
    test.publish(KEYS.cmd, command(states[-1], [2.0, 0.0, 0.0]))
    assert wait_for(lambda: states[-1].qvel[0] > 0.5)  # driving again


def test_realtime_states_report_the_command_latency(rig) -> None:
    """From the State a command answers to the tick that applied it, in sim time;
    ``None`` before the first command, after a reset and in lock-step."""
    node, test, states = rig(BridgeConfig(clock="realtime", state_rate=100))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: len(states) >= 10)
    assert all(s.command_latency is None for s in states)
    answered = states[-6]  # a State of about 50 ms ago
    test.publish(KEYS.cmd, command(answered, [0.5, 0.0, 0.0]))
    assert wait_for(lambda: states[-1].command_latency is not None, timeout=2.0)
    got = states[-1].command_latency
    newest = max(s.sim_time for s in states if s.command_latency is None)
    assert (
        got is not None and newest - answered.sim_time <= got <= newest - answered.sim_time + 0.03
    )
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: states[-1].episode == 2 and states[-1].command_latency is None)
    n = len(states)
    lock, test2, states2 = rig(BridgeConfig(clock="lockstep", lockstep_wait=0.2))
    assert test2.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: bool(states2))
    test2.publish(KEYS.cmd, command(states2[-1], [0.5, 0.0, 0.0]))
    assert wait_for(lambda: lock.steps >= 1)
    assert all(s.command_latency is None for s in states2) and len(states) > n


def test_a_stale_or_repeated_command_cannot_take_the_robot_back(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="realtime", state_rate=100))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: len(states) >= 20)
    new = command(states[-1], [1.0, 0.0, 0.0])
    old = command(states[-15], [-2.0, 0.0, 0.0])
    test.publish(KEYS.cmd, new)
    assert wait_for(lambda: not node.holding)
    for stale in (old, new):  # replayed: older than the one held, or the same again
        test.publish(KEYS.cmd, stale)
    assert wait_for(lambda: node.bus.stats.get(KEYS.cmd).dropped >= 2)
    assert wait_for(lambda: states[-1].qvel[0] > 0.5)  # still the newest command


def test_the_bridge_holds_at_once_when_its_controller_goes(rig) -> None:
    node, test, states = rig(BridgeConfig(clock="realtime", state_rate=100, command_timeout=5.0))
    token = test.declare_token(KEYS.liveliness("m3p2i", "0"))
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: len(states) >= 3)
    test.publish(KEYS.cmd, command(states[-1], [1.0, 0.0, 0.0]))
    assert wait_for(lambda: states[-1].qvel[0] > 0.5)
    token.close()  # the controller's process died: far sooner than the 5 s watchdog
    assert wait_for(lambda: node.holding, timeout=1.0)
    assert wait_for(lambda: abs(states[-1].qvel[0]) < 0.02, timeout=1.0)


def test_lockstep_with_a_controller_skipping_iterations_plays_the_plans_later_steps(rig) -> None:
    """A controller that answers one State in three (its plan kept for three periods):
    with ``play-plan`` the robot steps on the plan's rows 0, 1, 2, not on row 0 three
    times."""
    # the test answers its two States well within the wait (1 s); each skipped one costs it
    node, test, states = rig(BridgeConfig(clock="lockstep", lockstep_wait=1.0,
                                          lockstep_on_timeout="play-plan"))  # fmt: skip
    applied: list[list[float]] = []
    apply = node.bridge.apply_command
    node.bridge.apply_command = lambda c: (applied.append(list(c)), apply(c))[1]
    nu = PP.cfg.controller.nu
    assert test.get_one(KEYS.bridge_reset, RESET, ResetReply).ok
    assert wait_for(lambda: bool(states))
    for start in (0.0, 0.12):
        assert wait_for(lambda t=start: states[-1].sim_time >= t - 1e-9, timeout=5.0)
        state = states[-1]
        plan = np.zeros((6, nu))
        plan[:, 0] = 0.1 * np.arange(1, 7) + start
        cmd = command(state, list(plan[0])).model_copy(
            update={"plan": plan, "plan_start": state.sim_time, "plan_step": 0.04}
        )
        test.publish(KEYS.cmd, cmd)
    assert wait_for(lambda: len(applied) >= 6, timeout=10.0)
    firsts = [round(a[0], 6) for a in applied[:6]]
    assert firsts == [0.1, 0.2, 0.3, 0.22, 0.32, 0.42], firsts
    assert node.logic.plan_steps >= 4 and node.logic.steps == 2
