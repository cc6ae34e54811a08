"""The speed-cases add-on: the states ``bench speed`` times, and the default case of a
scenario without its own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ...core.aip.agent import AipAgent
from ...core.aip.selection import plan_alternatives
from ...core.scenario import Scenario, World, state_message
from ...core.types import CostSpec
from ...schemas.messages import ResetRequest

__all__ = ["SpeedCase", "SpeedCases", "speed_cases_of"]


@dataclass
class SpeedCase:
    """A state of ``bench speed``: a world placed there and the plan to sample in it."""

    world: World
    specs: tuple[CostSpec, ...]


@runtime_checkable
class SpeedCases(Protocol):
    """A scenario with its own states to time (pick-place: free, holding, carry)."""

    def speed_cases(self) -> dict[str, SpeedCase]: ...


def speed_cases_of(scenario: Scenario) -> dict[str, SpeedCase]:
    """``scenario``'s speed cases; without its own, ``start``: the default case's start
    (seed 0) with the planner's first plan there."""
    if isinstance(scenario, SpeedCases):
        return scenario.speed_cases()
    request = ResetRequest(scenario=scenario.name, case=scenario.default_case, seed=0)
    world = scenario.new_world(request)
    state = state_message(world.read(), scenario.name)
    observer = scenario.observer()
    agent = AipAgent(scenario.task())
    agent.observe(observer(state))
    extras = observer.planner_extras(state)
    interface = scenario.plan_interface(lambda: extras)
    specs = interface.resolve_all(plan_alternatives(agent).alternatives)
    return {"start": SpeedCase(world, tuple(specs))}
