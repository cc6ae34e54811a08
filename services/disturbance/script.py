"""Disturbance scripts and their scheduler (pure: no bus, no simulator).

A script is a JSON file::

    {"seed": 3,
     "disturbances": [
        {"at_time": 4.0, "kind": "move_object", "target": "box", "random_free_place": true},
        {"on_observation": {"goal": 0}, "kind": "steal", "target": "box"},
        {"at_time": 1.0, "kind": "start_obstacle", "target": "dyn_obstacle",
         "velocity": [0.3, 0.0, 0.0]},
        {"at_time": 9.0, "kind": "stop_obstacle", "target": "dyn_obstacle"}]}

Each entry fires once per episode: ``at_time`` (sim time, s) on the first
State at or after it, ``on_observation`` on the first Observation whose
values contain every listed ``factor: value``. ``random_free_place`` (push-pull
``move_object``/``steal`` of the box) draws the pose when the entry fires,
seeded by ``(seed, episode, entry index)``: uniform in the arena, clear of the
walls, the fixed obstacle, the robot (``min_robot_distance`` m), the dynamic
obstacle and the goal (``min_goal_distance`` m).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Self

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ...scenarios.push_pull.cases import StartError, validate_start
from ...scenarios.push_pull.config import ArenaConfig
from ...scenarios.push_pull.world import Start
from ...schemas.messages import Disturbance, DisturbanceKind, Observation, State

__all__ = [
    "SCENARIO_TARGETS",
    "TARGETS",
    "DisturbanceScheduler",
    "DisturbanceScript",
    "ScriptError",
    "ScriptedDisturbance",
    "check_disturbance",
    "random_free_box_place",
]

Array = npt.NDArray[np.float64]

#: Which target each disturbance kind applies to (push-pull).
TARGETS: dict[str, str] = {
    "move_object": "box",
    "steal": "box",
    "start_obstacle": "dyn_obstacle",
    "stop_obstacle": "dyn_obstacle",
}
#: Scenario -> kind -> the targets it applies to (what ``disturbance/inject`` accepts).
SCENARIO_TARGETS: dict[str, dict[str, tuple[str, ...]]] = {
    "push-pull": {kind: (target,) for kind, target in TARGETS.items()},
    "pick-place": {"move_object": ("cube_a", "cube_b"), "steal": ("cube_a", "cube_b")},
}


class ScriptError(ValueError):
    """A disturbance script that cannot be read or is invalid."""


class ScriptedDisturbance(BaseModel):
    """One script entry: a trigger and the disturbance it sends.

    Attributes:
        at_time: fire at this sim time, s (exclusive with ``on_observation``).
        on_observation: fire when the observation contains these values.
        kind, target: as in :class:`~m3p2i_aip.schemas.messages.Disturbance`.
        pose: position (3,) or position + quaternion wxyz (7,), m.
        velocity: linear velocity (3,), m/s.
        random_free_place: draw the box pose at a random free place when firing.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    at_time: float | None = Field(default=None, ge=0.0)
    on_observation: dict[str, int] | None = Field(default=None, min_length=1)
    kind: DisturbanceKind
    target: str
    pose: list[float] | None = None
    velocity: list[float] | None = Field(default=None, min_length=3, max_length=3)
    random_free_place: bool = False

    @model_validator(mode="after")
    def _check(self) -> Self:
        if (self.at_time is None) == (self.on_observation is None):
            raise ValueError("give exactly one trigger: at_time or on_observation")
        if TARGETS[self.kind] != self.target:
            raise ValueError(f"kind {self.kind!r} applies to target {TARGETS[self.kind]!r}")
        if self.pose is not None and len(self.pose) not in (3, 7):
            raise ValueError("pose must have 3 (x y z) or 7 (x y z qw qx qy qz) numbers")
        if self.random_free_place and self.kind not in ("move_object", "steal"):
            raise ValueError("random_free_place applies to move_object and steal")
        if self.random_free_place and self.pose is not None:
            raise ValueError("give a pose or random_free_place, not both")
        if self.kind == "move_object" and self.pose is None and not self.random_free_place:
            raise ValueError("move_object needs a pose or random_free_place")
        if self.kind == "start_obstacle" and self.velocity is None:
            raise ValueError("start_obstacle needs a velocity")
        return self


class DisturbanceScript(BaseModel):
    """A seeded list of scripted disturbances (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    seed: int = Field(default=0, ge=0)
    min_robot_distance: float = Field(default=1.0, ge=0.0)
    min_goal_distance: float = Field(default=1.0, ge=0.0)
    disturbances: list[ScriptedDisturbance] = Field(default_factory=list, max_length=1000)

    @classmethod
    def load(cls, path: str | Path) -> DisturbanceScript:
        """Read and validate a JSON script; :class:`ScriptError` names the file and entry."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ScriptError(f"cannot read disturbance script {str(path)!r}: {exc}") from None
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            parts = [
                f"{'.'.join(str(p) for p in err['loc']) or 'script'}: {err['msg']}"
                for err in exc.errors()
            ]
            raise ScriptError(
                f"invalid disturbance script {str(path)!r}: " + "; ".join(parts)
            ) from None


def check_disturbance(
    disturbance: Disturbance, robot: str, scenario: str = "push-pull"
) -> str | None:
    """Why ``disturbance`` cannot be applied to ``robot`` in ``scenario``, or None if it can."""
    if disturbance.robot != robot:
        return f"robot: this injector serves {robot!r}, not {disturbance.robot!r}"
    kinds = SCENARIO_TARGETS[scenario]
    if disturbance.kind not in kinds:
        return f"kind: {scenario} supports {', '.join(kinds)}, not {disturbance.kind!r}"
    expected = kinds[disturbance.kind]
    if disturbance.target not in expected:
        return (
            f"target: {disturbance.kind} applies to {' or '.join(map(repr, expected))}, "
            f"not {disturbance.target!r}"
        )
    if disturbance.pose is not None and not np.isfinite(disturbance.pose).all():
        return "pose: must be finite"
    if scenario == "pick-place" and disturbance.pose is None:
        return f"pose: pick-place {disturbance.kind} needs the pose to put the cube at"
    return None


def random_free_box_place(
    arena: ArenaConfig,
    rng: np.random.Generator,
    *,
    robot: Array | None = None,
    goal: Array | None = None,
    dyn_obstacle: Array | None = None,
    min_robot_distance: float = 1.0,
    min_goal_distance: float = 1.0,
) -> tuple[float, float]:
    """A box position (x, y) m clear of walls, fixed obstacle, robot, goal and obstacle.

    Raises:
        RuntimeError: no free place found in 1000 draws.
    """
    lim = arena.wall_inner - arena.box_half - 0.05
    robot_xy = np.zeros(2) if robot is None else np.asarray(robot[:2], dtype=np.float64)
    for _ in range(1000):
        p = rng.uniform(-lim, lim, size=2)
        if robot is not None and np.linalg.norm(p - robot_xy) < min_robot_distance:
            continue
        if goal is not None and np.linalg.norm(p - np.asarray(goal[:2])) < min_goal_distance:
            continue
        if dyn_obstacle is not None and np.linalg.norm(p - np.asarray(dyn_obstacle[:2])) < 0.7:
            continue
        start = Start(
            robot=(float(robot_xy[0]), float(robot_xy[1])),
            box=(float(p[0]), float(p[1])),
            goal=(float(p[0]), float(p[1])),
        )
        try:
            validate_start(arena, start)
        except StartError:
            continue
        return float(p[0]), float(p[1])
    raise RuntimeError("no free place for the box")


class DisturbanceScheduler:
    """Decides which scripted disturbances fire, once each per episode.

    Feed it every State (:meth:`on_state`) and Observation
    (:meth:`on_observation`); each returns the disturbances to send now.

    Args:
        script: the script.
        robot: robot namespace put in the disturbances.
        arena: push-pull arena (for random free places).
    """

    def __init__(self, script: DisturbanceScript, robot: str, arena: ArenaConfig | None = None):
        self.script = script
        self.robot = robot
        self.arena = arena or ArenaConfig()
        self.episode: int | None = None
        self.fired: set[int] = set()
        self.last_state: State | None = None

    @property
    def needs_state(self) -> bool:
        """Whether an entry reads States: an ``at_time`` trigger or a random free place."""
        return any(e.at_time is not None or e.random_free_place for e in self.script.disturbances)

    @property
    def needs_observation(self) -> bool:
        """Whether an entry fires ``on_observation``."""
        return any(e.on_observation is not None for e in self.script.disturbances)

    def _enter(self, episode: int) -> None:
        if episode != self.episode:
            self.episode = episode
            self.fired = set()

    def on_state(self, state: State) -> list[Disturbance]:
        """The ``at_time`` entries due at ``state.sim_time`` (s) not fired this episode."""
        if self.episode is not None and state.episode < self.episode:
            return []
        self._enter(state.episode)
        self.last_state = state
        due = [
            i
            for i, entry in enumerate(self.script.disturbances)
            if i not in self.fired and entry.at_time is not None and state.sim_time >= entry.at_time
        ]
        return [self._fire(i, state.sim_time) for i in due]

    def on_observation(self, obs: Observation) -> list[Disturbance]:
        """The ``on_observation`` entries matching ``obs`` not fired this episode."""
        if self.episode is not None and obs.episode < self.episode:
            return []
        self._enter(obs.episode)
        due = [
            i
            for i, entry in enumerate(self.script.disturbances)
            if i not in self.fired
            and entry.on_observation is not None
            and all(obs.values.get(k) == v for k, v in entry.on_observation.items())
        ]
        return [self._fire(i, obs.sim_time) for i in due]

    def _fire(self, index: int, sim_time: float) -> Disturbance:
        self.fired.add(index)
        entry = self.script.disturbances[index]
        pose = None if entry.pose is None else np.asarray(entry.pose, dtype=np.float64)
        if entry.random_free_place:
            pose = np.array([*self._random_place(index), self.arena.box_size[2] / 2])
        velocity = None if entry.velocity is None else np.asarray(entry.velocity, dtype=np.float64)
        return Disturbance(
            sim_time=sim_time,
            robot=self.robot,
            kind=entry.kind,
            target=entry.target,
            pose=pose,
            velocity=velocity,
        )

    def _random_place(self, index: int) -> tuple[float, float]:
        rng = np.random.default_rng([self.script.seed, self.episode or 0, index])
        state = (
            self.last_state if self.last_state and self.last_state.episode == self.episode else None
        )
        robot = goal = dyn = None
        if state is not None:
            if state.qpos.shape[0] >= 2:
                robot = state.qpos[:2]
            goal = state.extras.get("goal")
            dyn = state.extras.get("dyn_pos")
        return random_free_box_place(
            self.arena,
            rng,
            robot=robot,
            goal=goal,
            dyn_obstacle=dyn,
            min_robot_distance=self.script.min_robot_distance,
            min_goal_distance=self.script.min_goal_distance,
        )
