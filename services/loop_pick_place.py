"""The in-process closed loop of one pick-place episode, in simulated time.

The world steps at its fine timestep; the AIP planner (1 Hz of sim time and
at once on an observation change) gives the alternatives (reach top + side,
pick, prePlace, place), the plan interface maps them to CostSpecs and M3P2I
runs every ``control_period`` seconds of sim time (25 Hz by default). The
episode succeeds when ``placed`` is observed (cube A on cube B within the
observer's thresholds, gripper open) and ends there, or at the timeout.

The ``reactive`` case adds three disturbances, their places drawn from the
episode seed (a hand moving the cubes, applied between controller steps):

1. ``move_a_reaching``: while the gripper reaches for cube A (closer than
   ``DisturbanceConfig.reach_trigger`` m, not yet holding), cube A is put
   at a random place on the table;
2. ``steal_a``: once cube A has been carried ``lift_trigger`` m up, it is
   taken out of the gripper and put at another random place;
3. ``move_b_carrying``: after the re-grasp, once cube A is lifted again,
   cube B is moved to a random place.

A disturbance is *recovered* when the task gets back past the stage it
undid: reach (1), hold (2), preplace or placed (3).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..scenarios.base import CostSpec
from ..scenarios.pick_place.cases import StartConfig
from ..scenarios.pick_place.scenario import PickPlaceScenario, PickPlaceWorld
from ..scenarios.pick_place.scene import CUBE_A, CUBE_B, SceneConfig
from .m3p2i.controller import M3P2I
from .m3p2i.evaluate import LocalEvaluator
from .m3p2i.rollout import RolloutBackend

log = logging.getLogger("m3p2i.loop.pick_place")

PlanSource = Callable[[float, dict[str, int]], Sequence[CostSpec]]
DISTURBANCES: tuple[str, ...] = ("move_a_reaching", "steal_a", "move_b_carrying")


class DisturbanceConfig(BaseModel):
    """Where and when the reactive case moves the cubes (m, s).

    Random places are drawn uniformly in the box ``x_range`` x ``y_range``
    on the table, at least ``min_separation`` from the other cube, at least
    ``min_move`` from where the moved cube was, and with the cube's centre at
    least ``shelf_clearance`` outside the shelf stand's footprint (a cube
    pressed against the stand leaves no room for a finger beside it).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    reach_trigger: float = Field(default=0.08, gt=0)
    lift_trigger: float = Field(default=0.04, gt=0)
    x_range: tuple[float, float] = (-0.12, 0.06)
    y_range: tuple[float, float] = (-0.2, 0.3)
    min_separation: float = Field(default=0.12, gt=0)
    min_move: float = Field(default=0.08, ge=0)
    yaw_range: float = Field(default=0.3, ge=0)
    shelf_clearance: float = Field(default=0.07, ge=0)


@dataclass
class PickPlaceResult:
    """The outcome of one pick-place episode (times in sim seconds, errors in m)."""

    scenario: str
    case: str
    success: bool
    time: float
    pos_error: float
    pos_error_at_success: float
    ori_error: float
    collisions: int
    recoveries: int
    disturbances: list[dict[str, Any]]
    grasp: str | None
    grasp_tilt: float | None
    controller_hz_median: float
    iteration_ms_median: float
    plans: list[dict[str, Any]]
    config: dict[str, Any] = field(default_factory=dict)
    share_history: list[dict[str, float]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "case": self.case,
            "success": self.success,
            "time": round(self.time, 4),
            "pos_error": self.pos_error,
            "pos_error_at_success": self.pos_error_at_success,
            "ori_error": self.ori_error,
            "collisions": self.collisions,
            "recoveries": self.recoveries,
            "disturbances": self.disturbances,
            "grasp": self.grasp,
            "grasp_tilt": self.grasp_tilt,
            "controller_hz_median": self.controller_hz_median,
            "iteration_ms_median": self.iteration_ms_median,
            "plans": self.plans,
            "config": self.config,
        }


class Disturber:
    """The reactive case's scripted hand: three cube moves, places drawn from ``seed``."""

    def __init__(self, cfg: DisturbanceConfig, seed: int, scene: SceneConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(10_000 + seed)
        self.table_z = scene.table_cube_z
        half = np.asarray(scene.shelf_size, float) / 2 + cfg.shelf_clearance
        centre = np.asarray(scene.shelf_xy, float)
        self._keep_out = (centre - half, centre + half)
        self.stage = 0
        self.events: list[dict[str, Any]] = []
        self._a_rest_z: float | None = None

    def _draw(self, avoid: np.ndarray, old: np.ndarray) -> tuple[float, float]:
        c = self.cfg
        for _ in range(200):
            x = float(self.rng.uniform(*c.x_range))
            y = float(self.rng.uniform(*c.y_range))
            p = np.array([x, y])
            lo, hi = self._keep_out
            if np.all(p > lo) and np.all(p < hi):
                continue
            if (
                np.linalg.norm(p - avoid[:2]) >= c.min_separation
                and np.linalg.norm(p - old[:2]) >= c.min_move
            ):
                return x, y
        raise RuntimeError("no free place on the table for a disturbance")

    def __call__(self, world: PickPlaceWorld, obs: dict[str, int]) -> str | None:
        """Apply the next disturbance if its trigger holds; return its name or None."""
        a = world.cube_pose(CUBE_A)[:3]
        b = world.cube_pose(CUBE_B)[:3]
        if self._a_rest_z is None:
            self._a_rest_z = float(a[2])
        name: str | None = None
        if self.stage == 0 and obs["hold"] == 1:
            if float(np.linalg.norm(world.ee_pos() - a)) < self.cfg.reach_trigger:
                xy = self._draw(b, a)
                world.place_cube(CUBE_A, xy, self.table_z, self._yaw())
                name = "move_a_reaching"
        elif self.stage == 1 and obs["hold"] == 0:
            if a[2] - self._a_rest_z > self.cfg.lift_trigger:
                xy = self._draw(b, a)
                world.place_cube(CUBE_A, xy, self.table_z, self._yaw())
                name = "steal_a"
        elif self.stage == 2 and obs["hold"] == 0:
            if a[2] - self._a_rest_z > self.cfg.lift_trigger:
                xy = self._draw(a, b)
                world.place_cube(CUBE_B, xy, self.table_z, self._yaw())
                name = "move_b_carrying"
        if name is not None:
            moved = CUBE_B if name == "move_b_carrying" else CUBE_A
            self.events.append(
                {
                    "name": name,
                    "time": round(world.time, 4),
                    "cube": moved,
                    "to": [round(float(v), 4) for v in world.cube_pose(moved)[:3]],
                    "recovered": False,
                }
            )
            self.stage += 1
            log.info("disturbance %s at t=%.2f s", name, world.time)
        return name

    def _yaw(self) -> float:
        r = self.cfg.yaw_range
        return float(self.rng.uniform(-r, r)) if r > 0 else 0.0

    def update_recovered(self, obs: dict[str, int]) -> None:
        """Mark the disturbances whose undone stage has been reached again."""
        for ev in self.events:
            if ev["recovered"]:
                continue
            if ev["name"] == "move_a_reaching" and obs["reach"] == 0:
                ev["recovered"] = True
            elif ev["name"] == "steal_a" and obs["hold"] == 0 and obs["reach"] == 0:
                ev["recovered"] = True
            elif ev["name"] == "move_b_carrying" and (obs["preplace"] == 0 or obs["placed"] == 0):
                ev["recovered"] = True


def _grasp_from_shares(history: list[dict[str, float]]) -> str | None:
    """The reach alternative with the larger mean weight share in ``history``."""
    top = [h.get("reach(grasp=top)", 0.0) for h in history]
    side = [h.get("reach(grasp=side)", 0.0) for h in history]
    if not top and not side:
        return None
    return "top" if float(np.mean(top)) >= float(np.mean(side)) else "side"


def run_pick_place(
    scenario: PickPlaceScenario,
    start: StartConfig,
    plan_source: PlanSource,
    *,
    seed: int = 0,
    timeout: float = 20.0,
    reactive: bool | None = None,
    disturbances: DisturbanceConfig | None = None,
    nthread: int | None = None,
    settle: float = 0.3,
    progress: Callable[[float, PickPlaceWorld, dict[str, int], dict[str, float]], None]
    | None = None,
    backend: RolloutBackend | None = None,
) -> PickPlaceResult:
    """Run one pick-place episode with alternatives from ``plan_source(time, obs)``.

    ``reactive`` (default: ``start.case == "reactive"``) enables the scripted
    disturbances. ``grasp`` in the result is the reach alternative that held
    the larger weight share over the last 0.4 s of reaching before the grasp
    that carried the cube (the last grasp that led to "hold"). ``time`` is
    the sim time of success (or the timeout); ``pos_error`` is measured after
    ``settle`` s more with the arm still and the gripper open (the released
    cube at rest on B), ``pos_error_at_success`` at the moment of success.
    """
    cfg = scenario.cfg
    ccfg = cfg.controller
    world = scenario.world(start)
    ctrl = M3P2I(ccfg, seed=seed)
    if reactive is None:
        reactive = start.case == "reactive"
    disturber = (
        Disturber(disturbances or DisturbanceConfig(), seed, cfg.scene) if reactive else None
    )
    own_backend = backend is None
    if backend is None:
        backend = RolloutBackend(
            scenario.rollout_model, ccfg.horizon, ccfg.dt, 2 * ccfg.samples_per_alternative, nthread
        )
    plans: list[dict[str, Any]] = []
    iter_ms: list[float] = []
    shares: list[dict[str, float]] = []
    reach_window: list[dict[str, float]] = []
    window = max(1, int(round(0.4 / cfg.control_period)))
    grasp: str | None = None
    grasp_tilt: float | None = None
    last_keys: tuple[str, ...] = ()
    prev_hold = 1
    success = False
    try:
        while world.time < timeout - 1e-9:
            obs = scenario.observe(world)
            if disturber is not None:
                if disturber(world, obs) is not None:
                    obs = scenario.observe(world)
                disturber.update_recovered(obs)
            if obs["hold"] == 0 and prev_hold == 1:
                grasp = _grasp_from_shares(reach_window)
                z = world.ee_zaxis()
                grasp_tilt = round(float(abs(z[2]) / max(np.linalg.norm(z), 1e-9)), 4)
            prev_hold = obs["hold"]
            if obs["placed"] == 0:
                success = True
                break
            specs = list(plan_source(world.time, obs))
            if not specs:
                log.warning("plan source gave no alternatives at t=%.2f s", world.time)
                break
            bound = scenario.skills(specs)
            keys = tuple(a.key for a in bound.alternatives)
            if keys != last_keys:
                plans.append(
                    {
                        "time": round(world.time, 4),
                        "obs": dict(obs),
                        "alternatives": [
                            {"action": s.action, "params": dict(s.params)} for s in specs
                        ],
                    }
                )
                last_keys = keys
            evaluator = LocalEvaluator(
                backend, scenario.layout, scenario.rollout_state(world), world.env(), bound.costs
            )
            t0 = time.perf_counter()
            res = ctrl.step(bound.alternatives, evaluator)
            iter_ms.append((time.perf_counter() - t0) * 1e3)
            sh = res.report.shares
            shares.append(sh)
            if any(k.startswith("reach") for k in sh):
                reach_window.append(sh)
                del reach_window[:-window]
            if not np.all(np.isfinite(res.command)):
                raise RuntimeError("controller produced a non-finite command")
            world.step(res.command, cfg.control_period)
            if progress is not None:
                progress(world.time, world, obs, sh)
    finally:
        if own_backend:
            backend.close()
    end_time = world.time
    err_at_success = world.place_error()
    if success and settle > 0:
        hold = np.zeros(ccfg.nu)
        hold[7:] = cfg.gripper.open
        world.step(hold, settle)
    med = float(np.median(iter_ms)) if iter_ms else 0.0
    events = disturber.events if disturber is not None else []
    return PickPlaceResult(
        scenario=scenario.name,
        case=start.case,
        success=success,
        time=end_time,
        pos_error=round(world.place_error(), 5),
        pos_error_at_success=round(err_at_success, 5),
        ori_error=round(world.place_ori_error(), 5),
        collisions=world.stick_contacts.hits,
        recoveries=sum(1 for e in events if e["recovered"]),
        disturbances=events,
        grasp=grasp,
        grasp_tilt=grasp_tilt,
        controller_hz_median=round(1000.0 / med, 2) if med > 0 else 0.0,
        iteration_ms_median=round(med, 3),
        plans=plans,
        share_history=shares,
    )
