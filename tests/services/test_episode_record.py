"""The end of an episode, as both runners record it (services/episode_record.py): the
observations in the order of their States, the first end kept, nothing after it."""

from __future__ import annotations

import numpy as np
from m3p2i_aip.core.scenario import state_message
from m3p2i_aip.core.types import CostSpec
from m3p2i_aip.schemas import ResetRequest, State
from m3p2i_aip.services.episode_record import EpisodeRecord

from tests.support import scenario_bundle

PP = scenario_bundle("push-pull")
FACTOR, DONE = PP.done


def states(n: int, *, left_at: int | None = None) -> list[State]:
    world = PP.new_world(ResetRequest(scenario=PP.name, case="corner-corner", seed=0))
    base = state_message(world.read(), PP.name)
    out = []
    for i in range(n):
        qpos = np.array(base.qpos)
        if i == left_at:
            qpos[0] = 50.0  # the robot outside the walls
        out.append(base.model_copy(update={"sim_time": 0.04 * i, "seq": i, "qpos": qpos}))
    return out


def test_the_done_observation_ends_the_episode_and_later_ones_are_not_part_of_it() -> None:
    record = EpisodeRecord(PP)
    run = states(4, left_at=3)
    assert not record.observe(run[0], {FACTOR: 1 - DONE})
    assert not record.ended and record.end == "timeout"
    assert record.observe(run[1], {FACTOR: DONE})
    assert record.success and record.end_state is run[1]
    assert record.observe(run[3], {FACTOR: 1 - DONE}), "ended stays ended"
    assert record.success and record.end_state is run[1]
    assert record.tracker.result(run[1], run[1])["left_arena"] is False, (
        "the State after the end was not shown to the tracker"
    )


def test_the_trackers_abort_ends_the_episode_at_its_state() -> None:
    record = EpisodeRecord(PP)
    run = states(3, left_at=1)
    assert not record.observe(run[0], {FACTOR: 1 - DONE})
    assert record.observe(run[1], {FACTOR: 1 - DONE})
    assert not record.success and record.end_state is run[1]
    assert record.end == "the robot or the box left the arena"
    assert record.observe(run[2], {FACTOR: DONE}) and not record.success


def test_a_plan_after_the_end_is_dropped_and_seen_follows_the_plans() -> None:
    record = EpisodeRecord(PP)

    push = CostSpec("push", {"obj": "box"})
    pull = CostSpec("pull", {"obj": "box"})
    assert record.on_plan(0.0, [(push, "push"), (pull, "pull")])
    assert not record.on_plan(0.04, [(push, "push"), (pull, "pull")]), "no change, no record"
    assert record.on_plan(1.0, [(pull, "pull")])
    record.end_at(1.0)
    assert [p["time"] for p in record.plans] == [0.0]
    assert record.seen == [push.key, pull.key]
