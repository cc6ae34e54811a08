"""The controller's decisions without any transport (services/m3p2i/control.py): States
and Plans go in as calls, the commands it sends and the inputs it refuses come out as
lists, time is a fake clock."""

from __future__ import annotations

import numpy as np
import pytest
from m3p2i_aip.core.scenario import state_message
from m3p2i_aip.scenarios.registry import get_scenario
from m3p2i_aip.schemas import Plan, PlanAlternative, ResetRequest, State
from m3p2i_aip.services.m3p2i.control import (
    Answer,
    ControlLogic,
    ControlSettings,
    Refusal,
    Reply,
)
from m3p2i_aip.services.m3p2i.pool import PoolConfig, WorkerPool

ROBOT = "r1"


class Rig:
    def __init__(self, **settings: object) -> None:
        self.scenario = get_scenario("push-pull")
        self.world = self.scenario.new_world(
            ResetRequest(scenario="push-pull", case="middle-corner")
        )
        self.sent: list[tuple[State, np.ndarray]] = []
        self.replies: list[Reply] = []
        self.refused: list[Refusal] = []
        self.now = 100.0
        self.logic = ControlLogic(
            self.scenario,
            ControlSettings(robot=ROBOT, **settings),  # type: ignore[arg-type]
            self.pool,
            self.send,
            self.refused.append,
            clock=lambda: self.now,
        )
        self.logic.open()

    def send(self, state: State, reply: Reply) -> None:
        self.sent.append((state, reply.ctrl))
        self.replies.append(reply)

    @staticmethod
    def pool(scenario) -> WorkerPool:
        c = scenario.cfg.controller
        cfg = PoolConfig(use_remote=False, local_threads=1, deadline_s=5.0)
        return WorkerPool(None, scenario.rollout_model, scenario.layout, c.horizon, c.dt, cfg)

    def state(self, episode: int = 1, seq: int = 1, **update: object) -> State:
        s = state_message(self.world.read(), "push-pull", robot=ROBOT, episode=episode, seq=seq)
        sim_time = 0.04 * seq
        return s.model_copy(update={"sim_time": sim_time, **update})

    def step(self, state: State) -> Answer | None:
        """What the node does with a State: offer it, take it, answer it."""
        refusal = self.logic.offer_state(state)
        if refusal is not None:
            self.refused.append(refusal)
            return None
        taken = self.logic.take()
        assert taken is state
        return self.logic.answer(taken)


def plan(episode: int = 1, sim_time: float = 0.0, status: str = "action",
         actions: tuple[str, ...] = ("push", "pull")) -> Plan:  # fmt: skip
    params = {"obj": "box", "goal": [1.0, 1.0]}
    alts = [PlanAlternative(action=a, params=params, cost=a) for a in actions]
    return Plan(robot=ROBOT, episode=episode, sim_time=sim_time, status=status,
                alternatives=alts if status == "action" else [])  # fmt: skip


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.logic.close()


def test_a_state_before_its_plan_waits_and_is_answered_when_the_plan_comes(rig: Rig) -> None:
    s1 = rig.state()
    assert rig.step(s1) is Answer.WAIT and rig.sent == []
    refusal, wake = rig.logic.offer_plan(plan())
    assert refusal is None and wake, "the kept State is to be taken now"
    taken = rig.logic.take()
    assert taken is s1
    assert rig.logic.answer(taken) is Answer.ITERATE
    ((state, ctrl),) = rig.sent
    assert state is s1 and ctrl.shape == (3,) and np.all(np.isfinite(ctrl))
    assert rig.logic.iterations == 1


def test_a_repeated_state_gets_the_same_command_not_a_second_iteration(rig: Rig) -> None:
    rig.logic.offer_plan(plan())
    s1 = rig.state()
    assert rig.step(s1) is Answer.ITERATE
    again = s1.model_copy(update={"seq": 2, "wall_time": s1.wall_time + 0.01})
    assert rig.step(again) is Answer.REPEAT
    assert rig.logic.iterations == 1 and rig.logic.duplicates == 1
    np.testing.assert_array_equal(rig.sent[0][1], rig.sent[1][1])


def test_an_idle_plan_holds_and_no_plan_with_idle_zero_sends_zeros() -> None:
    r = Rig(idle_command="zero")
    try:
        assert r.step(r.state()) is Answer.ZERO
        np.testing.assert_array_equal(r.sent[-1][1], np.zeros(3))
        r.logic.offer_plan(plan(status="idle_success"))
        assert r.step(r.state(seq=2)) is Answer.HOLD
        np.testing.assert_array_equal(r.sent[-1][1], r.scenario.hold_command(np.zeros(3)))
        assert r.logic.iterations == 0
    finally:
        r.logic.close()


def test_plans_of_other_episodes_are_dropped_and_the_next_episodes_waits(rig: Rig) -> None:
    rig.logic.offer_plan(plan())
    rig.step(rig.state())
    refusal, _ = rig.logic.offer_plan(plan(episode=2**62))
    assert refusal is not None and refusal.counter == "dropped" and "2" in refusal.reason
    assert rig.logic.offer_plan(plan(episode=2)) == (None, False)  # kept for episode 2
    assert rig.step(rig.state(episode=2, seq=2)) is Answer.ITERATE
    assert rig.logic.resets == 1
    stale = rig.state(episode=2, seq=1, wall_time=0.0)
    assert rig.logic.offer_state(stale) is not None  # older than the newest of its episode


def test_a_refused_plan_leaves_the_last_good_one_driving(rig: Rig) -> None:
    rig.logic.offer_plan(plan())
    rig.step(rig.state())
    rig.logic.offer_plan(plan(sim_time=0.05, actions=("push", "fly")))
    assert rig.step(rig.state(seq=2)) is Answer.ITERATE
    assert rig.logic.refused_plans == 1
    assert [r.stream for r in rig.refused] == ["plan"] and "refused" in rig.refused[0].reason
    assert rig.logic.iterations == 2


def test_a_config_change_applies_at_the_next_iteration(rig: Rig) -> None:
    rig.logic.offer_plan(plan())
    rig.step(rig.state())
    _, version, changes = rig.logic.offer_config({"weights.box_goal": 20.0})
    assert version == 1 and changes == {"weights.box_goal": 20.0}
    assert rig.logic.applied_config() == (0, {})
    rig.step(rig.state(seq=2))
    assert rig.logic.applied_config() == (1, {"weights.box_goal": 20.0})
    assert rig.logic.spec["config"]["weights"]["box_goal"] == 20.0
    assert rig.logic.iterations == 2


def test_the_predicted_latency_is_the_median_the_bridge_reports() -> None:
    r = Rig(predict_latency=True, latency_window=3)
    try:
        assert r.logic.predict
        r.logic.offer_plan(plan())
        ahead = []
        for seq, latency in enumerate((0.03, 0.04, 0.5, 0.5, 0.5), start=1):
            r.step(r.state(seq=seq, command_latency=latency))
            ahead.append(r.logic.snapshot().timings["predicted_ahead"])
        # none before the first command; then the median of the last three (ms), each
        # at most two control periods (0.5 s counts as 0.08)
        assert ahead == pytest.approx([0.0, 30.0, 35.0, 40.0, 80.0])
    finally:
        r.logic.close()


def test_the_pacing_sets_the_next_iteration_one_period_on(rig: Rig) -> None:
    rig.logic.offer_plan(plan())
    rig.step(rig.state())
    assert rig.logic.next_due == pytest.approx(rig.now + rig.logic.control_period)


def test_an_iteration_sends_its_plan_and_the_next_moves_the_means_by_the_periods_passed() -> None:
    rig = Rig(pace="lockstep")
    try:
        assert rig.logic.offer_plan(plan())[0] is None
        steps: list[float] = []
        advance = rig.logic.controller.advance
        rig.logic.controller.advance = lambda s: (steps.append(s), advance(s))[1]  # type: ignore[method-assign]
        assert rig.step(rig.state(seq=1)) is Answer.ITERATE
        first = rig.replies[-1]
        c = rig.scenario.cfg.controller
        assert first.plan is not None and first.plan.shape == (c.horizon, c.nu)
        assert np.array_equal(first.plan[0], first.ctrl)
        assert first.plan_start == pytest.approx(0.04) and first.plan_step == 0.04
        assert rig.step(rig.state(seq=1)) is Answer.REPEAT
        assert rig.replies[-1] is first, "a re-sent State gets the same plan again"
        assert rig.step(rig.state(seq=4)) is Answer.ITERATE  # three periods later
        assert steps == [pytest.approx(3.0)]
        assert rig.replies[-1].plan_start == pytest.approx(0.16)
    finally:
        rig.logic.close()
