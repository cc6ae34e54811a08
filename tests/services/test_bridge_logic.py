"""The bridge's decisions without any transport (services/bridge/logic.py): Commands,
readings, resets, emergency stops and liveliness go in as calls, what the robot does at
each tick comes out as a Tick, time is a fake clock."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest
from m3p2i_aip.schemas import Command, Estop
from m3p2i_aip.services.bridge.guard import GuardConfig, WorkspaceBox
from m3p2i_aip.services.bridge.logic import (
    Apply,
    BridgeLogic,
    BridgeSettings,
    Hold,
    Refusal,
    Tick,
    command_limits,
    guard_limits,
)

from tests.services.fake_robot import FakeRobot

ROBOT = "r1"
INSIDE = np.zeros(9), np.zeros(8)  # a reading inside the guard's box
OUTSIDE = np.r_[2.0, np.zeros(8)], np.zeros(8)  # x = 2 m, out of the (-1, 1) box


class Rig:
    """A logic for a FakeRobot (3 command channels, (9, 8) readings), limits of +-1 on
    the first two channels, a workspace box of +-1 m, and a fake clock."""

    def __init__(self, **settings: Any) -> None:
        robot = FakeRobot()
        box = GuardConfig(workspace=WorkspaceBox(coords=(0, 1), min=(-1.0, -1.0), max=(1.0, 1.0)))
        self.now = 100.0
        self.step = 0.0  # s the clock moves on at each look (0: it stands still)
        self.logic = BridgeLogic(
            BridgeSettings(
                robot=ROBOT,
                limits=command_limits(robot, [-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]),
                guard=guard_limits(robot, box),
                state_size=robot.state_size,
                **settings,
            ),
            robot.check_ctrl,
            clock=self.clock,
        )

    def clock(self) -> float:
        self.now += self.step
        return self.now

    def start(self, episode: int = 1, sim_time: float = 0.0) -> None:
        """A reset to ``episode`` and its first reading (at ``sim_time``)."""
        self.logic.reset(episode)
        assert self.logic.reading(*INSIDE, sim_time) is None

    def offer(self, for_time: float, ctrl: Any = (0.5, 0.0, 0.0), **update: Any) -> Refusal | None:
        """Offer a Command for ``for_time``; ``ctrl`` and ``update`` bypass the schema's
        checks (the bridge checks again: a sender need not run them)."""
        cmd = Command(robot=ROBOT, episode=self.logic.episode, ctrl=[0.0] * 3,
                      for_sim_time=for_time)  # fmt: skip
        update = {"ctrl": np.asarray(ctrl, np.float64), **update}
        return self.logic.offer_command(cmd.model_copy(update=update))

    def tick(self) -> Tick:
        """A realtime tick at the fake clock's now and the newest reading's sim time."""
        return self.logic.command_at(self.now, self.logic.sim_time)


@pytest.fixture
def rig() -> Rig:
    return Rig()


def test_every_kind_of_command_refused_and_the_limits_clamp(rig: Rig) -> None:
    first = rig.offer(0.0)
    assert first == Refusal("cmd", "command of episode 0, the bridge is in episode 0", "dropped")
    rig.start(sim_time=0.5)
    refused = {
        "robot": rig.offer(0.5, robot="r2"),
        "shape": rig.offer(0.5, ctrl=[0.1, 0.2]),
        "finite": rig.offer(0.5, ctrl=[np.nan, 0.0, 0.0]),
        "episode": rig.offer(0.5, episode=7),
        "ahead": rig.offer(0.6),
    }
    assert {k: (r.counter if r else None) for k, r in refused.items()} == {
        "robot": "rejected", "shape": "rejected", "finite": "rejected",
        "episode": "dropped", "ahead": "rejected",
    }  # fmt: skip
    assert refused["ahead"] is not None and "ahead of the bridge's clock" in refused["ahead"].reason
    assert rig.offer(0.5 + 5e-7) is None  # within the tolerance of the clock
    for stale in (0.5, 0.3):  # the same again, or older than the one held
        refusal = rig.offer(stale)
        assert refusal is not None and refusal.counter == "dropped"
        assert "not newer than the one held" in refusal.reason
    assert rig.logic.dropped == 0, "dropped counts only commands refused while held"
    assert rig.logic.clamped == 0
    assert rig.logic.reading(*INSIDE, 0.6) is None
    assert rig.offer(0.6, ctrl=[5.0, -5.0, 0.5]) is None
    assert rig.logic.clamped == 1
    np.testing.assert_array_equal(rig.tick().ctrl, [1.0, -1.0, 0.5])


def test_realtime_drives_while_fresh_and_holds_when_stale(rig: Rig) -> None:
    rig.start()
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.NONE_YET)
    assert rig.logic.holding and rig.logic.held_by == "watchdog"
    assert rig.logic.reading(*INSIDE, 0.05) is None
    assert rig.offer(0.02) is None
    tick = rig.tick()
    assert tick.apply is Apply.DRIVE and tick.command is not None
    assert tick.command.for_sim_time == 0.02
    assert rig.logic.command_latency == pytest.approx(0.03), "applied at 0.05 s for 0.02 s"
    assert rig.logic.reading(*INSIDE, 0.06) is None
    rig.now += 0.19  # within the timeout (0.2 s): still fresh
    assert rig.tick().apply is Apply.DRIVE
    assert rig.logic.command_latency == pytest.approx(0.03), "measured at its first tick"
    assert not rig.logic.holding and rig.logic.driving and rig.logic.held_by == ""
    rig.now += 0.02
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.STALE)
    assert rig.logic.held_ticks == 2 and not rig.logic.driving
    with pytest.raises(ValueError, match="no command"):
        rig.tick().ctrl  # noqa: B018


def test_the_last_controller_going_holds_at_the_next_tick(rig: Rig) -> None:
    rig.start()
    rig.logic.controller_token("a", alive=True)
    rig.logic.controller_token("b", alive=True)
    assert rig.offer(0.0) is None
    rig.logic.controller_token("a", alive=False)
    assert rig.tick().apply is Apply.DRIVE, "another controller is alive"
    rig.logic.controller_token("b", alive=False)
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.NO_CONTROLLER)
    assert rig.logic.reading(*INSIDE, 0.04) is None
    assert rig.offer(0.04) is None, "a command after it drives again"
    assert rig.tick().apply is Apply.DRIVE


def test_the_emergency_stop_holds_and_drops_commands_until_cleared(rig: Rig) -> None:
    rig.start()
    assert rig.offer(0.0) is None
    assert rig.logic.estop(Estop(robot="r2")) == Refusal(
        "estop", "robot: this bridge is 'r1''s, not 'r2''s"
    )
    assert not rig.logic.estopped
    assert rig.logic.estop(Estop(robot=ROBOT)) is None
    assert rig.logic.holding and rig.logic.estop_reason == "no reason given"
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.ESTOP)
    assert rig.logic.reading(*INSIDE, 0.04) is None
    refusal = rig.offer(0.04)
    assert refusal == Refusal("cmd", "emergency stop: commands are dropped", "dropped")
    assert rig.logic.dropped == 1
    status = rig.logic.status()
    assert (status.held_by, status.estop_reason, status.dropped) == ("estop", "no reason given", 1)
    assert rig.logic.estop(Estop(robot=ROBOT, engage=False)) is None
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.NONE_YET), "the command before it is gone"
    assert rig.offer(0.04) is None
    assert rig.tick().apply is Apply.DRIVE and rig.logic.status().driving


def test_the_guard_trips_holds_and_clears_on_a_clear_or_a_reset(rig: Rig) -> None:
    rig.start()
    assert rig.offer(0.0) is None
    trip = rig.logic.reading(*OUTSIDE, 0.04)
    assert trip is not None and trip.stream == "state" and trip.reason.startswith("guard: work")
    assert rig.logic.guard_reason == trip.reason.removeprefix("guard: ")
    assert rig.logic.reading(*OUTSIDE, 0.08) is None, "tripped once, not at every reading"
    assert rig.logic.guard_trips == 1 and rig.logic.sim_time == 0.08
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.GUARD)
    refusal = rig.offer(0.08)
    assert refusal is not None and refusal.reason.startswith("the guard holds the robot")
    assert rig.logic.status().held_by == "guard"
    assert rig.logic.estop(Estop(robot=ROBOT, engage=False)) is None
    assert rig.logic.guard_reason == ""
    assert rig.logic.reading(*OUTSIDE, 0.12) is not None, "still outside: trips again"
    assert rig.logic.guard_trips == 2
    reason = rig.logic.status().guard
    assert reason and rig.logic.reset(2) == reason, "a reset clears it and says what it was"
    assert rig.logic.guard_reason == "" and rig.logic.reading(*INSIDE, 0.0) is None
    short = rig.logic.reading(np.zeros(8), np.zeros(8), 0.04)
    assert short is not None and "qpos (8,) and qvel (8,), not (9,) and (8,)" in short.reason


def test_a_reset_starts_an_episode_and_drops_the_last_ones_commands(rig: Rig) -> None:
    rig.start(sim_time=1.0)
    assert rig.offer(1.0) is None
    assert rig.tick().apply is Apply.DRIVE and rig.logic.command_latency == 0.0
    assert rig.logic.paced(1.0) and not rig.logic.paced(1.01), "one per control period"
    assert rig.logic.reset(2) == ""
    assert rig.logic.episode == 2 and rig.logic.holding and rig.logic.command_latency is None
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.NONE_YET), "the last episode's is gone"
    refusal = rig.offer(1.0, episode=1)
    assert refusal is not None and "episode 1, the bridge is in episode 2" in refusal.reason
    assert rig.logic.paced(1.01), "a new episode's first State is paced"


def test_lockstep_waits_steps_on_its_command_and_republishes_without() -> None:
    rig = Rig(clock="lockstep", lockstep_wait=2.0)
    logic = rig.logic
    rig.start(sim_time=0.0)
    assert logic.paced(0.0) and logic.paced(0.0), "every lock-step State is paced"
    rig.step = 2.0  # two s pass between two looks at the clock: a wait times out
    assert logic.await_command(1, 0.0) is None
    tick = logic.lockstep_step(1, 0.0, None)
    assert tick == Tick(Apply.REPUBLISH, held=Hold.LATE) and logic.republished == 1
    assert rig.offer(0.0) is None
    cmd = logic.await_command(1, 0.0)
    assert cmd is not None and cmd.for_sim_time == 0.0
    tick = logic.lockstep_step(1, 0.0, cmd)
    assert tick == Tick(Apply.DRIVE, cmd) and logic.steps == 1 and not logic.holding
    assert rig.offer(0.0) is not None, "while the world steps on it, a replay is dropped"
    logic.used(tick)
    assert logic.reading(*INSIDE, 0.04) is None
    assert logic.await_command(1, 0.04) is None, "the used command does not drive t = 0.04"
    assert rig.offer(0.04) is None
    assert logic.estop(Estop(robot=ROBOT, reason="test")) is None
    assert logic.lockstep_step(1, 0.04, cmd) == Tick(Apply.REPUBLISH, held=Hold.ESTOP)
    assert logic.steps == 1 and logic.command_latency is None, "no latency in lock-step"


def test_lockstep_hold_step_and_a_reset_ending_the_wait() -> None:
    rig = Rig(clock="lockstep", lockstep_on_timeout="hold-step")
    logic = rig.logic
    rig.start()
    assert logic.lockstep_step(1, 0.0, None) == Tick(Apply.HOLD_STEP, held=Hold.LATE)
    assert logic.timeout_steps == 1 and logic.republished == 0 and logic.holding
    got: list[Command | None] = []
    waiting = threading.Thread(target=lambda: got.append(logic.await_command(1, 0.0)))
    waiting.start()  # the fake clock stands still: only a command or a reset ends it
    assert rig.offer(0.0) is None
    waiting.join(timeout=1.0)
    assert not waiting.is_alive() and got[0] is not None and got[0].for_sim_time == 0.0
    waiting = threading.Thread(target=lambda: got.append(logic.await_command(1, 0.04)))
    waiting.start()
    logic.reset(2)
    waiting.join(timeout=1.0)
    assert not waiting.is_alive() and got[1] is None
    assert logic.lockstep_step(1, 0.04, None) == Tick(Apply.NEW_EPISODE)
    stop = threading.Event()
    stop.set()
    assert logic.await_command(2, 0.0, stop) is None


def test_limits_and_guard_come_from_the_config_else_the_robot() -> None:
    robot = FakeRobot(workspace=2.0)
    assert command_limits(robot, None, None) is None
    lo, hi = command_limits(robot, None, [1.0, 1.0, 1.0]) or (None, None)
    assert lo is not None and np.all(np.isneginf(lo)) and hi is not None
    with pytest.raises(ValueError, match="need 3 limits"):
        command_limits(robot, [0.0], None)
    guard = guard_limits(robot, None)
    assert guard is not None and guard.workspace is not None and guard.workspace.max[0] == 2.0
    assert guard_limits(FakeRobot(), None) is None


PLAN = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [2.0, -0.3, 0.0], [0.4, 0.0, 1.0]])


def _plan_command(rig: Rig, for_time: float = 0.0, plan: np.ndarray = PLAN) -> Refusal | None:
    return rig.offer(for_time, ctrl=plan[0], plan=plan, plan_start=for_time, plan_step=0.04)


def test_realtime_plays_the_plans_row_of_each_tick_and_holds_past_its_end(rig: Rig) -> None:
    rig.start()
    assert _plan_command(rig) is None
    assert rig.logic.clamped == 1, "a plan's row beyond the limits clamps the command"
    rows = []
    for sim_time in (0.0, 0.01, 0.04, 0.079, 0.08, 0.12, 0.159):
        assert rig.logic.reading(*INSIDE, sim_time) is None
        tick = rig.tick()
        assert tick.apply is Apply.DRIVE, sim_time
        rows.append(tick.ctrl.tolist())
    assert rows == [[0.1, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.2, 0, 0], [1.0, -0.3, 0],
                    [0.4, 0, 1.0], [0.4, 0, 1.0]]  # fmt: skip
    assert rig.logic.command_latency == 0.0, "the first tick applied it at its own time"
    assert rig.logic.reading(*INSIDE, 0.16) is None
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.PLAN_END)
    assert rig.logic.held_by == "watchdog"
    wrong = rig.offer(0.16, ctrl=PLAN[0], plan=PLAN[:, :2], plan_start=0.16, plan_step=0.04)
    assert wrong is not None and wrong.reason.startswith("plan:"), wrong
    assert _plan_command(rig, 0.16) is None, "a newer plan replaces the older at once"
    assert rig.tick().ctrl.tolist() == [0.1, 0, 0]


def test_a_stale_plan_holds_as_a_stale_command_does(rig: Rig) -> None:
    rig.start()
    assert _plan_command(rig) is None
    rig.now += rig.logic.settings.command_timeout + 0.01
    assert rig.logic.reading(*INSIDE, 0.05) is None
    assert rig.tick() == Tick(Apply.HOLD, held=Hold.STALE)


def test_lockstep_play_plan_steps_on_the_plans_later_rows_when_no_command_comes() -> None:
    rig = Rig(clock="lockstep", lockstep_on_timeout="play-plan", lockstep_wait=0.5)
    logic = rig.logic
    rig.start()
    assert logic.lockstep_step(1, 0.0, None) == Tick(Apply.HOLD_STEP, held=Hold.LATE), (
        "no plan yet: hold and step"
    )
    assert _plan_command(rig) is None
    cmd = logic.await_command(1, 0.0)
    assert cmd is not None
    tick = logic.lockstep_step(1, 0.0, cmd)
    assert tick.apply is Apply.DRIVE and tick.ctrl.tolist() == [0.1, 0, 0]
    logic.used(tick)
    played = []
    for k in range(1, 5):
        assert logic.reading(*INSIDE, 0.04 * k) is None
        tick = logic.lockstep_step(1, 0.04 * k, None)
        played.append((tick.apply, None if tick.command is None else tick.ctrl.tolist()))
    assert played == [
        (Apply.PLAN_STEP, [0.2, 0, 0]),
        (Apply.PLAN_STEP, [1.0, -0.3, 0]),
        (Apply.PLAN_STEP, [0.4, 0, 1.0]),
        (Apply.HOLD_STEP, None),
    ]
    assert logic.plan_steps == 3 and logic.timeout_steps == 2
    logic.reset(2)
    assert logic.reading(*INSIDE, 0.0) is None
    assert logic.lockstep_step(2, 0.04, None).apply is Apply.HOLD_STEP, "a reset forgets it"


def test_a_late_plan_starts_where_it_is_first_applied(rig: Rig) -> None:
    """A command applied 50 ms after its plan's start (a latency the controller did not
    predict) plays its first row first, not the row of its sim time."""
    rig.start()
    assert rig.logic.reading(*INSIDE, 0.05) is None
    assert _plan_command(rig, 0.0) is None
    rows = []
    for sim_time in (0.05, 0.08, 0.09, 0.13, 0.17, 0.21):
        assert rig.logic.reading(*INSIDE, sim_time) is None
        tick = rig.tick()
        rows.append(None if tick.apply is Apply.HOLD else tick.ctrl[0])
    assert rows == [0.1, 0.1, 0.2, 1.0, 0.4, None]
    assert rig.logic.command_latency == pytest.approx(0.05)
