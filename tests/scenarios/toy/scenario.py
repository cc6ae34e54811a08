"""A third scenario in a few dozen lines: a point robot reaches a goal past an obstacle.

Registered by ``M3P2I_SCENARIOS=tests.scenarios.toy.scenario:ToyScenario`` only;
no other file knows its name (tests/stack/test_toy_scenario.py runs it through
``run``, ``up`` and ``bench speed``).
"""

from __future__ import annotations

import mujoco
import numpy as np
from m3p2i_aip.core.aip import ActionTemplate, DesiredState, StateFactor, TaskSpec
from m3p2i_aip.core.m3p2i.config import ControllerConfig, SamplerConfig
from m3p2i_aip.core.m3p2i.rollout import sensor_layout
from m3p2i_aip.core.scenario import FieldError, ScenarioConfig
from m3p2i_aip.scenarios.base import ScenarioBase
from pydantic import BaseModel, Field

XML = """<mujoco><option timestep="{ts}"/><worldbody><body><joint name="x" type="slide"
axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/><geom size=".1" mass="1"
contype="0" conaffinity="0"/></body></worldbody><actuator><velocity joint="x" kv="50"/>
<velocity joint="y" kv="50"/></actuator></mujoco>"""
GOAL, OBSTACLE, RADIUS = np.array([1.5, 0.0]), np.array([0.25, 0.0]), 0.35


class Thresholds(BaseModel):
    delta: float = Field(default=0.1, gt=0, description="at the goal within this, m")


class ToyConfig(ScenarioConfig):
    observer: Thresholds = Thresholds()
    controller: ControllerConfig = ControllerConfig(
        samples_per_alternative=64, horizon=10, dt=0.05, u_min=[-1.0, -1.0],
        u_max=[1.0, 1.0], sampler=SamplerConfig(sigma=[1.0], knot_every=2),
    )  # fmt: skip


class ToyWorld:
    def __init__(self, start: np.ndarray) -> None:
        self.model = mujoco.MjModel.from_xml_string(XML.format(ts=0.01))
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = start
        self.time = 0.0

    def read(self):
        d = self.data
        return np.array(d.qpos), np.array(d.qvel), {"goal": GOAL.copy()}, float(d.time)

    def step(self, ctrl: np.ndarray, duration: float) -> None:
        self.data.ctrl[:] = ctrl
        for _ in range(max(1, round(duration / self.model.opt.timestep))):
            mujoco.mj_step(self.model, self.data)
        self.time = float(self.data.time)

    def apply_disturbance(self, disturbance: object) -> None:
        raise FieldError("kind", "the toy world has no disturbances")


class Observer:
    def __init__(self, delta: float) -> None:
        self.delta = delta

    def __call__(self, state):
        return {"goal": int(np.linalg.norm(state.qpos - GOAL) > self.delta)}

    def planner_extras(self, state):
        return {}


def cost(traj, env):
    inside = np.linalg.norm(traj.qpos - OBSTACLE, axis=-1) < RADIUS
    return np.linalg.norm(traj.qpos - GOAL, axis=-1) + 20.0 * inside


class ToyScenario(ScenarioBase[ToyConfig, np.ndarray]):
    name, config_model, cases, default_case, default_timeout = (
        "dot",
        ToyConfig,
        ("open",),
        "open",
        8.0,
    )

    def __init__(self, cfg: ToyConfig | None = None) -> None:
        super().__init__(cfg)
        self.rollout_model = mujoco.MjModel.from_xml_string(XML.format(ts=0.05))
        self.layout = sensor_layout(self.rollout_model)

    def start(self, request):
        self.check_case(request.case)
        return np.array([-1.0, 0.0]) + np.random.default_rng(request.seed).uniform(-0.1, 0.1, 2)

    def world_of(self, start):
        return ToyWorld(start)

    def observer(self):
        return Observer(self.cfg.observer.delta)

    def task(self) -> TaskSpec:
        goal = StateFactor(name="goal", states=("at_goal", "not_at_goal"))
        reach = ActionTemplate(name="reach", postconditions={"goal": "at_goal"})
        return TaskSpec(name="dot", factors=(goal,), actions=(reach,),
                        desired=(DesiredState(goals={"goal": "at_goal"}),))  # fmt: skip

    def cost_of(self, spec):
        return cost
