"""Message and reply models of the wire contract (pydantic v2).

Every model derives from :class:`Message`: it carries ``schema_version``,
``seq`` (per-publisher sequence number), ``sim_time`` (simulation seconds) and
``wall_time`` (Unix seconds). Unknown fields are refused (``extra="forbid"``),
floats must be finite, arrays are typed (see :mod:`m3p2i_aip.schemas.ndarray`).
Units: metres, radians, seconds, unless a field says otherwise.
"""

from __future__ import annotations

import time
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    JsonValue,
    StringConstraints,
    field_validator,
    model_validator,
)

from .keys import NAME_PATTERN
from .ndarray import ArraySpec, F64Matrix, F64Vector, arrays_equal
from .version import SCHEMA_VERSION

__all__ = [
    "MESSAGE_TYPES",
    "Ack",
    "BestTrajectory",
    "BridgeStatus",
    "Command",
    "ConfigReply",
    "ConfigRequest",
    "ControllerState",
    "Disturbance",
    "DisturbanceKind",
    "Estop",
    "Health",
    "InfoRequest",
    "Message",
    "Name",
    "Observation",
    "ParamValue",
    "Plan",
    "PlanAlternative",
    "PlanStatus",
    "PlannerState",
    "ResetReply",
    "ResetRequest",
    "RolloutGroup",
    "RolloutRequest",
    "RolloutResult",
    "State",
]

#: A robot, scenario, service, object, action or cost name (one key chunk).
Name = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
#: A value of an action or cost parameter.
ParamValue = bool | int | float | str | list[float]
#: A pose override: position ``(3,)`` or position + quaternion wxyz ``(7,)``; metres.
_Pose = Annotated[npt.NDArray[np.float64], ArraySpec("float64", shape=(None,), max_size=7)]
#: Named float64 arrays of any shape, e.g. ``{"dyn_obstacle_pos": (3,)}``.
_NamedArrays = dict[Name, Annotated[npt.NDArray[np.float64], ArraySpec("float64")]]


def _empty() -> npt.NDArray[np.float64]:
    """An empty float64 vector ``(0,)`` (the arrays of an idle controller)."""
    return np.zeros(0)


PlanStatus = Literal["action", "idle_success", "idle_fail"]
DisturbanceKind = Literal["move_object", "steal", "start_obstacle", "stop_obstacle"]


class _ArrayFields(BaseModel):
    """A model with numpy array fields: field-wise equality that understands them."""

    def __eq__(self, other: object) -> bool:
        if type(self) is not type(other):
            return NotImplemented
        assert isinstance(other, BaseModel)
        return arrays_equal(dict(self), dict(other))

    __hash__ = None  # type: ignore[assignment]


class Message(_ArrayFields):
    """Common header of every message.

    Attributes:
        schema_version: must equal :data:`~m3p2i_aip.schemas.version.SCHEMA_VERSION`.
        seq: sequence number set by the sender, ``>= 0``.
        sim_time: simulation time the message refers to, seconds.
        wall_time: sender's wall clock when the message was made, Unix seconds.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=False)

    schema_version: int = Field(default=SCHEMA_VERSION, json_schema_extra={"const": SCHEMA_VERSION})
    seq: int = Field(default=0, ge=0)
    sim_time: float = Field(default=0.0, ge=0.0)
    wall_time: float = Field(default_factory=time.time, ge=0.0)

    @field_validator("schema_version")
    @classmethod
    def _check_version(cls, value: int) -> int:
        if value != SCHEMA_VERSION:
            raise ValueError(f"schema_version {value} is not supported, expected {SCHEMA_VERSION}")
        return value


class InfoRequest(Message):
    """Request of the ``planner/state`` and ``controller/state`` queryables.

    Attributes:
        detail: ``controller/state``: also the best trajectory of each alternative
            and its cost per term (one extra rollout of the best samples, so it is
            asked for, not sent with every reply); the planner ignores it.
    """

    detail: bool = False


class Ack(Message):
    """Generic reply: ``ok`` or an ``error`` text (e.g. of ``disturbance/inject``)."""

    ok: bool
    error: str = ""


class State(Message):
    """Full state of one robot's world, published by the bridge every tick.

    Attributes:
        robot: robot namespace.
        scenario: scenario name, e.g. ``push_pull``.
        episode: episode id, increased by every reset.
        qpos: generalised positions ``(nq,)`` of the world model (m, rad, quaternions).
        qvel: generalised velocities ``(nv,)`` (m/s, rad/s).
        extras: named extra arrays, e.g. ``dyn_obstacle_pos`` ``(3,)`` m and
            ``dyn_obstacle_vel`` ``(3,)`` m/s.
        command_latency: realtime: how long the newest command the bridge applied
            had been on its way, s of sim time, from the State it answers (its
            ``for_sim_time``) to the tick that first applied it (the controller
            predicts that far ahead); ``None`` in lock-step or before a command.
            Optional: a bridge that does not send it leaves the controller to
            its own measure.
    """

    robot: Name
    scenario: Name
    episode: int = Field(ge=0)
    qpos: F64Vector
    qvel: F64Vector
    extras: _NamedArrays = Field(default_factory=dict)
    command_latency: float | None = Field(default=None, ge=0.0)


#: The most rows a Command's plan may have.
MAX_PLAN_ROWS = 1000


class Command(Message):
    """Control command from the controller to the bridge.

    Attributes:
        robot: robot namespace.
        episode: episode the command was computed in (the bridge drops others).
        ctrl: actuator command ``(nu,)`` (e.g. m/s for velocity actuators): what a bridge
            that plays one command holds until the next.
        for_sim_time: sim time of the state the command was computed from, s.
        plan: the control sequence the controller evaluated, ``(H, nu)``, row ``k``
            for ``plan_step`` s from ``plan_start + k * plan_step`` (s, at or after
            ``for_sim_time``: later when the controller predicted its latency); None:
            ``ctrl`` alone (a zero or hold command). A bridge plays the row of its own
            tick, counted from where it first applies the command (``plan_row``), and
            past the last row holds the robot.
    """

    robot: Name
    episode: int = Field(ge=0)
    ctrl: F64Vector
    for_sim_time: float = Field(ge=0.0)
    plan: F64Matrix | None = None
    plan_start: float | None = Field(default=None, ge=0.0)
    plan_step: float | None = Field(default=None, gt=0.0)

    @model_validator(mode="after")
    def _check_plan(self) -> Command:
        given = (self.plan is not None, self.plan_start is not None, self.plan_step is not None)
        if any(given) and not all(given):
            raise ValueError("plan, plan_start and plan_step come together")
        if self.plan is not None:
            rows, nu = self.plan.shape
            if nu != self.ctrl.shape[0] or not 1 <= rows <= MAX_PLAN_ROWS:
                raise ValueError(
                    f"plan must be (H, nu) with 1 <= H <= {MAX_PLAN_ROWS} and nu = "
                    f"{self.ctrl.shape[0]} (ctrl's), got {self.plan.shape}"
                )
            assert self.plan_start is not None
            if self.plan_start < self.for_sim_time - 1e-9:
                raise ValueError("plan_start must not be before for_sim_time")
        return self

    def plan_start_at(self, applied: float) -> float:
        """Where a bridge that first applies this command at sim time ``applied`` (s) starts
        its plan: at ``plan_start``, or where it is applied when it comes later. A late
        command's first row is still the one the controller chose to apply first, and
        its later rows were evaluated after it (played from ``plan_start``, the robot
        would skip them in a latency the controller did not predict)."""
        start = self.for_sim_time if self.plan_start is None else self.plan_start
        return max(start, applied)

    def plan_row(self, sim_time: float, start: float | None = None) -> int | None:
        """The plan's row for ``sim_time`` (s) of a plan started at ``start`` (s; default
        ``plan_start``; row 0 before it), None past its last row or without a plan."""
        if self.plan is None or self.plan_start is None or self.plan_step is None:
            return None
        origin = self.plan_start if start is None else start
        k = max(int(np.floor((sim_time - origin) / self.plan_step + 1e-9)), 0)
        return k if k < self.plan.shape[0] else None


class Observation(Message):
    """Symbolic observations from the observer, e.g. ``{"goal": 0, "reach": 1}``.

    Attributes:
        robot: robot namespace.
        episode: episode of the observed State.
        values: ``{factor: observation index}``.
        extras: the observed State's extras that the planner's actions take as
            parameters, e.g. push-pull's ``goal`` ``(2,)`` m (empty for a
            scenario whose actions need none, e.g. pick-place), so that the
            planner need not receive the States.
    """

    robot: Name
    episode: int = Field(ge=0)
    values: dict[Name, int]
    extras: _NamedArrays = Field(default_factory=dict)


class PlanAlternative(BaseModel):
    """One alternative of a plan: an action, its parameters and its cost function.

    Attributes:
        action: action template name, e.g. ``push``.
        params: action parameters, e.g. ``{"target": "box"}``.
        cost: name of the cost function the controller uses for it.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    action: Name
    params: dict[str, ParamValue] = Field(default_factory=dict)
    cost: Name


class Plan(Message):
    """Planner output: a status and the ordered alternatives (best first).

    ``status == "action"`` requires at least one alternative.
    """

    robot: Name
    episode: int = Field(ge=0)
    status: PlanStatus
    alternatives: list[PlanAlternative] = Field(default_factory=list, max_length=16)

    @model_validator(mode="after")
    def _check_alternatives(self) -> Plan:
        if self.status == "action" and not self.alternatives:
            raise ValueError("a plan with status 'action' needs at least one alternative")
        return self


class Disturbance(Message):
    """A disturbance applied by the bridge.

    Attributes:
        robot: robot namespace.
        kind: ``move_object`` (needs ``pose``), ``steal`` (the object leaves the
            robot's reach, ``pose`` optional), ``start_obstacle`` (needs
            ``velocity``), ``stop_obstacle``.
        target: object name in the scenario, e.g. ``box`` or ``dyn_obstacle``.
        pose: position ``(3,)`` or position + quaternion wxyz ``(7,)``, m.
        velocity: linear velocity ``(3,)``, m/s.
    """

    robot: Name
    kind: DisturbanceKind
    target: Name
    pose: _Pose | None = None
    velocity: Annotated[npt.NDArray[np.float64], ArraySpec("float64", shape=(3,))] | None = None

    @model_validator(mode="after")
    def _check_kind(self) -> Disturbance:
        if self.pose is not None and self.pose.shape not in ((3,), (7,)):
            raise ValueError(f"pose must have shape (3,) or (7,), got {self.pose.shape}")
        if self.kind == "move_object" and self.pose is None:
            raise ValueError("kind 'move_object' needs a pose")
        if self.kind == "start_obstacle" and self.velocity is None:
            raise ValueError("kind 'start_obstacle' needs a velocity")
        return self


class ResetRequest(Message):
    """Ask the bridge to start a new episode.

    Attributes:
        scenario: scenario name.
        case: benchmark case of the scenario, e.g. ``middle-corner``.
        seed: random seed of the episode.
        robot_pose, box_pose, goal_pose: optional overrides of the case's start,
            position ``(3,)`` or position + quaternion ``(7,)``, m (push-pull's).
        options: the scenario's episode options by name (its ``options_model``,
            e.g. pick-place's ``{"stick": true}``), checked by the bridge; optional,
            so a bridge of an earlier release still accepts a request without them.
    """

    scenario: Name
    case: Name
    seed: int = Field(default=0, ge=0)
    robot_pose: _Pose | None = None
    box_pose: _Pose | None = None
    goal_pose: _Pose | None = None
    options: dict[Name, JsonValue] = Field(default_factory=dict, max_length=64)


class Estop(Message):
    """The emergency stop of ``bridge/estop``: ``engage`` it (the robot holds within one
    tick and stays held, commands are dropped) or clear it (``engage=False``).

    Attributes:
        robot: robot namespace.
        engage: stop (True) or release (False).
        reason: why, for the bridge's log.
    """

    robot: Name
    engage: bool = True
    reason: str = Field(default="", max_length=200)


class BridgeStatus(Message):
    """Reply of ``bridge/status`` (``InfoRequest -> BridgeStatus``): whether the bridge
    drives the robot and, when it holds it, why.

    Attributes:
        robot: robot namespace.
        episode: current episode (0 before the first reset).
        driving: the newest tick applied a controller command.
        held_by: why the robot is held: ``estop`` (the emergency stop), ``guard``
            (a joint limit or the workspace box), ``watchdog`` (no fresh command),
            or ``""`` while driving.
        estop_reason: the reason given when the emergency stop was engaged.
        guard: the guard's reason (e.g. ``qpos[0] (robot x) = 3.61 above its limit
            3.50``), ``""`` unless it tripped; it holds until ``bridge/estop``
            clears it or a reset.
        clamped: commands clamped to the command limits so far.
        dropped: commands dropped while the emergency stop or the guard held the robot.
        guard_trips: times the guard tripped so far.
        held_ticks: realtime ticks spent holding so far.
    """

    robot: Name
    episode: int = Field(default=0, ge=0)
    driving: bool = False
    held_by: Literal["", "estop", "guard", "watchdog"] = ""
    estop_reason: str = Field(default="", max_length=200)
    guard: str = Field(default="", max_length=400)
    clamped: int = Field(default=0, ge=0)
    dropped: int = Field(default=0, ge=0)
    guard_trips: int = Field(default=0, ge=0)
    held_ticks: int = Field(default=0, ge=0)


class ResetReply(Message):
    """Reply of ``bridge/reset``: ``ok`` and the new ``episode`` id, or an ``error``."""

    ok: bool
    error: str = ""
    episode: int = Field(default=0, ge=0)


class PlannerState(Message):
    """Reply of ``planner/state``.

    Attributes:
        robot: robot namespace.
        episode: current episode.
        beliefs: posterior over the states of each factor, ``{factor: (n_states,)}``.
        free_energies: free energy per evaluated policy, ``{policy: F}`` (nats).
        status: status of the latest plan.
        alternatives: the latest plan's alternatives.
        step_ms: duration of the latest planning step, ms.
    """

    robot: Name
    episode: int = Field(ge=0)
    beliefs: dict[Name, F64Vector] = Field(default_factory=dict)
    free_energies: dict[str, float] = Field(default_factory=dict)
    status: PlanStatus = "idle_fail"
    alternatives: list[PlanAlternative] = Field(default_factory=list)
    step_ms: float = Field(default=0.0, ge=0.0)


class BestTrajectory(_ArrayFields):
    """The best sample of one alternative in the latest iteration (``controller/state``
    with ``InfoRequest.detail``).

    Attributes:
        key: the alternative's key (e.g. ``push(goal=[-3.75, -3.75],obj=box)``).
        cost: its discounted total cost (eq. 8), as the weights saw it.
        controls: its control sequence ``(T, nu)`` (actuator units, e.g. m/s).
        qpos: the rollout model's positions after each step under it ``(T, nq)``.
        cost_terms: its discounted total per term of the scenario's cost
            (``Scenario.cost_terms``; they add up to ``cost``).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    key: str = Field(min_length=1, max_length=256)
    cost: float
    controls: Annotated[npt.NDArray[np.float64], ArraySpec("float64", shape=(None, None))]
    qpos: Annotated[npt.NDArray[np.float64], ArraySpec("float64", shape=(None, None))]
    cost_terms: dict[str, float] = Field(default_factory=dict)


class ControllerState(Message):
    """Reply of ``controller/state``; arrays are ``(n_alt,)``, one entry per alternative.

    Attributes:
        robot: robot namespace.
        episode: current episode.
        alternatives: the alternatives being controlled.
        weight_shares: share of the blended update each alternative got, sums to 1.
        best_costs: lowest rollout cost per alternative.
        eta: effective sample size per alternative.
        beta: inverse temperature per alternative.
        timings_ms: durations of the latest iteration, e.g. ``{"rollout": 20.1}``, ms.
        rate_hz: achieved control rate, Hz.
        config_version: how many config changes (``controller/config``) the
            controller has applied (0: the config it started with).
        config_changes: the applied changes, ``{dotted field: value}``, each field's
            latest value (e.g. ``{"weights.box_goal": 20.0}``).
        best: with ``InfoRequest.detail``, the best sample of each alternative
            (empty otherwise, or before the first iteration).
    """

    robot: Name
    episode: int = Field(ge=0)
    alternatives: list[PlanAlternative] = Field(default_factory=list)
    weight_shares: F64Vector = Field(default_factory=_empty)
    best_costs: F64Vector = Field(default_factory=_empty)
    eta: F64Vector = Field(default_factory=_empty)
    beta: F64Vector = Field(default_factory=_empty)
    timings_ms: dict[str, float] = Field(default_factory=dict)
    rate_hz: float = Field(default=0.0, ge=0.0)
    config_version: int = Field(default=0, ge=0)
    config_changes: dict[str, JsonValue] = Field(default_factory=dict, max_length=256)
    best: list[BestTrajectory] = Field(default_factory=list, max_length=16)

    @model_validator(mode="after")
    def _check_lengths(self) -> ControllerState:
        n = len(self.alternatives)
        for name in ("weight_shares", "best_costs", "eta", "beta"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), one entry per alternative")
        if self.best and len(self.best) != n:
            raise ValueError(f"best must be empty or have {n} entries, one per alternative")
        return self


#: A dotted path into a scenario's config, e.g. ``controller.sampler.sigma``.
ConfigPath = Annotated[
    str, StringConstraints(pattern=r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*$", max_length=200)
]


class ConfigRequest(Message):
    """Request of ``controller/config``: change some of the controller's scenario config
    (``values``, by dotted field), or read it (no values).

    Attributes:
        values: ``{dotted field: new value}``, e.g. ``{"weights.box_goal": 20.0,
            "controller.sampler.sigma": [2.0, 2.0, 0.0001]}``; applied together,
            at the controller's next iteration, or refused together.
    """

    values: dict[ConfigPath, JsonValue] = Field(default_factory=dict, max_length=64)


class ConfigReply(Message):
    """Reply of ``controller/config``.

    Attributes:
        robot: robot namespace.
        ok: the request was accepted (or was a read).
        error: why it was refused, ``"<field>: <why>"``.
        field: the dotted field that was refused ("" when ok).
        config: the scenario config in force after the request (the accepted
            change included), as JSON.
        version: the config version it is (``ControllerState.config_version``
            once applied; the change is applied at the next iteration).
        changes: every change accepted so far, ``{dotted field: value}``.
    """

    robot: Name
    ok: bool
    error: str = ""
    field: str = ""
    config: dict[str, JsonValue] = Field(default_factory=dict)
    version: int = Field(default=0, ge=0)
    changes: dict[str, JsonValue] = Field(default_factory=dict)


class RolloutGroup(BaseModel):
    """Samples ``[start, stop)`` of a rollout request scored with one cost.

    Attributes:
        key: alternative key (the controller's label for the group).
        cost: cost function name.
        cost_params: parameters of the cost function.
        start, stop: sample index range along the ``M`` axis.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    key: str = Field(min_length=1, max_length=128)
    cost: Name
    cost_params: dict[str, ParamValue] = Field(default_factory=dict)
    start: int = Field(ge=0)
    stop: int = Field(ge=0)


class RolloutRequest(Message):
    """A batch of rollouts for a remote worker (sent with a query, answered by id).

    Attributes:
        request_id: id the result echoes.
        scenario: scenario spec the worker builds its rollout model from (JSON-like).
        initial_state: MuJoCo full-physics state ``(nstate,)``.
        controls: control sequences ``(M, T, nu)``, float32 or float64.
        groups: disjoint sample ranges covering ``M`` and their cost functions.
        env: named arrays the costs need, e.g. ``goal`` ``(3,)``.
        env_time: sim time the env values refer to, s.
        deadline: wall time after which the result is useless, Unix seconds.
    """

    request_id: str = Field(min_length=1, max_length=128)
    scenario: dict[str, JsonValue]
    initial_state: F64Vector
    controls: Annotated[
        npt.NDArray[Any], ArraySpec(("float64", "float32"), shape=(None, None, None))
    ]
    groups: list[RolloutGroup] = Field(min_length=1, max_length=64)
    env: _NamedArrays = Field(default_factory=dict)
    env_time: float = Field(default=0.0, ge=0.0)
    deadline: float = Field(ge=0.0)

    @model_validator(mode="after")
    def _check_groups(self) -> RolloutRequest:
        m = self.controls.shape[0]
        ranges = sorted((g.start, g.stop) for g in self.groups)
        end = 0
        for start, stop in ranges:
            if not start < stop <= m:
                raise ValueError(
                    f"group range [{start}, {stop}) must satisfy start < stop <= M={m}"
                )
            if start < end:
                raise ValueError(f"group ranges overlap at sample {start}")
            end = stop
        return self


class RolloutResult(Message):
    """A worker's answer: the per-step costs of every rollout.

    Attributes:
        request_id: id of the request.
        worker_id: the worker that computed it.
        costs: cost of each sample at each step ``(M, T)``; workers clip
            diverged rollouts to a large finite penalty.
        compute_ms: worker compute time, ms.
    """

    request_id: str = Field(min_length=1, max_length=128)
    worker_id: Name
    costs: Annotated[npt.NDArray[np.float64], ArraySpec("float64", shape=(None, None))]
    compute_ms: float = Field(ge=0.0)


class Health(Message):
    """Periodic health of one service.

    Attributes:
        service: service name.
        id: service instance id.
        status: ``starting``, ``ok``, ``degraded`` or ``stopping``.
        uptime_s: seconds since the service started.
        received, rejected, dropped: per subscribed key expression, payloads
            decoded, refused by the codec, and lost to a full queue.
        published: per publisher key, messages sent (with ``received``, what
            ``m3p2i status`` turns into rates).
    """

    service: Name
    id: Name
    status: Literal["starting", "ok", "degraded", "stopping"]
    uptime_s: float = Field(default=0.0, ge=0.0)
    received: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict)
    published: dict[str, int] = Field(default_factory=dict)


#: Every top-level message, by class name (used by the JSON Schema export).
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        State,
        Command,
        Observation,
        Plan,
        Disturbance,
        ResetRequest,
        ResetReply,
        Estop,
        BridgeStatus,
        InfoRequest,
        Ack,
        PlannerState,
        ControllerState,
        ConfigRequest,
        ConfigReply,
        RolloutRequest,
        RolloutResult,
        Health,
    )
}
