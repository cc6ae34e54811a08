"""The push-pull bundle (paper Sec. V-A): an omnidirectional robot takes a box to a goal,
pushing it or pulling it with suction; Table I.

World, starts and disturbances: :mod:`.world`, :mod:`.cases`; rollout model:
:mod:`.model`; costs: :mod:`.costs`; observer: :mod:`.observer`; planner task:
:mod:`.actions`; result fields: :mod:`.tracker`. Units: metres, radians, seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.aip.interface import CostBuilder, PlanInterface
from ...core.aip.templates import ParamValue, TaskSpec
from ...core.m3p2i.config import ControllerConfig, SamplerConfig
from ...core.m3p2i.controller import Alternative
from ...core.m3p2i.rollout import state_from
from ...core.scenario import (
    BoundSkills,
    EpisodeTracker,
    FieldError,
    FixedPlan,
    ScenarioConfig,
    World,
)
from ...core.types import Array, CostFn, CostSpec, EnvState, SensorLayout, Trajectory
from ...schemas.messages import ResetRequest, State
from ..addons import Column, SceneView, SpeedCase, TableSpec, WorldFile
from ..base import ScenarioBase
from ..rotations import yaw_of
from .actions import task_spec
from .cases import CASES, Start, StartError, make_start, random_free_box_place, validate_start
from .config import ArenaConfig
from .costs import CostWeights, build_skill
from .export import world_file
from .model import build_spec
from .observer import GoalObserverConfig, PushPullStateObserver
from .tracker import PushPullTracker, status
from .view import scene_view
from .world import PushPullWorld, world_to_rollout

NAME = "push-pull"

#: State extras a bridge may publish under the names of the State docstring.
_EXTRA_ALIASES = {"dyn_obstacle_pos": "dyn_pos", "dyn_obstacle_vel": "dyn_vel"}
#: What the costs read from the environment (the goal rides in each spec's params).
_ENV_KEYS = ("goal", "dyn_pos", "dyn_vel")

_PAPER = {
    ("middle-corner", "push"): ("0.1061 (0.0212)", "0.0198 (0.0217)", "6.2058 (6.8084)"),
    ("middle-corner", "pull"): ("0.1898 (0.0836)", "0.0777 (0.1294)", "25.1032 (13.7952)"),
    ("middle-corner", "multi"): ("0.1052 (0.0310)", "0.0041 (0.0045)", "3.7768 (0.8239)"),
    ("corner-corner", "push"): ("7.2679 (3.2987)", "0.0311 (0.0929)", "time-out"),
    ("corner-corner", "pull"): ("0.3065 (0.1778)", "0.1925 (0.2050)", "32.8838 (7.9240)"),
    ("corner-corner", "multi"): ("0.1375 (0.0091)", "0.0209 (0.0227)", "9.9473 (3.4591)"),
}
TABLE = TableSpec(
    title="Table I (push-pull)",
    cases=CASES,
    methods=("push", "pull", "multi", "aip"),
    default_cases=CASES,
    default_methods=("push", "pull", "multi", "aip"),
    trials=20,
    columns=(
        Column("pos error", "pos_error"),
        Column("ori error", "ori_error"),
        Column("time s", "time", "mean_std_ok"),
        Column("timeouts", "success", "count", False),
        Column("collisions", "collisions", "sum"),
    ),
    paper={k: {"pos error": v[0], "ori error": v[1], "time s": v[2]} for k, v in _PAPER.items()},
    paper_method={"aip": "multi"},
    notes=(
        "Ours: mean (std) over the trials; time over the successful trials, in sim seconds.",
        "Paper: IsaacGym on a GPU, 20 trials per cell (multi = the paper's multi-modal).",
    ),
)

#: ``bench speed`` states: the robot and box apart in the open, and the robot pressing
#: the box against a wall (contacts active), the moving obstacle parked.
SPEED_STARTS: dict[str, Start] = {
    "free": Start(
        robot=(-1.5, -1.0), box=(1.0, 1.0), goal=(-3.75, -3.75), dyn_speed=0.0, dyn_pos=(2.5, -2.5)
    ),
    "contact": Start(
        robot=(3.35, 0.0), box=(3.75, 0.0), goal=(3.75, 3.75), dyn_speed=0.0, dyn_pos=(-2.5, -2.5)
    ),
}


def _default_controller() -> ControllerConfig:
    return ControllerConfig(
        samples_per_alternative=200,
        horizon=15,
        dt=0.05,
        u_min=[-3.0, -3.0, 0.0],
        u_max=[3.0, 3.0, 1.0],
        sampler=SamplerConfig(sigma=[3.0, 3.0, 0.0001]),
    )


class PushPullConfig(ScenarioConfig):
    """Everything that configures a push-pull run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    arena: ArenaConfig = ArenaConfig()
    weights: CostWeights = CostWeights()
    observer: GoalObserverConfig = GoalObserverConfig()
    controller: ControllerConfig = Field(default_factory=_default_controller)
    control_period: float = Field(default=0.04, gt=0)


XY = tuple[float, float]


class PushPullOptions(BaseModel):
    """Per-episode options of push-pull (``run`` / ``up`` flags, ``ResetRequest.options``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: XY | None = Field(default=None, description="robot start X,Y (m)")
    box: XY | None = Field(default=None, description="box start X,Y (m)")
    goal: XY | None = Field(default=None, description="goal X,Y (m)")
    no_obstacle: bool = Field(default=False, description="keep the dynamic obstacle still")


def _constant(extras: Mapping[str, Array]) -> Callable[[], Mapping[str, Array]]:
    return lambda: extras


def _xy(pose: Array) -> XY:
    return float(pose[0]), float(pose[1])


class PushPullScenario(ScenarioBase[PushPullConfig, Start]):
    """The push-pull scenario (see the module docstring)."""

    name = NAME
    config_model = PushPullConfig
    cases = CASES
    default_case = "middle-corner"
    default_timeout = 60.0
    done = ("goal", 0)
    #: off: in 3 realtime ``up`` runs each (seeds 0-2) it took 20.9 / 7.2 / 7.3 s
    #: against 10.2 / 6.0 / 6.5 s without (every run succeeded)
    predict_latency = False
    lockstep_plan_sync = False
    options_model = PushPullOptions
    fixed_plans = {
        "push": FixedPlan((("push", {"obj": "box"}),)),
        "pull": FixedPlan((("pull", {"obj": "box"}),)),
        "multi": FixedPlan((("push", {"obj": "box"}), ("pull", {"obj": "box"}))),
    }
    plan_extras = {"goal": (2,)}
    disturbance_targets = {
        "move_object": ("box",),
        "steal": ("box",),
        "start_obstacle": ("dyn_obstacle",),
        "stop_obstacle": ("dyn_obstacle",),
    }
    result_line_fields = ("pos_error", "ori_error", "collisions")
    #: the world's robot x, y and free box (the rollout model's box is planar)
    state_size = (9, 8)

    def __init__(self, cfg: PushPullConfig | None = None) -> None:
        super().__init__(cfg)
        self.rollout_model = build_spec(self.cfg.arena, "rollout").compile()
        self._rdata = mujoco.MjData(self.rollout_model)
        self.layout = SensorLayout({})

    # -- episodes -------------------------------------------------------------------
    def start(self, request: ResetRequest) -> Start:
        """The case's seeded start with the request's overrides, validated.

        ``robot_pose`` / ``goal_pose`` give x, y; ``box_pose`` x, y and, with a
        quaternion, its yaw (the box rests on the floor); the options ``robot``,
        ``box``, ``goal`` (X, Y) and ``no_obstacle`` do the same from the command
        line. Errors name the request field that was given (``robot_pose`` or
        ``robot``, ...).
        """
        if request.scenario != self.name:
            raise FieldError("scenario", f"this is {self.name!r}, not {request.scenario!r}")
        case = self.check_case(request.case)
        opts = self.options_of(request, PushPullOptions)
        arena = self.cfg.arena
        base = make_start(arena, case, request.seed)
        robot, box, goal, yaw = base.robot, base.box, base.goal, base.box_yaw
        source: dict[str, str] = {}
        if request.robot_pose is not None:
            robot, source["robot"] = _xy(request.robot_pose), "robot_pose"
        if request.box_pose is not None:
            box, source["box"] = _xy(request.box_pose), "box_pose"
            if request.box_pose.shape == (7,):
                yaw = yaw_of(request.box_pose[3:7], "box_pose")
        if request.goal_pose is not None:
            goal, source["goal"] = _xy(request.goal_pose), "goal_pose"
        for name in ("robot", "box", "goal"):
            value = getattr(opts, name)
            if value is not None:
                source[name] = name
        start = Start(
            robot=opts.robot or robot,
            box=opts.box or box,
            goal=opts.goal or goal,
            box_yaw=yaw,
            dyn_pos=base.dyn_pos,
            dyn_heading=base.dyn_heading,
            dyn_speed=0.0 if opts.no_obstacle else base.dyn_speed,
        )
        try:
            validate_start(arena, start)
        except StartError as exc:
            raise FieldError(source.get(exc.field, exc.field), exc.reason) from None
        return start

    def world_of(self, start: Start) -> PushPullWorld:
        return PushPullWorld(self.cfg.arena, start)

    def export_world(self, request: ResetRequest) -> WorldFile:
        """The world model and start, the moving obstacle parked (:mod:`.export`)."""
        return world_file(self.cfg.arena, self.start(request))

    # -- controller -----------------------------------------------------------------
    def rollout_state(self, qpos: Array, qvel: Array, time: float) -> Array:
        """A world state (qpos (9,), qvel (8,), sim time s) as a rollout state: the box
        on planar joints (x, y, yaw)."""
        q, v = world_to_rollout(qpos, qvel)
        return state_from(self.rollout_model, self._rdata, q, v, time)

    def env(self, extras: Mapping[str, Array], time: float) -> EnvState:
        """The goal and the moving obstacle's position and velocity (m, m/s)."""
        values = {_EXTRA_ALIASES.get(k, k): v for k, v in extras.items()}
        return EnvState(
            time=time,
            values={k: np.asarray(values[k], np.float64) for k in _ENV_KEYS if k in values},
        )

    def skills(self, specs: Sequence[CostSpec]) -> BoundSkills:
        alts: list[Alternative] = []
        costs: dict[str, CostFn] = {}
        for spec in specs:
            skill = build_skill(spec, self.cfg.weights, self.cfg.arena)
            alts.append(Alternative(spec.key, skill.u_min, skill.u_max))
            costs[spec.key] = skill.cost
        return BoundSkills(alts, costs)

    def cost_terms(self, spec: CostSpec, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """robot_box, box_goal, ori, align_push or align_pull, act_pull, suction,
        room_pull and dyn_obs (module docstring of :mod:`.costs`), each (K, T)."""
        return build_skill(spec, self.cfg.weights, self.cfg.arena).cost.terms(traj, env)

    # -- observer and planner -------------------------------------------------------
    def observer(self) -> PushPullStateObserver:
        return PushPullStateObserver(self.cfg.observer)

    def task(self) -> TaskSpec:
        return task_spec()

    def plan_interface(self, extras: Callable[[], Mapping[str, Array]]) -> PlanInterface:
        """push/pull -> ``CostSpec(action, {"obj": <obj>, "goal": [x, y]})`` with the
        latest observation's goal (m, rounded to 0.1 mm)."""

        def builder(action: str) -> CostBuilder:
            def build(params: Mapping[str, ParamValue]) -> CostSpec:
                goal = np.asarray(extras()["goal"])
                g = [round(float(goal[0]), 4), round(float(goal[1]), 4)]
                return CostSpec(action, {"obj": str(params.get("obj", "box")), "goal": g})

            return build

        return PlanInterface({"push": builder("push"), "pull": builder("pull")})

    # -- disturbances ---------------------------------------------------------------
    def free_place(
        self,
        target: str,
        state: State | None,
        rng: np.random.Generator,
        min_robot_distance: float = 1.0,
        min_goal_distance: float = 1.0,
    ) -> Array:
        """A box position (x, y, resting z) clear of walls, obstacles, robot and goal."""
        if target != "box":
            raise FieldError("random_free_place", f"applies to the box, not {target!r}")
        robot = goal = dyn = None
        if state is not None:
            robot = state.qpos[:2] if state.qpos.shape[0] >= 2 else None
            goal = state.extras.get("goal")
            dyn = state.extras.get("dyn_pos")
        x, y = random_free_box_place(
            self.cfg.arena, rng, robot=robot, goal=goal, dyn_obstacle=dyn,
            min_robot_distance=min_robot_distance, min_goal_distance=min_goal_distance,
        )  # fmt: skip
        return np.array([x, y, self.cfg.arena.box_size[2] / 2])

    # -- reporting and benchmarks ---------------------------------------------------
    def tracker(self) -> EpisodeTracker:
        return PushPullTracker(self.cfg.arena)

    def status(self, state: State) -> str:
        return status(state)

    def scene_view(self) -> SceneView:
        return scene_view(self.cfg.arena)

    @property
    def table(self) -> TableSpec:
        return TABLE

    def fixed_specs(self, method: str, goal: Array) -> list[CostSpec]:
        """The CostSpecs of fixed plan ``method`` (push, pull, multi) towards ``goal`` (m)."""
        interface = self.plan_interface(_constant({"goal": np.asarray(goal, np.float64)}))
        return [interface.build(a, p) for a, p in self.fixed_plans[method].actions]

    def speed_cases(self) -> dict[str, SpeedCase]:
        """``free`` and ``contact`` (:data:`SPEED_STARTS`) with push and pull (N = 2)."""
        out: dict[str, SpeedCase] = {}
        for name, start in SPEED_STARTS.items():
            world: World = self.world_of(start)
            out[name] = SpeedCase(world, tuple(self.fixed_specs("multi", np.asarray(start.goal))))
        return out
