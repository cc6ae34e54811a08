"""Cube A beside the shelf's stand (case ``beside-stand``): where a cube knocked off the
stand comes to rest, neither the side grasp's hand nor a vertical hand fits; a top grasp
leaning away from the plate does, and the episode from there finishes in time."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from m3p2i_aip.core.types import CostSpec, EnvState, Trajectory
from m3p2i_aip.scenarios.pick_place import cases, costs, scene
from m3p2i_aip.scenarios.pick_place.arm import HOME_Q
from m3p2i_aip.scenarios.pick_place.scenario import PickPlaceScenario
from m3p2i_aip.scenarios.pick_place.side_grasp import SideGraspPlanner
from m3p2i_aip.schemas.messages import ResetRequest
from m3p2i_aip.services.loop import run_episode
from m3p2i_aip.services.plan_sources import plan_source

from tests.support import request_for

#: Where the pick knocked cube A in every realtime run of shelf seed 8 (docs/results.md).
KNOCKED_OFF = (-0.097, -0.444)


@pytest.fixture(scope="module")
def scenario(pick_place: PickPlaceScenario) -> PickPlaceScenario:
    return pick_place


def test_the_case_puts_cube_a_against_the_stands_front_face() -> None:
    cfg = scene.SceneConfig()
    nominal = cases.start_configuration("beside-stand", None, cfg)
    np.testing.assert_allclose(nominal.cube_a[:2], KNOCKED_OFF, atol=1e-9)
    assert nominal.cube_a[2] == pytest.approx(cfg.table_cube_z)
    front = cfg.shelf_xy[0] - cfg.shelf_size[0] / 2
    span = cfg.shelf_size[1] / 2 - cfg.cube_half
    ys = []
    for seed in range(20):
        a = cases.start_configuration("beside-stand", seed, cfg).cube_a
        yaw = 2 * np.arctan2(a[6], a[3])
        reach = cfg.cube_half * (abs(np.cos(yaw)) + abs(np.sin(yaw)))
        assert front - (a[0] + reach) == pytest.approx(cfg.beside_stand_gap)  # its nearest edge
        assert abs(a[1] - cfg.shelf_xy[1]) <= span and abs(yaw) <= cfg.jitter_yaw
        ys.append(a[1])
    assert max(ys) - min(ys) > span  # the seeds spread it along the face


def _stand_contacts(q: np.ndarray) -> int:
    """Contacts of the robot, at arm joints q (7,), with the stand in the world model."""
    world = scene.build_world_model()
    data = mujoco.MjData(world)
    data.qpos[:7] = q
    mujoco.mj_forward(world, data)
    stand = world.geom("shelf_stand").id
    return sum(1 for c in data.contact[: data.ncon] if c.dist < 0 and stand in (c.geom1, c.geom2))


def test_beside_the_stand_no_side_grasp_fits_and_a_leaning_top_grasp_does(
    scenario: PickPlaceScenario,
) -> None:
    start = scenario.start_of("beside-stand", None)
    a, b = (start.cube_a[:3], start.cube_a[3:]), (start.cube_b[:3], start.cube_b[3:])
    planner = scenario.side_planner
    assert "shelf_stand" in planner.obstacle_geoms
    assert planner.plan(*a, *b) is None
    # a planner blind to the stand plans the approach from +y, whose hand is in the stand
    # (the one that stalled 0.14 m off the cube for the whole episode)
    blind = SideGraspPlanner(
        scenario.rollout_model, np.array(HOME_Q), scene.SHELF_OBSTACLE_GEOMS, planner.cfg
    )
    g = blind.plan(*a, *b)
    assert g is not None and g.approach[1] < -0.8
    assert _stand_contacts(g.q_grasp) > 0
    # nearer the stand's +y end the front approach (pointing +x) is reached, but its place
    # pose is a reconfiguration away (the carry stalls with joint 5 at its limit)
    seed17 = scenario.start_of("beside-stand", 17)
    a17 = (seed17.cube_a[:3], seed17.cube_a[3:], seed17.cube_b[:3], seed17.cube_b[3:])
    assert planner.plan(*a17) is None
    lax = SideGraspPlanner(
        scenario.rollout_model, np.array(HOME_Q), scene.SHELF_GEOMS,
        dataclasses.replace(planner.cfg, max_carry=np.inf),
    )  # fmt: skip
    front = lax.plan(*a17)
    assert front is not None and front.approach[0] > 0.8
    assert np.abs(front.q_place - front.q_grasp).sum() > planner.cfg.max_carry
    # a vertical hand's wrist is in the plate; one leaning away from it clears the shelf
    target = a[0] + [0.0, 0.0, scenario.weights.reach_offset]
    down, across = np.array([0, 0, -1.0]), np.array([0, 1.0, 0])
    vertical = planner.ik.solve(target, down, across, np.array(HOME_Q))
    assert vertical.ok() and planner._clearance(vertical.q) < 0  # noqa: SLF001
    assert planner.top_clearance(*a) < 0
    assert planner.top_clearance(*a, lean=True) > 0
    # on the stand itself no leaning hand fits under the plate
    on_stand = scenario.start_of("shelf", None).cube_a
    assert planner.top_clearance(on_stand[:3], on_stand[3:], lean=True) < 0
    # so the side reach carries the blocked cost-to-go and the top reach less
    w = scenario.weights
    env = EnvState(values=dict(zip(costs.CUBE_POSE_SENSORS, (*a, *b), strict=True)))
    traj = _one_step(scenario, start.cube_a)
    side = costs.build_cost(CostSpec("reach", {"grasp": "side"}), w, (), planner)
    plain = costs.build_cost(CostSpec("reach", {"grasp": "side"}), w, (), None)
    top = costs.build_cost(CostSpec("reach", {"grasp": "top"}), w, (), planner)
    np.testing.assert_allclose(side(traj, env), plain(traj, env) + w.side_blocked)
    assert costs.top_clearance_value(traj, env, w, planner) < 0.5 * w.side_blocked
    assert top(traj, env)[0, 0] < side(traj, env)[0, 0]
    # against the stand's +y face the side grasp fits (from +y): there the top's
    # clearance is the vertical hand's and blocks it, as on the shelf
    plus_y = np.array([0.0, cfg_y_face(scenario), scenario.cfg.scene.table_cube_z])
    assert planner.plan(plus_y, a[1], *b) is not None
    env_y = EnvState(values=dict(zip(costs.CUBE_POSE_SENSORS, (plus_y, a[1], *b), strict=True)))
    assert costs.top_clearance_value(traj, env_y, w, planner) == pytest.approx(w.top_clearance)


def cfg_y_face(scenario: PickPlaceScenario) -> float:
    """y (m) of a cube on the table against the stand's +y face, 2 mm off it."""
    cfg = scenario.cfg.scene
    return cfg.shelf_xy[1] + cfg.shelf_size[1] / 2 + cfg.cube_half + cfg.beside_stand_gap


def _one_step(scenario: PickPlaceScenario, cube_a: np.ndarray) -> Trajectory:
    """One rollout step (K = T = 1) of the rollout model's state with the arm at home and
    cube A at ``cube_a`` (7,)."""
    m = scenario.rollout_model
    d = mujoco.MjData(m)
    d.qpos[:7] = HOME_Q
    adr = int(m.joint(f"{scene.CUBE_A}_joint").qposadr[0])
    d.qpos[adr : adr + 7] = cube_a
    mujoco.mj_forward(m, d)
    return Trajectory(
        d.qpos[None, None].copy(), d.qvel[None, None].copy(), np.zeros((1, 1, m.nu)),
        d.sensordata[None, None].copy(), scenario.layout, scenario.cfg.controller.dt,
    )  # fmt: skip


class _KnockedOff(PickPlaceScenario):
    """Starts every ``beside-stand`` episode at the case's nominal place (KNOCKED_OFF),
    whatever its seed; the seed still seeds the controller and cube B's jitter."""

    def start(self, request: ResetRequest) -> cases.StartConfig:
        st = super().start(request)
        return dataclasses.replace(st, cube_a=self.start_of(request.case, None).cube_a)


def test_episode_from_where_realtime_knocked_the_cube_finishes_in_time() -> None:
    # shelf seed 8 in realtime: the pick knocked cube A onto the table against the
    # stand's front face; started there in process, it was never grasped in 20 s (the
    # side reach, aiming at an approach whose hand is in the stand, stalled 0.14 m off the
    # cube, the top's vertical column blocked by the plate). Now the side alternative is
    # blocked and the top reach, leaning away from the plate, takes it: 11.5 s sim with
    # seed 0 (seeds 0-6 and 8: 11.2 to 17.2 s, seed 8 the slowest)
    sc = _KnockedOff()
    r = run_episode(sc, request_for(sc, "beside-stand", 0), plan_source(sc, "aip"))
    assert r.success, r.to_json()
    assert r.time < sc.default_timeout
    assert r.value("grasp") == "top"
    assert r.value("pos_error") < 0.01
