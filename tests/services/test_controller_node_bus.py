"""ControllerNode over a MemoryBus and over a real Zenoh router with a remote worker."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.cli.errors import UsageError
from m3p2i_aip.schemas import (
    Command,
    ControllerState,
    InfoRequest,
    Plan,
    PlanAlternative,
    RobotKeys,
    State,
)
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions
from m3p2i_aip.services.manifest import node_spec
from m3p2i_aip.services.runtime import (
    Bus,
    MemoryNetwork,
    Router,
    load_settings,
    open_bus,
)
from m3p2i_aip.services.worker.node import WorkerNode

from tests.support import make_node, scenario_bundle, watchdog

KEYS = RobotKeys("r1")
QPOS = np.array([-0.5, 0.0, 0.3, 0.1, 0.2, 1.0, 0.0, 0.0, 0.0])


_watchdog = watchdog(25.0)


def state(sim_time: float, episode: int = 0) -> State:
    return State(
        robot="r1",
        scenario="push-pull",
        episode=episode,
        sim_time=sim_time,
        qpos=QPOS,
        qvel=np.zeros(8),
        extras={"dyn_obstacle_pos": np.array([5.0, 5.0, 0.0]), "dyn_obstacle_vel": np.zeros(3)},
    )


def plan(episode: int = 0) -> Plan:
    params = {"obj": "box", "goal": [1.0, 1.0]}
    return Plan(
        robot="r1",
        episode=episode,
        status="action",
        alternatives=[
            PlanAlternative(action="push", params=params, cost="push"),
            PlanAlternative(action="pull", params=params, cost="pull"),
        ],
    )


class Commands:
    def __init__(self, bus: Bus) -> None:
        self.items: list[Command] = []
        self.cond = threading.Condition()
        bus.subscribe(KEYS.cmd, Command, self._on)

    def _on(self, cmd: Command) -> None:
        with self.cond:
            self.items.append(cmd)
            self.cond.notify_all()

    def wait_for(self, sim_time: float, timeout: float = 5.0) -> Command | None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for c in self.items:
                    if abs(c.for_sim_time - sim_time) < 1e-12:
                        return c
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)


def test_controller_node_memory_bus() -> None:
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ) as node:
        client.publish(KEYS.state, state(0.1))
        assert cmds.wait_for(0.1, timeout=0.4) is None  # no plan yet: no command
        empty = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert empty.alternatives == [] and empty.weight_shares.shape == (0,)
        client.publish(KEYS.plan, plan())
        held = cmds.wait_for(0.1)  # the plan answers the state that was waiting for it
        assert held is not None and held.episode == 0
        client.publish(KEYS.state, state(0.5))
        cmd = cmds.wait_for(0.5)
        assert cmd is not None and cmd.episode == 0 and cmd.robot == "r1"
        assert cmd.ctrl.shape == (3,) and np.isfinite(cmd.ctrl).all()
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert [a.action for a in cs.alternatives] == ["push", "pull"]
        assert cs.weight_shares.shape == (2,) and abs(cs.weight_shares.sum() - 1.0) < 1e-6
        assert cs.beta.shape == cs.eta.shape == cs.best_costs.shape == (2,)
        assert cs.timings_ms["pool.local.samples"] == 400 and cs.timings_ms["step"] > 0
        client.publish(KEYS.state, state(0.54))
        assert cmds.wait_for(0.54) is not None
        assert node.logic.controller.means  # warm-started means exist
        client.publish(KEYS.state, state(0.0, episode=1))
        # the plan of episode 0 does not drive episode 1: the state waits for its own plan
        assert cmds.wait_for(0.0, timeout=0.4) is None
        client.publish(KEYS.plan, plan(episode=1))
        cmd1 = cmds.wait_for(0.0)
        assert cmd1 is not None and cmd1.episode == 1
        assert node.logic.resets == 1
        assert node.logic.iterations == 4


def test_idle_command_zero() -> None:
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep", idle_command="zero")
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ):
        client.publish(KEYS.state, state(0.2))
        cmd = cmds.wait_for(0.2)
        assert cmd is not None and np.array_equal(cmd.ctrl, np.zeros(3))


def test_factories_and_bad_options() -> None:
    net = MemoryNetwork()
    for argv, option in (
        (["--threads", "-1"], "--threads"),
        (["--pool", "a/b"], "--pool"),
        (["--deadline", "0"], "--deadline"),
        (["--scenario", "nope"], "scenario"),
        (["--threads", "0", "--no-remote"], "--threads"),
        (["--scenario-config", '{"controller": {"horizon": 0}}'], "scenario-config"),
        (["--plan-sync"], "--plan-sync"),
    ):
        with pytest.raises(UsageError) as err:
            make_node("m3p2i", argv, net.bus("x"))
        assert err.value.field.startswith(option), (argv, err.value)
    with pytest.raises(UsageError, match="--threads"):
        make_node("worker", ["--threads", "0"], net.bus("w"))
    node = make_node("worker", ["--pool", "p", "--worker-id", "w9"], net.bus("w"))
    assert isinstance(node, WorkerNode) and node.key == "m3p2i/pool/p/worker/w9"
    ctl = make_node("m3p2i", ["--threads", "1", "--deadline", "0.05"], net.bus("c"))
    assert isinstance(ctl, ControllerNode) and ctl.pool_config.deadline_s == 0.05
    with pytest.raises(KeyError, match="unknown service"):
        node_spec("nope")


def test_controller_with_remote_worker_over_zenoh_router() -> None:
    endpoint = free_loopback_endpoint()

    def client(sid: str) -> Bus:
        return open_bus(
            load_settings(
                overrides={
                    "mode": "client",
                    "connect": [endpoint],
                    "service_id": sid,
                    "robot": "r1",
                }
            )
        )

    with Router.on(endpoint):
        test_bus = client("test")
        worker = WorkerNode(client("w1"), robot="r1", pool="zp", worker_id="w1", owns_bus=True)
        opts = ControllerOptions(threads=1, pool="zp", pace="lockstep", deadline_s=2.0)
        node = ControllerNode(
            client("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, owns_bus=True
        )
        try:
            worker.start()
            node.start()
            assert node.logic.pool is not None and node.logic.pool.wait_for_workers(1, timeout=5.0)
            cmds = Commands(test_bus)
            time.sleep(0.2)
            test_bus.publish(KEYS.plan, plan())
            time.sleep(0.2)
            for i in range(3):
                t = 0.04 * (i + 1)
                test_bus.publish(KEYS.state, state(t))
                cmd = cmds.wait_for(t, timeout=5.0)
                assert cmd is not None and np.isfinite(cmd.ctrl).all()
            cs = test_bus.get_one(
                KEYS.controller_state, InfoRequest(), ControllerState, timeout=3.0
            )
            assert cs.timings_ms["pool.w1.samples"] > 0
            assert cs.timings_ms["pool.dropped"] == 0
            assert worker.served >= 1
        finally:
            node.shutdown()
            worker.shutdown()
            test_bus.close()


def test_realtime_pacing_at_most_one_iteration_per_period() -> None:
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="realtime")
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ) as node:
        client.publish(KEYS.plan, plan())
        time.sleep(0.05)
        t0 = time.monotonic()
        for i in range(40):  # 200 Hz states for 0.2 s
            client.publish(KEYS.state, state(0.005 * (i + 1)))
            time.sleep(0.005)
        assert cmds.wait_for(0.2, timeout=3.0) is not None  # the newest state is served
        elapsed = time.monotonic() - t0
        assert 2 <= node.logic.iterations <= 1 + elapsed / node.logic.control_period + 1e-9
