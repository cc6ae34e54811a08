"""Pick-place bundle: skills, starts, observation, the reactive hand and seeded episodes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from m3p2i_aip.cli.main import main
from m3p2i_aip.core.m3p2i.controller import M3P2I
from m3p2i_aip.core.m3p2i.rollout import state_slices
from m3p2i_aip.core.scenario import FieldError
from m3p2i_aip.core.types import CostSpec
from m3p2i_aip.scenarios.pick_place.hand import DISTURBANCES, CubeHandScheduler, DisturbanceConfig
from m3p2i_aip.scenarios.pick_place.scenario import (
    CASES,
    PickPlaceScenario,
    SamplingConfig,
    gripper_bounds,
)
from m3p2i_aip.scenarios.pick_place.scene import CUBE_A, CUBE_B
from m3p2i_aip.scenarios.pick_place.world import StickContacts
from m3p2i_aip.schemas.messages import Observation
from m3p2i_aip.services.plan_sources import AipSource

from tests.support import episode, request_for, state_of


@pytest.fixture(scope="module")
def scenario(pick_place: PickPlaceScenario) -> PickPlaceScenario:
    return pick_place


def test_skills_pin_the_gripper_per_action(scenario: PickPlaceScenario) -> None:
    specs = [CostSpec("reach", {"grasp": "top"}), CostSpec("reach", {"grasp": "side"})]
    bound = scenario.skills(specs)
    assert [a.key for a in bound.alternatives] == ["reach(grasp=top)", "reach(grasp=side)"]
    g = scenario.cfg.gripper
    for alt in bound.alternatives:
        assert alt.u_min is not None and alt.u_max is not None
        assert alt.u_min[7:] == alt.u_max[7:] == (g.open, g.open)
        assert alt.u_min[:7] == tuple(scenario.cfg.controller.u_min[:7])
    lo, hi = gripper_bounds("prePlace", scenario.cfg)
    assert lo[7:] == hi[7:] == (g.close, g.close)
    lo, hi = gripper_bounds("place", scenario.cfg)
    assert lo[7:] == hi[7:] == (g.release, g.release) and 0 < g.release < g.open
    with pytest.raises(KeyError):
        gripper_bounds("wave", scenario.cfg)


def test_rollout_state_copies_the_world(scenario: PickPlaceScenario) -> None:
    world = scenario.world_of(scenario.start_of("vanilla", 3))
    world.step(np.r_[np.full(7, 0.3), 1.5, 1.5], 0.1)
    state = scenario.rollout_state(world.data.qpos, world.data.qvel, world.time)
    sl = state_slices(scenario.rollout_model)
    np.testing.assert_allclose(state[sl["qpos"]], world.data.qpos)
    np.testing.assert_allclose(state[sl["qvel"]], world.data.qvel)
    assert state[sl["time"]][0] == pytest.approx(world.time)
    assert world.time == pytest.approx(0.1)


def test_cases_and_observation(scenario: PickPlaceScenario) -> None:
    assert set(CASES) == {"vanilla", "reactive", "shelf", "table", "beside-stand"}
    r = scenario.start(request_for(scenario, "reactive", 5))
    v = scenario.start(request_for(scenario, "vanilla", 5))
    np.testing.assert_array_equal(r.cube_a, v.cube_a)
    assert (r.case, r.seed, r.stick_moving) == ("reactive", 5, False)
    assert scenario.start(request_for(scenario, "vanilla", 5, stick=True)).stick_moving
    shelf = scenario.start(request_for(scenario, "shelf", 5))
    assert shelf.cube_a[2] > v.cube_a[2] + 0.05
    with pytest.raises(FieldError, match="vanilla") as err:
        scenario.start(request_for(scenario, "kitchen", 0))
    assert err.value.field == "case"
    with pytest.raises(FieldError) as err:
        scenario.start(request_for(scenario, "vanilla", 0, wave=True))
    assert err.value.field == "wave"
    world = scenario.world_of(v)
    obs = scenario.observer()(state_of(scenario, world))
    assert obs == {"reach": 1, "hold": 1, "preplace": 1, "placed": 1}


def test_stick_contacts_count_hits() -> None:
    c = StickContacts()
    for touching in (False, True, True, False, True):
        c.record(touching)
    assert (c.steps, c.hits) == (3, 2)


def test_world_counts_a_stick_hit(scenario: PickPlaceScenario) -> None:
    world = scenario.world_of(scenario.start_of("vanilla", None))
    m, d = world.model, world.data
    mocap = int(m.body("stick").mocapid[0])
    hand = d.body("hand").xpos.copy()
    assert not world.start.stick_moving
    # put the stick through the hand: one world step sees the contact
    m.body_pos[m.body("stick").id] = hand
    d.mocap_pos[mocap] = hand
    mujoco.mj_forward(m, d)
    d.ctrl[:] = 0
    mujoco.mj_step(m, d)
    assert world._touching_stick()  # noqa: SLF001


def test_plan_source_maps_alternatives(scenario: PickPlaceScenario) -> None:
    src = AipSource(scenario)
    start = {"reach": 1, "hold": 1, "preplace": 1, "placed": 1}
    specs = src(0.0, start, {})
    assert [s.key for s in specs] == ["reach(grasp=top)", "reach(grasp=side)"]
    assert [s.key for s in src(0.5, {**start, "reach": 0}, {})] == ["pick"]
    assert [s.key for s in src(0.6, {**start, "reach": 0, "hold": 0}, {})] == ["prePlace"]
    assert [s.key for s in src(0.7, {**start, "hold": 0, "preplace": 0}, {})] == ["place"]
    assert src.runs == 4


def test_single_plans_get_a_fine_copy_and_reach_samples_wide(scenario: PickPlaceScenario) -> None:
    cfg = scenario.cfg.sampling
    assert cfg.fine is not None and cfg.fine < 1.0 < cfg.scale["reach"]
    place = scenario.sampled([CostSpec("prePlace", {"obj": "cube"})])
    assert cfg.fine_samples is None  # the copy has K samples, as the action
    assert [s.key for s in place] == ["prePlace(obj=cube)", f"prePlace(noise={cfg.fine},obj=cube)"]
    bound = scenario.skills(place)
    assert [a.noise_scale for a in bound.alternatives] == [1.0, cfg.fine]
    assert bound.alternatives[0].u_min == bound.alternatives[1].u_min  # same fingers
    # the copy's cost is the action's: the same numbers on the same rollouts
    traj, env = _held_trajectory(scenario)
    keys = [a.key for a in bound.alternatives]
    np.testing.assert_array_equal(bound.costs[keys[0]](traj, env), bound.costs[keys[1]](traj, env))
    reach = [CostSpec("reach", {"grasp": "top"}), CostSpec("reach", {"grasp": "side"})]
    assert scenario.sampled(reach) == reach  # two alternatives: the batch stays N = 2
    assert [a.noise_scale for a in scenario.skills(reach).alternatives] == [cfg.scale["reach"]] * 2
    own = [CostSpec("place", {"noise": 0.3})]
    assert scenario.sampled(own) == own
    assert scenario.skills(own).alternatives[0].noise_scale == 0.3
    with pytest.raises(ValueError, match="noise"):
        scenario.skills([CostSpec("place", {"noise": "wide"})])
    with pytest.raises(ValueError, match="noise_scale"):
        scenario.skills([CostSpec("place", {"noise": 0})])
    with pytest.raises(ValueError, match="unknown action 'wave'"):
        SamplingConfig(scale={"wave": 2.0})
    with pytest.raises(ValueError, match="must be > 0"):
        SamplingConfig(scale={"reach": 0.0})
    off = PickPlaceScenario(scenario.cfg.model_copy(update={"sampling": SamplingConfig(fine=None)}))
    assert len(off.sampled([CostSpec("pick")])) == 1
    small = PickPlaceScenario(
        scenario.cfg.model_copy(update={"sampling": SamplingConfig(fine_samples=40)})
    )
    both = small.sampled([CostSpec("pick")])
    assert [s.params for s in both] == [{}, {"noise": cfg.fine, "samples": 40}]
    controls, groups = M3P2I(small.cfg.controller).sample(small.skills(both).alternatives)
    k = scenario.cfg.controller.samples_per_alternative
    assert [(g.start, g.stop) for g in groups] == [(0, k), (k, k + 40)] and len(controls) == k + 40
    with pytest.raises(ValueError, match="sampling.fine_samples"):
        PickPlaceScenario(
            scenario.cfg.model_copy(update={"sampling": SamplingConfig(fine_samples=5)})
        )


def _held_trajectory(scenario: PickPlaceScenario):
    """Three zero-control rollouts from the vanilla start, as a Trajectory, and the env."""
    from m3p2i_aip.core.m3p2i.rollout import RolloutBackend
    from m3p2i_aip.core.types import Trajectory

    world = scenario.world_of(scenario.start_of("vanilla", 0))
    cc = scenario.cfg.controller
    controls = np.zeros((3, cc.horizon, cc.nu))
    controls[1, :, 0] = 0.5
    with RolloutBackend.for_controller(scenario.rollout_model, cc, 1, 1) as backend:
        state0 = scenario.rollout_state(world.data.qpos, world.data.qvel, world.time)
        out = backend.run(state0, controls)
        dt = backend.dt
    traj = Trajectory(out.qpos, out.qvel, controls, out.sensor, scenario.layout, dt)
    return traj, world.env()


def _observation(scenario: PickPlaceScenario, state) -> Observation:
    return Observation(
        sim_time=state.sim_time, robot="local", episode=state.episode,
        values=scenario.observer()(state),
    )  # fmt: skip


def test_the_hand_moves_cube_a_when_the_gripper_is_near(scenario: PickPlaceScenario) -> None:
    world = scenario.new_world(request_for(scenario, "reactive", 2))
    hand = CubeHandScheduler("local", DisturbanceConfig(), scenario.cfg.scene)
    state = state_of(scenario, world)
    assert hand.on_state(state) + hand.on_observation(_observation(scenario, state)) == []
    a0 = world.cube_pose(CUBE_A)[:3]
    world.place_cube(CUBE_A, world.ee_pos(), world.cube_pose(CUBE_A)[3:7])
    state = state_of(scenario, world)
    due = hand.on_state(state) + hand.on_observation(_observation(scenario, state))
    assert [(d.kind, d.target) for d in due] == [("move_object", CUBE_A)]
    world.apply_disturbance(due[0])
    a1 = world.cube_pose(CUBE_A)[:3]
    b = world.cube_pose(CUBE_B)[:3]
    assert np.linalg.norm(a1[:2] - a0[:2]) > 0.0
    assert np.linalg.norm(a1[:2] - b[:2]) >= DisturbanceConfig().min_separation
    assert a1[2] == pytest.approx(scenario.cfg.scene.table_cube_z)
    lo, hi = hand.hand._keep_out  # never beside the shelf stand
    assert not (np.all(a1[:2] > lo) and np.all(a1[:2] < hi))
    assert world.cube_moves == 1
    tracker = scenario.tracker()
    tracker.on_disturbance(due[0])
    moved = state_of(scenario, world)
    tracker.on_observation(moved, {"reach": 0, "hold": 1, "preplace": 1, "placed": 1})
    events = tracker.result(moved, moved)["disturbances"]
    assert [e["name"] for e in events] == ["move_a_reaching"] and events[0]["recovered"]


def test_the_hand_does_nothing_outside_the_reactive_case(scenario: PickPlaceScenario) -> None:
    world = scenario.new_world(request_for(scenario, "vanilla", 2))
    hand = CubeHandScheduler("local", DisturbanceConfig(), scenario.cfg.scene)
    world.place_cube(CUBE_A, world.ee_pos(), world.cube_pose(CUBE_A)[3:7])
    state = state_of(scenario, world)
    assert hand.on_state(state) + hand.on_observation(_observation(scenario, state)) == []


def test_cli_rejects_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, field in (
        (["--case", "kitchen"], "case"),
        (["--timeout", "0"], "timeout"),
        (["--seed", "-1"], "seed"),
        (["--threads", "0"], "threads"),
        (["--reach-threshold", "-1"], "--reach-threshold"),
    ):
        assert main(["run", "pick-place", *argv]) == 2
        assert f"error: {field}:" in capsys.readouterr().err


def test_seeded_vanilla_episode_succeeds(scenario: PickPlaceScenario) -> None:
    # seed 1: a Table II vanilla trial, 3.2 s sim
    r = episode(scenario, "vanilla", 1, timeout=15.0)
    assert r.success, r.to_json()
    assert r.value("grasp") == "top"
    assert r.value("pos_error") < 0.01
    assert r.value("collisions") == 0
    stages = [p["alternatives"][0]["action"] for p in r.plans]
    assert stages[:4] == ["reach", "pick", "prePlace", "place"]
    out = r.to_json()
    for key in ("scenario", "success", "time", "pos_error", "collisions", "recoveries", "grasp"):
        assert key in out
    assert {"controller_hz_median", "plans", "config"} <= set(out)


def test_seeded_reactive_episode_recovers_from_all_three_disturbances(
    scenario: PickPlaceScenario,
) -> None:
    # seed 9: cube A moved while reached, taken from the gripper, cube B moved (5.9 s sim)
    r = episode(scenario, "reactive", 9)
    assert r.success, r.to_json()
    assert [e["name"] for e in r.value("disturbances")] == list(DISTURBANCES)
    assert r.value("recoveries") == 3
    assert r.value("pos_error") < 0.0075


def test_seeded_episode_lets_the_crossing_stick_pass(scenario: PickPlaceScenario) -> None:
    # seed 5 with the stick crossing the workspace: the arm waits over its path and
    # stacks the cube after it passed (15.5 s sim, within the bench's 20 s); the stick is
    # never touched
    start = scenario.start(request_for(scenario, "vanilla", 5, stick=True))
    r = episode(scenario, "vanilla", 5, timeout=20.0, options={"stick": True})
    assert r.success, r.to_json()
    assert r.value("collisions") == 0
    cfg = scenario.cfg.scene
    passed_cube_a = (start.cube_a[1] - cfg.stick_y_range[0]) / cfg.stick_speed
    assert r.time > passed_cube_a  # the stick crossed cube A's place during the episode
