"""Active Inference planner (AIP): pure core, no transport or simulator imports.

Beliefs over symbolic state factors, free-energy based policy selection,
adaptive action selection with backchaining and the plan alternatives of
the paper's Alg. 1, the plan interface to cost specs, the planner's rate
clock and a JSON-able ``inspect_plan`` report.

Typical use::

    from m3p2i_aip.services.aip import build_agent, plan_alternatives
    agent = build_agent("push-pull")
    agent.observe({"goal": 1})
    plan = plan_alternatives(agent)      # plan.names == ("push", "pull")
"""

from .agent import AipAgent
from .clock import PlannerClock
from .config import AgentConfig
from .desired import Stage, current_stage
from .errors import ObservationError, SpecError, UnknownActionError, UnknownScenarioError
from .factor_model import IDLE, FactorModel, PolicyEvaluation, StateEstimate
from .inspection import inspect_plan
from .interface import CostBuilder, PlanInterface, passthrough_builder
from .observation import validate_observation
from .planner import Planner
from .report import plan_to_dict
from .scenarios import build_agent, load_task, scenario_names
from .selection import Plan, PlanStatus, Selection, SelectionStep, plan_alternatives, select_action
from .templates import ActionTemplate, Condition, DesiredState, StateFactor, TaskSpec

__all__ = [
    "IDLE",
    "ActionTemplate",
    "AgentConfig",
    "AipAgent",
    "Condition",
    "CostBuilder",
    "DesiredState",
    "FactorModel",
    "ObservationError",
    "Plan",
    "PlanInterface",
    "PlanStatus",
    "Planner",
    "PlannerClock",
    "PolicyEvaluation",
    "Selection",
    "SelectionStep",
    "SpecError",
    "Stage",
    "StateEstimate",
    "StateFactor",
    "TaskSpec",
    "UnknownActionError",
    "UnknownScenarioError",
    "build_agent",
    "current_stage",
    "inspect_plan",
    "load_task",
    "passthrough_builder",
    "plan_alternatives",
    "plan_to_dict",
    "scenario_names",
    "select_action",
    "validate_observation",
]
