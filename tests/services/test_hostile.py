"""Messages that pass the schemas but would break the stack, sent into a running one.

Each test runs the services on one memory network (the codec and key matching of
the real bus) and puts what an outside client on the same network could: a plan
of a made-up episode, plans the scenario cannot carry out, a plan too large for
the control period, a rollout request that would hold a worker for minutes,
another controller's commands, a flood of queries, a second service with a live
id. The stack goes on (sim time advances, the episode ends) or the message is
refused with a counted reason.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from m3p2i_aip.schemas import (
    Command,
    ControllerState,
    InfoRequest,
    Plan,
    PlanAlternative,
    ResetReply,
    ResetRequest,
    RobotKeys,
    RolloutGroup,
    RolloutRequest,
    RolloutResult,
    State,
    worker_key,
)
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions, scenario_spec
from m3p2i_aip.services.runtime import MemoryNetwork, NoReplyError, ServiceConflictError
from m3p2i_aip.services.worker.node import WorkerNode

from tests.support import scenario_bundle, wait_for, watchdog

_watchdog = watchdog(60.0)

PP = scenario_bundle("push-pull")
KEYS = RobotKeys("r1")
GOAL = [-3.75, -3.75]


def alt(action: str, **params: object) -> PlanAlternative:
    return PlanAlternative(action=action, params=params, cost=action)  # type: ignore[arg-type]


def plan(episode: int, *alts: PlanAlternative, status: str = "action", t: float = 0.0) -> Plan:
    return Plan(robot="r1", episode=episode, status=status, alternatives=list(alts),  # type: ignore[arg-type]
                sim_time=t)  # fmt: skip


GOOD = (alt("push", obj="box", goal=GOAL), alt("pull", obj="box", goal=GOAL))


class Rig:
    """A lock-step bridge and a controller; the test plays the planner (and the attacker)."""

    def __init__(self) -> None:
        self.net = MemoryNetwork()
        self.bridge = BridgeNode(
            self.net.bus("bridge"), SimBridge(PP), BridgeConfig(clock="lockstep", lockstep_wait=0.3),
            robot="r1", health_period=0, owns_bus=True,
        )  # fmt: skip
        opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
        self.ctrl = ControllerNode(
            self.net.bus("ctrl"), PP, robot="r1", options=opts, health_period=0, owns_bus=True
        )
        self.test = self.net.bus("test")
        self.states: list[State] = []
        self.commands: list[Command] = []
        self.test.subscribe(KEYS.state, State, self.states.append, queue_size=4096)
        self.test.subscribe(KEYS.cmd, Command, self.commands.append, queue_size=4096)
        self.bridge.start()
        self.ctrl.start()

    def reset(self, seed: int = 0) -> int:
        request = ResetRequest(scenario="push-pull", case="middle-corner", seed=seed)
        reply = self.test.get_one(KEYS.bridge_reset, request, ResetReply)
        assert reply.ok
        return reply.episode

    def sim_time(self) -> float:
        return self.states[-1].sim_time if self.states else 0.0

    def advances(self, by: float = 0.2, timeout: float = 20.0) -> bool:
        """Whether sim time goes on by ``by`` s (the lock-step loop is not frozen)."""
        start = self.sim_time()
        return wait_for(lambda: self.sim_time() >= start + by, timeout=timeout)

    def close(self) -> None:
        self.ctrl.shutdown()
        self.bridge.shutdown()
        self.test.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_a_plan_of_a_made_up_episode_cannot_take_the_controller(rig: Rig) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert rig.advances()
    rig.test.publish(KEYS.plan, plan(2**62, alt("pull", obj="box", goal=[3.75, 3.75])))
    assert wait_for(lambda: rig.ctrl.bus.stats.get(KEYS.plan).dropped >= 1)
    assert rig.advances()  # still driven by the episode's own plan
    # a new episode: its own plan drives it, the made-up one is long gone
    episode = rig.reset(seed=1)
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert wait_for(lambda: any(c.episode == episode for c in rig.commands))
    assert rig.advances()
    assert any("plan of episode #, the States are of episode #" in k for k in rig.ctrl.refusals())


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ((alt("fly", obj="box"),), "cannot carry it out"),
        ((GOOD[0],) * 16, "repeat"),
        ((alt("push", obj="box"),), "goal"),  # no goal parameter
        (tuple(alt("push", obj="box", goal=[0.1 * i, 0.0]) for i in range(16)), "max_plan_samples"),
    ],
    ids=["unknown-action", "sixteen-the-same", "no-goal", "sixteen-distinct"],
)
def test_a_plan_the_scenario_cannot_carry_out_is_refused_and_the_last_good_one_drives(
    rig: Rig, bad: tuple[PlanAlternative, ...], why: str
) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert rig.advances()
    n = rig.ctrl.logic.refused_plans
    rig.test.publish(KEYS.plan, plan(episode, *bad, t=rig.sim_time()))
    assert wait_for(lambda: rig.ctrl.logic.refused_plans == n + 1)
    assert any(why in k for k in rig.ctrl.refusals()), rig.ctrl.refusals()
    assert rig.advances()  # lock-step goes on with the last good plan
    cs = rig.test.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
    assert [a.action for a in cs.alternatives] == ["push", "pull"]
    assert cs.rate_hz > 0
    assert rig.ctrl.logic.skipped == 0  # refused, not failed


def test_a_replayed_plan_or_state_is_dropped_by_time(rig: Rig) -> None:
    episode = rig.reset()
    first = plan(episode, *GOOD)
    rig.test.publish(KEYS.plan, first)
    assert rig.advances(0.4)
    now = rig.sim_time()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD, t=now))
    dropped = rig.ctrl.bus.stats.get(KEYS.plan).dropped
    # a plan of t = 0 made when the first one was (a replay: a message made later with
    # an older sim time is a restarted world's, see services/runtime/order.py)
    replayed = plan(episode, alt("pull", obj="box", goal=GOAL), t=0.0)
    rig.test.publish(KEYS.plan, replayed.model_copy(update={"wall_time": first.wall_time}))
    assert wait_for(lambda: rig.ctrl.bus.stats.get(KEYS.plan).dropped == dropped + 1)
    old = rig.states[2]
    state_dropped = rig.ctrl.bus.stats.get(KEYS.state).dropped
    rig.test.publish(KEYS.state, old)
    assert wait_for(lambda: rig.ctrl.bus.stats.get(KEYS.state).dropped == state_dropped + 1)
    assert rig.advances()
    cs = rig.test.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
    assert [a.action for a in cs.alternatives] == ["push", "pull"]  # not the replayed one
    assert any("a plan of t=# s after one of" in k for k in rig.ctrl.refusals())
    assert any("a State of t=# s after one of" in k for k in rig.ctrl.refusals())


def test_an_idle_plan_holds_the_robot_and_lockstep_goes_on(rig: Rig) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, status="idle_success"))
    assert rig.advances()  # the controller answers with the hold command
    held = [c for c in rig.commands if c.episode == episode]
    assert held and all(np.array_equal(c.ctrl, np.zeros(3)) for c in held)
    rig.test.publish(KEYS.plan, plan(episode, *GOOD, t=rig.sim_time()))
    assert wait_for(lambda: any(np.abs(c.ctrl[:2]).max() > 0 for c in rig.commands[-5:]))


def test_the_rate_reported_falls_when_iterations_stop(rig: Rig) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert rig.advances()
    assert rig.test.get_one(KEYS.controller_state, InfoRequest(), ControllerState).rate_hz > 0
    rig.bridge.shutdown()  # no more States: no more iterations
    assert wait_for(
        lambda: (
            rig.test.get_one(KEYS.controller_state, InfoRequest(), ControllerState).rate_hz < 5.0
        ),
        timeout=5.0,
    )


def test_another_controller_is_noticed_and_a_second_one_with_the_same_id_refused(
    rig: Rig,
) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert rig.advances()
    rig.test.publish(
        KEYS.cmd, Command(robot="r1", episode=episode, ctrl=[1.0, 0.0, 0.0], for_sim_time=0.0)
    )
    assert wait_for(lambda: rig.ctrl.foreign_commands >= 1)
    twin = ControllerNode(rig.net.bus("twin"), PP, robot="r1", health_period=0, owns_bus=True)
    with pytest.raises(ServiceConflictError, match="another m3p2i with id '0'"):
        twin.start()
    twin.shutdown()
    assert rig.advances()  # the first controller goes on


def test_a_flood_of_queries_is_answered_busy_and_the_loop_goes_on(rig: Rig) -> None:
    episode = rig.reset()
    rig.test.publish(KEYS.plan, plan(episode, *GOOD))
    assert rig.advances()
    pending = [
        rig.test.get_async(KEYS.controller_state, InfoRequest(), ControllerState, timeout=5.0)
        for _ in range(1000)
    ]
    answered = sum(1 for p in pending if p.result())
    assert answered < 1000
    assert rig.ctrl.bus.stats.get(KEYS.controller_state).dropped >= 1000 - answered
    assert rig.advances()


def test_a_rollout_request_that_would_hold_a_worker_is_refused_at_once() -> None:
    net = MemoryNetwork()
    worker = WorkerNode(net.bus("w"), pool="p", worker_id="w1", health_period=0)
    client = net.bus("client")
    nu = PP.cfg.controller.nu
    state0 = PP.rollout_state(np.r_[0, 0, 0, 2, 0.05, 1, 0, 0, 0], np.zeros(8), 0.0)
    group = RolloutGroup(key="push", cost="push", cost_params={"obj": "box", "goal": GOAL},
                         start=0, stop=8)  # fmt: skip
    with worker:
        for config in (
            {"controller": {"horizon": 100_000}},
            {"arena": {"rollout_timestep": 1e-5}},
        ):
            spec = scenario_spec(PP.with_config(config))  # 1 KB that asks for minutes of work
            request = RolloutRequest(
                request_id="x", scenario=spec, initial_state=state0,
                controls=np.zeros((8, 15, nu)), groups=[group], deadline=time.time() + 60,
            )  # fmt: skip
            t0 = time.monotonic()
            with pytest.raises(NoReplyError, match="max_steps"):
                client.get_one(worker_key("p", "w1"), request, RolloutResult, timeout=30.0)
            assert time.monotonic() - t0 < 30.0
        assert worker.invalid == 2 and worker.served == 0
