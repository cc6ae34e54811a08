"""Latency prediction of the realtime controller: the state and the environment ahead."""

from __future__ import annotations

import copy
import time

import mujoco
import numpy as np
import pytest
from m3p2i_aip.core.m3p2i.rollout import advance_state, get_state
from m3p2i_aip.core.types import EnvState
from m3p2i_aip.schemas import ControllerState, InfoRequest
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions
from m3p2i_aip.services.runtime import MemoryNetwork

from tests.services.test_controller_node_bus import KEYS, Commands, plan, state
from tests.support import make_node, request_for, scenario_bundle, watchdog

_watchdog = watchdog(25.0)


def test_advance_state_steps_the_model_under_the_control() -> None:
    sc = scenario_bundle("pick-place")
    model = copy.deepcopy(sc.rollout_model)
    ts = float(model.opt.timestep)
    data = mujoco.MjData(model)
    world = sc.new_world(request_for(sc, "vanilla", 0))
    s0 = sc.rollout_state(world.data.qpos, world.data.qvel, world.time)
    ctrl = np.r_[0.4, -0.3, 0.2, 0.3, 0.0, -0.2, 0.5, 0.0, 0.0]  # rad/s
    assert advance_state(model, data, s0, ctrl, 0.0) is s0
    # whole steps: the same as stepping by hand
    ahead = advance_state(model, data, s0, ctrl, 3 * ts)
    ref = mujoco.MjData(model)
    mujoco.mj_setState(model, ref, s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ref.ctrl[:] = ctrl
    for _ in range(3):
        mujoco.mj_step(model, ref)
    assert np.array_equal(ahead, get_state(model, ref))
    # a remainder: the time is exact, the model's timestep restored, the joints moved
    # the way the joint-velocity actuators drive them, at most ctrl x duration
    part = advance_state(model, data, s0, ctrl, 3.5 * ts)
    assert part[0] == pytest.approx(s0[0] + 3.5 * ts, abs=1e-12)
    assert model.opt.timestep == ts
    qpos = slice(1, 1 + 7)
    moved, driven = part[qpos] - s0[qpos], ctrl[:7] != 0
    assert np.all(np.sign(moved[driven]) == np.sign(ctrl[:7][driven]))
    assert np.all(np.abs(moved[driven]) <= 1.05 * np.abs(ctrl[:7][driven]) * 3.5 * ts)
    three = ahead[qpos] - s0[qpos]
    assert np.all(np.abs(moved[driven]) > np.abs(three[driven]))  # further than 3 steps


def test_env_ahead_moves_the_moving_points_only() -> None:
    env = EnvState(
        time=1.0,
        values={
            "stick_pos": np.array([0.5, -0.4, 0.3]),
            "stick_vel": np.array([0.0, 0.2, 0.0]),
            "dyn_pos": np.array([1.0, 2.0]),
            "dyn_vel": np.array([-1.0, 0.5]),
            "goal_pos": np.array([1.0, 1.0]),  # no velocity: as it is
            "odd_pos": np.array([1.0, 1.0]),
            "odd_vel": np.array([1.0, 1.0, 1.0]),  # not its shape: as it is
        },
    )
    out = env.ahead(0.05)
    assert out.time == pytest.approx(1.05)
    assert np.allclose(out.values["stick_pos"], [0.5, -0.39, 0.3])
    assert np.allclose(out.values["dyn_pos"], [0.95, 2.025])
    for key in ("goal_pos", "odd_pos", "stick_vel", "dyn_vel"):
        assert np.array_equal(out.values[key], env.values[key])
    assert np.array_equal(env.values["stick_pos"], [0.5, -0.4, 0.3])  # not mutated


@pytest.mark.parametrize(
    ("pace", "predict", "predicts"),
    [
        ("realtime", True, True),
        ("realtime", False, False),
        ("realtime", None, False),  # push-pull's default
        ("lockstep", True, False),
    ],
)
def test_realtime_controller_plans_from_the_predicted_state(
    pace: str, predict: bool | None, predicts: bool
) -> None:
    """In realtime the node measures its latency and rolls out from that far ahead
    (``predicted_ahead``, ms, in ``controller/state``); without prediction or in
    lock-step it rolls out from the State as it is."""
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace=pace, predict_latency=predict)  # type: ignore[arg-type]
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ) as node:
        client.publish(KEYS.plan, plan())
        time.sleep(0.05)
        for i in range(4):
            t = 0.1 * (i + 1)
            client.publish(KEYS.state, state(t))
            assert cmds.wait_for(t, timeout=3.0) is not None
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        ahead = cs.timings_ms["predicted_ahead"]
        if predicts:
            # the median of the measured latencies: above 0, at most two periods
            assert 0 < ahead <= 2e3 * node.logic.control_period + 1e-9
        else:
            assert ahead == 0.0


def test_predict_options_reach_the_controller() -> None:
    """The scenario's default (pick-place on, push-pull off), realtime only;
    ``--predict`` / ``--no-predict`` of the node and of ``m3p2i up`` override it."""
    from m3p2i_aip.services.launcher import StackConfig, stack_commands
    from m3p2i_aip.services.runtime import MemoryNetwork

    net = MemoryNetwork()
    for argv, on in (
        ([], False),
        (["--predict"], True),
        (["--predict", "--pace", "lockstep"], False),
        (["--scenario", "pick-place"], True),
        (["--scenario", "pick-place", "--no-predict"], False),
    ):
        node = make_node("m3p2i", ["--threads", "1", *argv], net.bus("c"))
        assert isinstance(node, ControllerNode) and node.logic.predict is on, argv
    for predict, passed in ((None, []), (False, ["--no-predict"]), (True, ["--predict"])):
        config = StackConfig("pick-place", "tcp/127.0.0.1:7447", clock="realtime", predict=predict)
        ctrl = dict(stack_commands(config, scenario_bundle("pick-place")))["m3p2i"]
        assert [a for a in ctrl if a.endswith("predict")] == passed


@pytest.mark.parametrize(("reported", "expect_ms"), [(0.06, 60.0), (0.5, 80.0)])
def test_controller_predicts_the_latency_the_bridge_reports(
    reported: float, expect_ms: float
) -> None:
    """A State's ``command_latency`` (the bridge's measure, both hops included) is
    what the prediction uses, at most two control periods (2 x 40 ms)."""
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="realtime", predict_latency=True)
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ):
        client.publish(KEYS.plan, plan())
        time.sleep(0.05)
        for i in range(4):
            t = 0.1 * (i + 1)
            client.publish(KEYS.state, state(t).model_copy(update={"command_latency": reported}))
            assert cmds.wait_for(t, timeout=3.0) is not None
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
    assert cs.timings_ms["predicted_ahead"] == pytest.approx(expect_ms)
