"""The scenario contract: what the loop, the nodes and the CLI need from every scenario,
as one typed Protocol.

A scenario bundle (``scenarios/<name>/``) implements :class:`Scenario`: its world,
rollout model, costs and alternatives, observer, planner task and cases; the
registry (``scenarios/registry.py``) is the only table of names, and nothing above
this layer knows a scenario by name. ``scenarios.base.ScenarioBase`` gives the
optional members defaults, so that a small scenario is a few dozen lines. What only
some scenarios have (the paper's results table, a scene of their own to draw, speed
cases, a world to export) are add-on protocols in ``scenarios/addons``, checked with
``isinstance`` as :class:`BrakingWorld` is.

The world side speaks the wire types (:class:`~m3p2i_aip.schemas.messages.State`,
``ResetRequest``, ``Disturbance``), the lowest layer, so that an episode in
one process and one over the bus read the same values through the same code.

Shapes: nq / nv / nu the world model's sizes, K samples, T horizon steps.
Units: metres, radians, seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..schemas.messages import Disturbance, Observation, ResetRequest, State
from .aip.interface import PlanInterface
from .aip.templates import ParamValue, TaskSpec
from .m3p2i.config import ControllerConfig
from .m3p2i.controller import Alternative
from .types import Array, CostFn, CostSpec, EnvState, SensorLayout, Trajectory

__all__ = [
    "BoundSkills",
    "BrakingWorld",
    "DisturbanceSchedule",
    "EpisodeTracker",
    "FieldError",
    "FixedPlan",
    "Reading",
    "Scenario",
    "ScenarioConfig",
    "StateObservationError",
    "StateObserver",
    "World",
    "state_message",
    "state_problem",
]


class FieldError(ValueError):
    """A request or option a scenario cannot carry out; ``field`` names the culprit
    (a ResetRequest field such as ``robot_pose``, an episode option, ``pose`` of a
    disturbance, ...). The message is ``"<field>: <why>"``."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.reason = message


class StateObservationError(ValueError):
    """A State the observer cannot interpret (wrong shapes, missing extras, ...)."""


class ScenarioConfig(BaseModel):
    """What every scenario's configuration has (bundles subclass it and add theirs).

    controller: the M3P2I parameters; control_period: sim seconds between
    controller iterations (0.04 s = 25 Hz); observer: the thresholds of the
    symbolic observer (a model of the bundle's; its fields are the ``--<field>``
    options of ``run``, ``up`` and ``serve observer``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    controller: ControllerConfig
    control_period: float = Field(default=0.04, gt=0)
    observer: BaseModel


#: One reading of a world: qpos (nq,), qvel (nv,), named extras, sim time (s).
Reading = tuple[Array, Array, dict[str, Array], float]


class World(Protocol):
    """One episode's simulated world, as the sim bridge and the in-process loop step it."""

    @property
    def time(self) -> float:
        """Sim time since the episode's start, s."""
        ...

    def read(self) -> Reading:
        """``(qpos (nq,), qvel (nv,), extras, sim_time)``; extras are float64 arrays
        (the scenario's table of them is in its world module)."""
        ...

    def step(self, ctrl: Array, duration: float) -> None:
        """Hold ``ctrl`` (nu,) for ``duration`` s of sim time (rounded to the timestep)."""
        ...

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """Move an object, start an obstacle, ...; :class:`FieldError` if impossible."""
        ...


@runtime_checkable
class BrakingWorld(World, Protocol):
    """A world whose robot can be stopped faster than by stepping its holding command."""

    def brake(self, hold: Array, duration: float) -> None:
        """Step ``duration`` s with ``hold`` (nu,), the robot's drives braking at their
        force limit until it stands (see :class:`~.brake.VelocityBrake`)."""
        ...


def state_message(
    reading: Reading,
    scenario: str,
    *,
    robot: str = "local",
    episode: int = 1,
    seq: int = 0,
    command_latency: float | None = None,
) -> State:
    """A world's reading as the State a bridge publishes (the in-process loop reads
    its world through the same message the stack's observer and controller get)."""
    qpos, qvel, extras, sim_time = reading
    return State(
        seq=seq,
        sim_time=sim_time,
        robot=robot,
        scenario=scenario,
        episode=episode,
        qpos=np.asarray(qpos, dtype=np.float64),
        qvel=np.asarray(qvel, dtype=np.float64),
        extras={k: np.asarray(v, dtype=np.float64) for k, v in extras.items()},
        command_latency=command_latency,
    )


def state_problem(scenario: Scenario, state: State) -> str | None:
    """Why ``state`` is not a State of ``scenario``'s world (name, qpos / qvel sizes), or
    None: what every node checks before it reads a State."""
    if state.scenario != scenario.name:
        return f"a State of scenario {state.scenario!r}, not {scenario.name!r}"
    nq, nv = scenario.state_size
    if state.qpos.shape != (nq,) or state.qvel.shape != (nv,):
        return (
            f"{scenario.name} States have qpos ({nq},) and qvel ({nv},), got "
            f"{state.qpos.shape} and {state.qvel.shape}"
        )
    return None


class StateObserver(Protocol):
    """A State -> the scenario's symbolic observation ``{factor: index}``."""

    def __call__(self, state: State) -> dict[str, int]:
        """Raises :class:`StateObservationError` for a State it cannot read."""
        ...

    def planner_extras(self, state: State) -> dict[str, Array]:
        """What the planner's actions take from ``state`` (push-pull: ``goal`` (2,) m),
        carried in the Observation so that the planner never needs the States."""
        ...


class DisturbanceSchedule(Protocol):
    """A scenario's own disturbances (pick-place's reactive hand), from the episode's
    States and Observations; each call returns the disturbances due now."""

    def on_state(self, state: State) -> list[Disturbance]: ...

    def on_observation(self, obs: Observation) -> list[Disturbance]: ...


class EpisodeTracker(Protocol):
    """Follows one episode and makes the scenario's result fields.

    Fed the same way in one process and over the stack: every Observation with
    the State it was computed from, the weight shares of controller iterations
    (every one in-process; sampled over the stack while ``wants_shares``), the
    plans and the disturbances applied.
    """

    @property
    def wants_shares(self) -> bool:
        """Whether the result needs the controller's weight shares now."""
        ...

    def on_plan(self, specs: Sequence[CostSpec]) -> None: ...

    def on_observation(self, state: State, obs: Mapping[str, int]) -> None: ...

    def on_shares(self, sim_time: float, shares: Mapping[str, float]) -> None: ...

    def on_disturbance(self, disturbance: Disturbance) -> None: ...

    def abort(self, state: State) -> str | None:
        """Why the episode cannot go on (an object left the arena), or None."""
        ...

    def result(self, success: State, final: State) -> dict[str, object]:
        """The result fields (errors, collisions, ...) from the State the success was
        observed in and the final State (after the settle, in-process)."""
        ...


@dataclass
class BoundSkills:
    """A plan's alternatives as the controller samples them, and their costs by key."""

    alternatives: list[Alternative]
    costs: dict[str, CostFn]


@dataclass(frozen=True)
class FixedPlan:
    """A fixed choice of actions for benchmarks (``--skill push``): action names and
    parameters, resolved through the scenario's plan interface like a planner's."""

    actions: tuple[tuple[str, Mapping[str, ParamValue]], ...]


@runtime_checkable
class Scenario(Protocol):
    """A scenario bundle (see the module docstring)."""

    @property
    def name(self) -> str:
        """Registry name, e.g. ``push-pull``."""
        ...

    @property
    def cfg(self) -> ScenarioConfig:
        """The configuration (controller, control period, observer and the bundle's own)."""
        ...

    @property
    def rollout_model(self) -> mujoco.MjModel:
        """The controller's rollout model (coarser than the world's)."""
        ...

    @property
    def layout(self) -> SensorLayout:
        """Where each sensor of the rollout model sits in its sensordata."""
        ...

    @property
    def state_size(self) -> tuple[int, int]:
        """``(nq, nv)`` of the world's State (what a bridge of this scenario publishes)."""
        ...

    @property
    def robot_dofs(self) -> tuple[int, ...]:
        """Indices into a State's ``qvel`` of the robot's own joints (its base and arm, the
        fingers too): the robot stands still when all of them do (``bench faults``)."""
        ...

    @property
    def cases(self) -> tuple[str, ...]:
        """Benchmark cases (``run --case``)."""
        ...

    @property
    def default_case(self) -> str: ...

    @property
    def default_timeout(self) -> float:
        """Episode timeout, sim s."""
        ...

    @property
    def done(self) -> tuple[str, int]:
        """The observation factor and value that end an episode with success."""
        ...

    @property
    def predict_latency(self) -> bool:
        """The realtime controller's default for latency prediction."""
        ...

    @property
    def lockstep_plan_sync(self) -> bool:
        """Lock-step stacks: each command waits for the plan of its own State's observation."""
        ...

    @property
    def options_model(self) -> type[BaseModel]:
        """Per-episode options (``run`` / ``up`` flags, ``ResetRequest.options``)."""
        ...

    @property
    def fixed_plans(self) -> Mapping[str, FixedPlan]:
        """Fixed action choices for benchmarks, by name (``--skill``; ``aip`` is the planner)."""
        ...

    @property
    def plan_extras(self) -> Mapping[str, tuple[int, ...]]:
        """Extras the planner's actions need from the observation, and their shapes."""
        ...

    @property
    def disturbance_targets(self) -> Mapping[str, tuple[str, ...]]:
        """Disturbance kind -> the targets it applies to (what ``disturbance/inject`` takes)."""
        ...

    @property
    def result_line_fields(self) -> tuple[str, ...]:
        """Result fields printed on the result line after the common ones."""
        ...

    def with_config(self, config: Mapping[str, object]) -> Scenario:
        """The same bundle with ``config`` (full or partial, merged into this one's)
        validated by its config model; pydantic's ValidationError or FieldError."""
        ...

    # -- episodes -------------------------------------------------------------------
    def check_request(self, request: ResetRequest) -> None:
        """Raise :class:`FieldError` if :meth:`new_world` would refuse ``request``."""
        ...

    def new_world(self, request: ResetRequest) -> World:
        """The world of a new episode: case, seed, pose overrides and options of
        ``request``, validated (:class:`FieldError` names the field)."""
        ...

    def hold_command(self, last: Array | None) -> Array:
        """The command (nu,) that holds the robot still after ``last`` (None: nothing was
        commanded yet): velocities zero, a tool keeps what it holds (the bridge's hold
        when commands stop, the controller's answer while the planner is idle)."""
        ...

    def settle(self) -> tuple[Array, float] | None:
        """In-process, after success: the command (nu,) held for the duration (s)
        before the final State is read (pick-place: the gripper open, at rest), or None."""
        ...

    # -- controller -----------------------------------------------------------------
    def rollout_state(self, qpos: Array, qvel: Array, time: float) -> Array:
        """A world state (qpos (nq,), qvel (nv,), sim time s) as a rollout-model state."""
        ...

    def env(self, extras: Mapping[str, Array], time: float) -> EnvState:
        """The costs' environment from a State's extras at sim time ``time``."""
        ...

    def sampled(self, specs: Sequence[CostSpec]) -> list[CostSpec]:
        """The specs the controller samples for a plan's ``specs``."""
        ...

    def skills(self, specs: Sequence[CostSpec]) -> BoundSkills:
        """Alternatives and cost functions of ``specs`` (KeyError/ValueError if unknown)."""
        ...

    def cost_terms(self, spec: CostSpec, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """The cost of ``spec`` on ``traj`` split into its terms, ``{term: (K, T)}``, which
        add up to the cost (what ``controller/state`` reports per term; a scenario
        without a breakdown returns ``{"total": cost}``)."""
        ...

    # -- observer and planner -------------------------------------------------------
    def observer(self) -> StateObserver:
        """The symbolic observer with this config's thresholds."""
        ...

    def task(self) -> TaskSpec:
        """The planner's task: state factors, action templates, desired states."""
        ...

    def plan_interface(self, extras: Callable[[], Mapping[str, Array]]) -> PlanInterface:
        """Action name -> CostSpec builder; ``extras()`` gives the latest observation's
        :attr:`plan_extras` (the goal, ...)."""
        ...

    # -- disturbances ---------------------------------------------------------------
    def disturbance_schedule(self, robot: str) -> DisturbanceSchedule | None:
        """The scenario's own disturbances for ``robot``'s episodes, or None."""
        ...

    def check_disturbance(self, disturbance: Disturbance) -> str | None:
        """Why ``disturbance`` cannot be sent to this scenario's bridge, or None."""
        ...

    def free_place(
        self,
        target: str,
        state: State | None,
        rng: np.random.Generator,
        min_robot_distance: float = 1.0,
        min_goal_distance: float = 1.0,
    ) -> Array:
        """A random free position (3,) m for ``target`` (a script's ``random_free_place``),
        at least the given distances from the robot and the goal of ``state``;
        :class:`FieldError` if the scenario draws none for ``target``."""
        ...

    # -- reporting ------------------------------------------------------------------
    def tracker(self) -> EpisodeTracker:
        """A fresh tracker of one episode."""
        ...

    def status(self, state: State) -> str:
        """The scenario's part of a progress or status line."""
        ...
