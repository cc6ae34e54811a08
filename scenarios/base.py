"""``ScenarioBase``: the contract's optional parts with defaults, for scenario bundles.

A bundle subclasses :class:`ScenarioBase` with its config model and start type,
builds its rollout model in ``__init__`` and implements :meth:`start`,
:meth:`world_of`, :meth:`observer` and :meth:`task`; everything else of
:class:`~m3p2i_aip.core.scenario.Scenario` has a default here (no disturbances,
no fixed plans, actions resolved with their own parameters). The add-ons of
``scenarios/addons`` (results table, scene view, speed cases, world export) are
members a bundle adds when it has them. The
registry (``registry.py``) checks at load time that a bundle is a
``Scenario``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import ClassVar, Generic, TypeVar, cast

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from ..core.aip.interface import PlanInterface, passthrough_builder
from ..core.aip.templates import TaskSpec
from ..core.m3p2i.controller import Alternative
from ..core.m3p2i.rollout import state_from
from ..core.scenario import (
    BoundSkills,
    DisturbanceSchedule,
    EpisodeTracker,
    FieldError,
    FixedPlan,
    Scenario,
    ScenarioConfig,
    StateObserver,
    World,
)
from ..core.types import Array, CostFn, CostSpec, EnvState, SensorLayout, Trajectory
from ..schemas.messages import Disturbance, ResetRequest, State

__all__ = ["NoOptions", "NoTracker", "ScenarioBase", "merge_config"]

C = TypeVar("C", bound=ScenarioConfig)
StartT = TypeVar("StartT")
O = TypeVar("O", bound=BaseModel)  # noqa: E741


#: Velocity dofs of a MuJoCo joint by type (free, ball, slide, hinge).
_JOINT_DOFS = {0: 6, 1: 3, 2: 1, 3: 1}


class NoOptions(BaseModel):
    """A scenario without per-episode options."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def merge_config(base: Mapping[str, object], over: Mapping[str, object]) -> dict[str, object]:
    """``over`` merged into ``base`` key by key (nested mappings merged, the rest replaced)."""
    out = dict(base)
    for key, value in over.items():
        old = base.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            out[key] = merge_config(old, value)
        else:
            out[key] = value
    return out


class NoTracker:
    """A tracker with no result fields of its own (the loop adds success and time)."""

    @property
    def wants_shares(self) -> bool:
        return False

    def on_plan(self, specs: Sequence[CostSpec]) -> None:
        return None

    def on_observation(self, state: State, obs: Mapping[str, int]) -> None:
        return None

    def on_shares(self, sim_time: float, shares: Mapping[str, float]) -> None:
        return None

    def on_disturbance(self, disturbance: Disturbance) -> None:
        return None

    def abort(self, state: State) -> str | None:
        return None

    def result(self, success: State, final: State) -> dict[str, object]:
        return {}


class ScenarioBase(ABC, Generic[C, StartT]):
    """Defaults of the scenario contract (see the module docstring).

    Class attributes a bundle sets: ``name``, ``config_model``, ``cases``,
    ``default_case`` and, where it differs, ``default_timeout``, ``done``,
    ``options_model``, ``fixed_plans``, ``plan_extras``, ``disturbance_targets``,
    ``predict_latency``, ``lockstep_plan_sync``, ``result_line_fields``.
    ``__init__`` must set ``rollout_model`` and ``layout`` (after calling this one).
    """

    name: ClassVar[str]
    config_model: ClassVar[type[ScenarioConfig]]
    cases: tuple[str, ...] = ()
    default_case: str = ""
    default_timeout: float = 20.0
    done: tuple[str, int] = ("goal", 0)
    predict_latency: bool = False
    lockstep_plan_sync: bool = False
    options_model: type[BaseModel] = NoOptions
    fixed_plans: Mapping[str, FixedPlan] = {}
    plan_extras: Mapping[str, tuple[int, ...]] = {}
    disturbance_targets: Mapping[str, tuple[str, ...]] = {}
    result_line_fields: tuple[str, ...] = ()

    cfg: C
    rollout_model: mujoco.MjModel
    layout: SensorLayout

    def __init__(self, cfg: C | None = None) -> None:
        # the config model is the subclass's (C): its defaults make one of C
        self.cfg = cfg if cfg is not None else cast(C, self.config_model.model_validate({}))
        self._scratch: mujoco.MjData | None = None

    @property
    def state_size(self) -> tuple[int, int]:
        """The rollout model's (nq, nv): a world of the same joint layout."""
        return int(self.rollout_model.nq), int(self.rollout_model.nv)

    @property
    def robot_dofs(self) -> tuple[int, ...]:
        """The dofs of the rollout model's actuated joints (a world of the same joint layout
        up to them; a bundle whose world differs overrides this)."""
        m = self.rollout_model
        joints = (int(m.actuator_trnid[i, 0]) for i in range(m.nu) if m.actuator_trntype[i] == 0)
        dofs = {int(m.jnt_dofadr[j]) + k for j in joints for k in range(_JOINT_DOFS[m.jnt_type[j]])}
        return tuple(sorted(dofs))

    # -- configuration --------------------------------------------------------------
    def with_config(self, config: Mapping[str, object]) -> Scenario:
        """This bundle with ``config`` merged into its config and validated."""
        merged = merge_config(self.cfg.model_dump(), config)
        cfg = type(self.cfg).model_validate(merged)
        built: Scenario = type(self)(cast(C, cfg))
        return built

    # -- episodes -------------------------------------------------------------------
    @abstractmethod
    def start(self, request: ResetRequest) -> StartT:
        """The validated start of ``request`` (:class:`FieldError` names the field)."""

    @abstractmethod
    def world_of(self, start: StartT) -> World:
        """The world of an episode from ``start``."""

    def check_request(self, request: ResetRequest) -> None:
        self.start(request)

    def new_world(self, request: ResetRequest) -> World:
        return self.world_of(self.start(request))

    def check_case(self, case: str) -> str:
        """``case`` if this scenario has it, else :class:`FieldError` naming ``case``."""
        if case not in self.cases:
            raise FieldError("case", f"unknown {self.name} case {case!r}; known: "
                             f"{', '.join(self.cases)}")  # fmt: skip
        return case

    def options_of(self, request: ResetRequest, model: type[O]) -> O:
        """``request.options`` validated by ``model`` (the bundle's ``options_model``);
        :class:`FieldError` naming the option."""
        try:
            return model.model_validate(request.options)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"]) or "options"
            raise FieldError(where, err["msg"]) from None

    def hold_command(self, last: Array | None) -> Array:
        """All zeros: velocity actuators stop the robot where it is."""
        return np.zeros(self.cfg.controller.nu)

    def settle(self) -> tuple[Array, float] | None:
        return None

    # -- controller -----------------------------------------------------------------
    def rollout_state(self, qpos: Array, qvel: Array, time: float) -> Array:
        """The world's qpos and qvel copied into a rollout state (the same joint layout)."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.rollout_model)
        return state_from(self.rollout_model, self._scratch, qpos, qvel, time)

    def env(self, extras: Mapping[str, Array], time: float) -> EnvState:
        """Every extra of the State, as float64 arrays."""
        values = {k: np.asarray(v, dtype=np.float64) for k, v in extras.items()}
        return EnvState(time=time, values=values)

    def sampled(self, specs: Sequence[CostSpec]) -> list[CostSpec]:
        return list(specs)

    def skills(self, specs: Sequence[CostSpec]) -> BoundSkills:
        """Alternatives within the controller's bounds, costs from :meth:`cost_of`."""
        alts: list[Alternative] = []
        costs: dict[str, CostFn] = {}
        for spec in specs:
            alts.append(Alternative(spec.key))
            costs[spec.key] = self.cost_of(spec)
        return BoundSkills(alts, costs)

    def cost_terms(self, spec: CostSpec, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """No breakdown: the whole cost as one term, ``{"total": (K, T)}``."""
        return {"total": np.asarray(self.skills([spec]).costs[spec.key](traj, env), float)}

    def cost_of(self, spec: CostSpec) -> CostFn:
        """The cost function of ``spec`` (bundles override this or :meth:`skills`)."""
        raise KeyError(f"{self.name} has no cost {spec.action!r}")

    # -- observer and planner -------------------------------------------------------
    @abstractmethod
    def observer(self) -> StateObserver: ...

    @abstractmethod
    def task(self) -> TaskSpec: ...

    def plan_interface(self, extras: Callable[[], Mapping[str, Array]]) -> PlanInterface:
        """Each action of the task resolved with its own template parameters."""
        names = sorted({a.name for a in self.task().actions})
        return PlanInterface({n: passthrough_builder(n) for n in names})

    # -- disturbances ---------------------------------------------------------------
    def disturbance_schedule(self, robot: str) -> DisturbanceSchedule | None:
        return None

    def check_disturbance(self, disturbance: Disturbance) -> str | None:
        """Kind and target against :attr:`disturbance_targets`; a finite pose."""
        kinds = self.disturbance_targets
        if disturbance.kind not in kinds:
            have = ", ".join(kinds) or "none"
            return f"kind: {self.name} supports {have}, not {disturbance.kind!r}"
        targets = kinds[disturbance.kind]
        if disturbance.target not in targets:
            return (
                f"target: {disturbance.kind} applies to {' or '.join(map(repr, targets))}, "
                f"not {disturbance.target!r}"
            )
        if disturbance.pose is not None and not np.isfinite(disturbance.pose).all():
            return "pose: must be finite"
        return None

    def free_place(
        self,
        target: str,
        state: State | None,
        rng: np.random.Generator,
        min_robot_distance: float = 1.0,
        min_goal_distance: float = 1.0,
    ) -> Array:
        raise FieldError("random_free_place", f"{self.name} draws no free place for {target!r}")

    # -- reporting ------------------------------------------------------------------
    def tracker(self) -> EpisodeTracker:
        return NoTracker()

    def status(self, state: State) -> str:
        return ""
