"""What an episode's result records, one mechanism for the in-process loop
(services/loop.py) and the stack's follower (services/episode.py), so that the two
cannot drift: the scenario's tracker, the plan changes, the alternatives seen, and how
and when the episode ended (tests/stack/test_one_runner.py runs one episode both ways
and compares the results field by field)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ..core.scenario import EpisodeTracker, Scenario
from ..core.types import CostSpec
from ..schemas.messages import State

__all__ = ["EpisodeRecord"]


class EpisodeRecord:
    """One episode's record.

    ``tracker``: the scenario's tracker (the runner feeds it the observations, shares
    and disturbances; the plan changes come through :meth:`on_plan`); ``plans``: each
    change of the plan, ``{"time" (sim s), "alternatives": [{"action", "params",
    "cost"}]}``; ``seen``: the keys of every alternative the planner proposed, in the
    order they first came; ``end``: why the episode ended (``success``, the tracker's
    abort reason, or what the runner says: ``timeout``, ``no plan``), ``end_state``
    the State it ended in (None while it runs, or at a timeout).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.tracker: EpisodeTracker = scenario.tracker()
        self.plans: list[dict[str, Any]] = []
        self.end = "timeout"
        self.end_state: State | None = None
        self._done = scenario.done
        self._keys: tuple[str, ...] = ()

    @property
    def ended(self) -> bool:
        """Whether an observation ended the episode (success or abort)."""
        return self.end_state is not None

    @property
    def success(self) -> bool:
        return self.end == "success"

    def observe(self, state: State, obs: Mapping[str, int]) -> bool:
        """The observation ``obs`` of ``state``, in the order of the States: the tracker
        sees it; it ends the episode at the scenario's ``done`` observation (success), or
        when the tracker aborts (an object left the arena). Returns whether the episode
        has ended; an observation after the end is not part of it."""
        if self.ended:
            return True
        self.tracker.on_observation(state, obs)
        factor, value = self._done
        why = "success" if obs.get(factor) == value else self.tracker.abort(state)
        if why is not None:
            self.end, self.end_state = why, state
        return self.ended

    @property
    def seen(self) -> list[str]:
        """The keys of the plans' alternatives, each once, in the order they came."""
        keys = (
            CostSpec(a["action"], a["params"]).key for p in self.plans for a in p["alternatives"]
        )
        return list(dict.fromkeys(keys))

    def end_at(self, sim_time: float) -> None:
        """The episode ended at ``sim_time`` (s): a plan made then or later is not part of
        it (in process none is asked for; over the stack the planner answers the
        observation that ended the episode, and that answer may come before the end is
        seen)."""
        self.plans = [p for p in self.plans if p["time"] < round(sim_time, 4)]

    def on_plan(self, sim_time: float, alternatives: Sequence[tuple[CostSpec, str]]) -> bool:
        """A plan at ``sim_time`` (s): its alternatives (spec, cost name), best first.
        Recorded, and shown to the tracker, when they differ from the plan before (an
        idle plan has none); returns whether they did."""
        specs = [spec for spec, _ in alternatives]
        keys = tuple(s.key for s in specs)
        if keys == self._keys:
            return False
        self._keys = keys
        self.plans.append(
            {
                "time": round(sim_time, 4),
                "alternatives": [
                    {"action": s.action, "params": dict(s.params), "cost": cost}
                    for s, cost in alternatives
                ],
            }
        )
        self.tracker.on_plan(specs)
        return True
