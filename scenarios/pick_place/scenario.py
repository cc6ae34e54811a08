"""The pick-place bundle (paper Sec. V-B): a Panda puts cube A on cube B, grasping from
the top or the side, while a hand moves the cubes (the reactive case); Table II.

World: :mod:`.world`; starts: :mod:`.cases`; models: :mod:`.scene`, :mod:`.arm`;
costs: :mod:`.costs`; observer: :mod:`.observer`; planner task: :mod:`.actions`;
the reactive hand: :mod:`.hand`; result fields: :mod:`.tracker`.

The gripper is *commanded by the active action*, not sampled: every
alternative pins the two finger channels through its own control bounds
(``Alternative.u_min == u_max`` on the finger dimensions): reach opens the
fingers, pick and prePlace close them, and place opens them at a fifth of
the reach speed (``GripperCommands.release``): fingers snapping open under
cube A kicked it up to 5 mm off B's centre (20 vanilla trials: final error
0.0065 -> 0.0047 m at 0.3, 0.0048 m at 0.5; 0.15 let the arm drift for
longer, 0.0066 m and 7.7 s). The controller samples only
the 7 arm joint velocities (rad/s); the finger channels of a sample are the
action's command. The blended command of alternatives that agree on the
gripper (reach top + side) keeps that command.

Sampling (ours, ``SamplingConfig``): one noise level does not suit both the
wide moves and the last centimetres. At the sampler's sigma the hand
jittered over cube B (cube A at 0.1-0.25 m/s) and came down the last 5 cm
in 1.2 s on average, while a smaller sigma (0.3 instead of 0.4) slowed the
reaches and the re-aims of the reactive case. So a plan of one alternative
(pick, prePlace, place) is sampled as two: the action at the sampler's
sigma and a copy of it, the same cost, at ``fine`` times sigma; M3P2I's
blend gives the weight to whichever finds the cheaper controls, the wide
one on the way and the fine one at the end. The batch is then the reach's
(top + side, 2 K), but the carry's rollouts, lifting the squeezed cube, cost
about twice the reach's: 37 ms per iteration where the single prePlace
took 23 ms (``bench speed --scenario pick-place``, ``carry``).
A copy of 40 samples (``fine_samples``) beside the action's 100 costs less
but gives back a quarter of the gain (``SamplingConfig``). The reach is
sampled at ``scale["reach"]`` times sigma (wider: it covers the longest
distances).

Cases: ``vanilla`` (cube A on the table, no disturbance), ``reactive`` (the
vanilla start; the hand of :mod:`.hand` moves the cubes at run time),
``shelf`` (cube A on the stand under the plate), ``table`` (the vanilla
placement, for the top / side grasp study) and ``beside-stand`` (cube A on
the table against the stand's front face, where a cube knocked off the
stand comes to rest). Units: metres, radians, seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ...core.aip.interface import CostBuilder, PlanInterface
from ...core.aip.templates import ParamValue, TaskSpec
from ...core.m3p2i.config import ControllerConfig, SamplerConfig
from ...core.m3p2i.controller import Alternative
from ...core.m3p2i.rollout import sensor_layout
from ...core.scenario import (
    BoundSkills,
    DisturbanceSchedule,
    EpisodeTracker,
    FieldError,
    ScenarioConfig,
)
from ...core.types import Array, CostFn, CostSpec, EnvState, Trajectory
from ...schemas.messages import Disturbance, ResetRequest, State
from ..addons import Column, SceneView, SpeedCase, TableSpec
from ..base import ScenarioBase
from .actions import task_spec
from .arm import FINGER_JOINTS, HOME_Q, ArmConfig
from .cases import StartConfig, start_configuration
from .costs import CUBE_POSE_SENSORS, ENV_STICK_POS, ENV_STICK_VEL, CostWeights, build_cost
from .hand import CubeHandScheduler, DisturbanceConfig
from .observer import ObserverConfig, PickPlaceStateObserver
from .obstacles import shelf_obstacles
from .scene import CUBE_A, SHELF_GEOMS, SceneConfig, build_rollout_model
from .side_grasp import SideGraspPlanner, SidePlannerConfig
from .tracker import PickPlaceTracker
from .view import scene_view
from .world import CUBES, EXTRA_PLACE_ERROR, MOVE_KINDS, PickPlaceWorld

NAME = "pick-place"
CASES: tuple[str, ...] = ("vanilla", "reactive", "shelf", "table", "beside-stand")
#: The ``GripperCommands`` field each action pins the fingers to.
GRIPPER_COMMANDS: dict[str, str] = {
    "reach": "open",
    "pick": "close",
    "prePlace": "close",
    "place": "release",
}


class SamplingConfig(BaseModel):
    """How the controller samples the actions, as multiples of the sampler's sigma.

    scale: action -> noise scale of its alternatives (others 1); fine: the noise
    scale of the copy a plan of a single alternative gets (None: no copy);
    fine_samples: the copy's number of samples (None: K, as the action's).
    At K the copy doubles the cost of a carry iteration (its rollouts squeeze
    the cube); 40 is cheaper but slower (50 + 50 trials: reactive 5.14 s
    against 4.92, vanilla 4.11 s and 0.0038 m against 3.61 s and 0.0031 m).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    scale: dict[str, float] = Field(default_factory=lambda: {"reach": 1.25})
    fine: float | None = Field(default=0.6, gt=0)
    fine_samples: int | None = Field(default=None, ge=2)

    @field_validator("scale")
    @classmethod
    def _known_positive(cls, v: dict[str, float]) -> dict[str, float]:
        for action, x in v.items():
            if action not in GRIPPER_COMMANDS:
                known = ", ".join(GRIPPER_COMMANDS)
                raise ValueError(f"unknown action {action!r}; known: {known}")
            if not x > 0:
                raise ValueError(f"{action}: the noise scale must be > 0")
        return v


class GripperCommands(BaseModel):
    """Finger velocity commands (ctrl units, see ``ArmConfig.finger_speed_scale``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    open: float = Field(default=1.5, gt=0, description="reach: open")
    close: float = Field(default=-1.5, lt=0, description="pick and prePlace: squeeze")
    release: float = Field(default=0.3, gt=0, description="place: open under cube A")


def _default_controller() -> ControllerConfig:
    return ControllerConfig(
        samples_per_alternative=100,
        horizon=8,
        dt=0.02,
        gamma=0.98,
        alpha_u=0.9,
        eta_bounds=(5.0, 20.0),
        u_min=[-2.0] * 7 + [-1.5, -1.5],
        u_max=[2.0] * 7 + [1.5, 1.5],
        sampler=SamplerConfig(sigma=[0.4] * 7 + [0.0001, 0.0001], knot_every=2, degree=2),
    )


class PickPlaceConfig(ScenarioConfig):
    """Everything that configures a pick-place run.

    control_period: seconds of sim time between controller iterations
    (0.04 s = 25 Hz); the controller's ``dt`` is the rollout model's control
    step (a whole multiple of ``scene.rollout_timestep``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    scene: SceneConfig = SceneConfig()
    arm: ArmConfig = ArmConfig()
    weights: CostWeights = CostWeights()
    observer: ObserverConfig = ObserverConfig()
    gripper: GripperCommands = GripperCommands()
    sampling: SamplingConfig = SamplingConfig()
    controller: ControllerConfig = Field(default_factory=_default_controller)
    control_period: float = Field(default=0.04, gt=0)


def gripper_bounds(
    action: str, cfg: PickPlaceConfig
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-alternative control bounds (nu,): arm free, fingers pinned to the action's command."""
    c = cfg.controller
    if action not in GRIPPER_COMMANDS:
        raise KeyError(f"unknown pick-place action {action!r}")
    f = float(getattr(cfg.gripper, GRIPPER_COMMANDS[action]))
    lo = tuple(c.u_min[:7]) + (f, f)
    hi = tuple(c.u_max[:7]) + (f, f)
    return lo, hi


_KEYS_ENV = (ENV_STICK_POS, ENV_STICK_VEL, *CUBE_POSE_SENSORS)

TABLE = TableSpec(
    title="Table II (reactive pick and place)",
    cases=CASES,
    methods=("aip",),
    default_cases=("vanilla", "reactive"),
    default_methods=("aip",),
    trials=50,
    columns=(
        Column("pos error", "pos_error"),
        Column("time s", "time", "mean_std_ok"),
        Column("recoveries", "recoveries", "sum"),
        Column("disturbances", "disturbances", "sum"),
        Column("grasp top", "grasp", "count_ok", "top"),
        Column("grasp side", "grasp", "count_ok", "side"),
        Column("stick hits", "collisions", "sum"),
    ),
    paper={
        ("vanilla", "aip"): {"M3P2I + AIP": "0.0075 (0.0036)", "RL": "0.0042 (0.0019)"},
        ("reactive", "aip"): {"M3P2I + AIP": "0.0117 (0.0166)", "RL": "0.0246 (0.0960)"},
    },
    notes=(
        "Ours: MuJoCo, mean (std) over the trials; position error (m) of cube A against the "
        "on-top-of-B position after release; time (sim s) over the successes.",
        "Paper: IsaacGym, 50 trials per cell, position error (ours = M3P2I + AIP, RL = "
        "IsaacGym cube stacking, 1500 training epochs).",
    ),
    paper_columns={"M3P2I + AIP": "pos error", "RL": "pos error"},
)

#: The carry's plan (one alternative; ``sampled`` adds its copy).
CARRY_SPECS: tuple[CostSpec, ...] = (CostSpec("prePlace", {}),)
#: The reach's plan (top and side).
REACH_SPECS: tuple[CostSpec, ...] = (
    CostSpec("reach", {"grasp": "top"}),
    CostSpec("reach", {"grasp": "side"}),
)


class PickPlaceOptions(BaseModel):
    """Per-episode options of pick-place (``run`` / ``up`` flags, ``ResetRequest.options``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stick: bool = Field(default=False, description="move the stick across the table once")


def _holding(world: PickPlaceWorld) -> None:
    """Put cube A between the fingers at the grasp point, fingers squeezing it."""
    m, d = world.model, world.data
    for j in FINGER_JOINTS:
        d.qpos[m.joint(j).qposadr[0]] = 0.024
    mujoco.mj_forward(m, d)
    ee = world.ee_pos()
    world.place_cube(CUBE_A, ee, world.cube_pose(CUBE_A)[3:7])
    world.step(np.r_[np.zeros(7), -1.5, -1.5], 0.1)


class PickPlaceScenario(ScenarioBase[PickPlaceConfig, StartConfig]):
    """The pick-place scenario (see the module docstring)."""

    name = NAME
    config_model = PickPlaceConfig
    cases = CASES
    default_case = "vanilla"
    default_timeout = 20.0
    done = ("placed", 0)
    #: on: in 12 realtime ``up`` runs (vanilla 1-4, reactive 3/4/5/9, shelf 1-3, table 1)
    #: on 2 cores, alternated, 12 succeeded with it and 2 without
    predict_latency = True
    #: in lock-step each command waits for the plan of its State's observation, as in-process
    lockstep_plan_sync = True
    options_model = PickPlaceOptions
    disturbance_targets = {kind: CUBES for kind in MOVE_KINDS}
    result_line_fields = ("pos_error", "grasp", "collisions", "recoveries")

    def __init__(self, cfg: PickPlaceConfig | None = None) -> None:
        super().__init__(cfg)
        if self.cfg.controller.nu != 9:
            raise ValueError("pick-place controller needs 9 control dimensions (7 arm + 2 fingers)")
        self._fine_k = self._fine_count()
        self.rollout_model = build_rollout_model(self.cfg.scene, self.cfg.arm)
        self.layout = sensor_layout(self.rollout_model)
        self.weights = self.cfg.weights
        self.obstacles = shelf_obstacles(self.cfg.scene)
        w = self.weights
        self.side_planner = SideGraspPlanner(
            self.rollout_model,
            np.array(HOME_Q),
            SHELF_GEOMS,
            SidePlannerConfig(
                psi=w.side_psi,
                standoff=w.side_standoff,
                reach_offset=w.reach_offset,
                place_height=w.preplace_height,
            ),
            w.joint_limits,
        )

    # -- episodes -------------------------------------------------------------------
    def start(self, request: ResetRequest) -> StartConfig:
        """The case's start (``reactive`` starts as ``vanilla``) with the seed's jitter;
        the option ``stick`` moves the stick across the table once."""
        if request.scenario != self.name:
            raise FieldError("scenario", f"this is {self.name!r}, not {request.scenario!r}")
        case = self.check_case(request.case)
        for name in ("robot_pose", "box_pose", "goal_pose"):
            if getattr(request, name) is not None:
                raise FieldError(name, "pick-place starts come from the case and seed only")
        opts = self.options_of(request, PickPlaceOptions)
        return self.start_of(case, request.seed, stick=opts.stick)

    def start_of(self, case: str, seed: int | None, stick: bool = False) -> StartConfig:
        """The start of ``case`` (``seed=None``: the nominal placement, no jitter)."""
        base = "vanilla" if case == "reactive" else case
        st = start_configuration(base, seed, self.cfg.scene)
        return StartConfig(
            case=case,
            arm_q=st.arm_q,
            fingers=st.fingers,
            cube_a=st.cube_a,
            cube_b=st.cube_b,
            stick_moving=stick,
            seed=seed or 0,
        )

    def world_of(self, start: StartConfig) -> PickPlaceWorld:
        return PickPlaceWorld(self.cfg.scene, self.cfg.arm, start)

    def hold_command(self, last: Array | None) -> Array:
        """Zero arm joint velocities; the two finger channels keep ``last``'s command, so
        that a held cube stays held (with them at zero the velocity servos stop squeezing
        and a held cube falls out within 0.2 s)."""
        ctrl = np.zeros(self.cfg.controller.nu)
        if last is not None:
            ctrl[7:] = np.asarray(last)[7:]
        return ctrl

    def settle(self) -> tuple[Array, float] | None:
        """0.3 s with the arm still and the gripper open (the released cube at rest on B)."""
        hold = np.zeros(self.cfg.controller.nu)
        hold[7:] = self.cfg.gripper.open
        return hold, 0.3

    # -- controller -----------------------------------------------------------------
    def env(self, extras: Mapping[str, Array], time: float) -> EnvState:
        """The stick's position and velocity and the cubes' poses (m, m/s, w x y z)."""
        return EnvState(
            time=time,
            values={k: np.asarray(extras[k], np.float64) for k in _KEYS_ENV if k in extras},
        )

    def _fine_count(self) -> int:
        """The fine copy's sample count; ValueError naming ``sampling.fine_samples`` if
        it is below the effective-sample band."""
        c = self.cfg.controller
        k = self.cfg.sampling.fine_samples
        return (
            c.samples_per_alternative if k is None else c.check_samples(k, "sampling.fine_samples")
        )

    def sampled(self, specs: Sequence[CostSpec]) -> list[CostSpec]:
        """The plan's specs, and for a plan of one alternative a copy with ``noise`` =
        ``sampling.fine`` (module docstring) unless that spec sets ``noise`` itself; the
        copy carries ``samples`` (``sampling.fine_samples``) unless that is K."""
        out = list(specs)
        cfg = self.cfg.sampling
        if len(out) != 1 or cfg.fine is None or "noise" in out[0].params:
            return out
        spec = out[0]
        fine: dict[str, Any] = {**spec.params, "noise": cfg.fine}
        if self._fine_k != self.cfg.controller.samples_per_alternative:
            fine["samples"] = self._fine_k
        return [spec, CostSpec(spec.action, fine)]

    def skills(self, specs: Sequence[CostSpec]) -> BoundSkills:
        """CostSpecs -> alternatives (fingers pinned per action, noise scale from the
        spec's ``noise`` param or ``sampling.scale``) and their CostFns."""
        alts: list[Alternative] = []
        costs: dict[str, CostFn] = {}
        for spec in specs:
            lo, hi = gripper_bounds(spec.action, self.cfg)
            scale = spec.params.get("noise", self.cfg.sampling.scale.get(spec.action, 1.0))
            if isinstance(scale, bool) or not isinstance(scale, int | float):
                raise ValueError(f"{spec.key}: noise must be a number, got {scale!r}")
            samples = spec.params.get("samples")
            if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int)):
                raise ValueError(f"{spec.key}: samples must be an integer, got {samples!r}")
            alts.append(Alternative(spec.key, lo, hi, float(scale), samples))
            costs[spec.key] = build_cost(spec, self.weights, self.obstacles, self.side_planner)
        return BoundSkills(alts, costs)

    def cost_terms(self, spec: CostSpec, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """The action's task term and the collision term (:meth:`.costs.PickPlaceCost.terms`)."""
        cost = build_cost(spec, self.weights, self.obstacles, self.side_planner)
        return cost.terms(traj, env)

    # -- observer and planner -------------------------------------------------------
    def observer(self) -> PickPlaceStateObserver:
        return PickPlaceStateObserver(self.cfg.observer)

    def task(self) -> TaskSpec:
        return task_spec()

    def plan_interface(self, extras: Callable[[], Mapping[str, Array]]) -> PlanInterface:
        """``reach(obj, grasp)`` -> ``CostSpec("reach", {"grasp": grasp})`` (psi = 1 top /
        0 side); ``pick`` / ``prePlace`` / ``place`` -> their costs without parameters."""

        def reach(params: Mapping[str, ParamValue]) -> CostSpec:
            return CostSpec("reach", {"grasp": str(params.get("grasp", "top"))})

        def plain(action: str) -> CostBuilder:
            return lambda params: CostSpec(action, {})

        return PlanInterface(
            {"reach": reach, "pick": plain("pick"), "prePlace": plain("prePlace"),
             "place": plain("place")}
        )  # fmt: skip

    # -- disturbances ---------------------------------------------------------------
    def disturbance_schedule(self, robot: str) -> DisturbanceSchedule:
        """The reactive case's hand (it acts only in ``reactive`` episodes)."""
        return CubeHandScheduler(robot, DisturbanceConfig(), self.cfg.scene)

    def check_disturbance(self, disturbance: Disturbance) -> str | None:
        """Kind and target, a finite pose, and a pose at all (a cube needs a place)."""
        error = super().check_disturbance(disturbance)
        if error is None and disturbance.pose is None:
            return f"pose: pick-place {disturbance.kind} needs the pose to put the cube at"
        return error

    # -- reporting and benchmarks ---------------------------------------------------
    def tracker(self) -> EpisodeTracker:
        return PickPlaceTracker(self.cfg.control_period)

    def status(self, state: State) -> str:
        """The observation and cube A's place error."""
        err = float(np.asarray(state.extras.get(EXTRA_PLACE_ERROR, np.full(1, np.nan)))[0])
        try:
            obs = " ".join(f"{k}={v}" for k, v in self.observer()(state).items())
        except ValueError:
            obs = "-"
        return f"{obs} place_err={err:.3f} m"

    def scene_view(self) -> SceneView:
        return scene_view(self.cfg.scene, self.cfg.arm)

    @property
    def table(self) -> TableSpec:
        return TABLE

    def speed_cases(self) -> dict[str, SpeedCase]:
        """``free`` (the arm in the open, the reach's top + side), ``holding`` (fingers
        squeezing cube A, the same plan) and ``carry`` (holding, the prePlace plan sampled
        with its fine copy: the heaviest iteration; its rollouts lift the squeezed cube)."""
        free = self.world_of(self.start_of("vanilla", None))
        held = self.world_of(self.start_of("vanilla", None))
        _holding(held)
        return {
            "free": SpeedCase(free, REACH_SPECS),
            "holding": SpeedCase(held, REACH_SPECS),
            "carry": SpeedCase(held, CARRY_SPECS),
        }
