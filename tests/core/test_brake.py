"""Braking velocity-servoed joints at their force limit (core/brake.py), on the push-pull
robot (200 N on 10 kg)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from m3p2i_aip.core.brake import VelocityBrake
from m3p2i_aip.scenarios.push_pull.cases import Start
from m3p2i_aip.scenarios.push_pull.config import ArenaConfig
from m3p2i_aip.scenarios.push_pull.world import PushPullWorld

STILL = 0.01  # m/s
OPEN = Start(robot=(-2.5, -1.0), box=(0.0, 3.0), dyn_pos=(3.0, -3.0), dyn_speed=0.0)


def _moving(speed: tuple[float, float]) -> PushPullWorld:
    world = PushPullWorld(ArenaConfig(), OPEN)
    world.step(np.array([*speed, 0.0]), 0.4)  # at the commanded speed by then
    assert np.allclose(world.data.qvel[:2], speed, atol=1e-3)
    return world


def _still_after(world: PushPullWorld, step) -> tuple[float, float]:
    """(ms until every robot joint is slower than STILL, the largest reverse speed)."""
    v0 = np.array(world.data.qvel[:2])
    t0, reverse = world.time, 0.0
    for _ in range(200):
        step(world)
        v = np.array(world.data.qvel[:2])
        reverse = max(reverse, float(np.max(-np.sign(v0) * v)))
        if np.abs(v).max() < STILL:
            return (world.time - t0) * 1e3, reverse
    pytest.fail("the robot did not stop within 1 s")


@pytest.mark.parametrize("speed", [(3.0, 0.8), (-2.2, 1.5), (0.3, -0.2)])
def test_brake_stops_at_the_force_limit_without_reversing(speed) -> None:
    dt = ArenaConfig().world_timestep
    cfg = ArenaConfig()
    braked, reverse = _still_after(_moving(speed), lambda w: w.brake(np.zeros(3), dt))
    coasted, _ = _still_after(_moving(speed), lambda w: w.step(np.zeros(3), dt))
    # at 200 N on 10 kg a joint loses 20 m/s^2: v / 20 s, plus a step or two
    bound = max(abs(s) for s in speed) * cfg.robot_mass / cfg.robot_force_limit * 1e3
    assert braked <= bound + 2.5 * dt * 1e3, (braked, bound)
    assert braked < coasted, "the zero-velocity servo alone is slower (its exponential tail)"
    assert reverse < STILL, "it stops, it does not drive back"
    world = _moving(speed)
    for _ in range(100):
        world.brake(np.zeros(3), dt)
    pos = np.array(world.data.qpos[:2])
    world.brake(np.zeros(3), 0.5)
    assert np.abs(world.data.qpos[:2] - pos).max() < 1e-3, "held where it stopped"


def test_a_nonzero_hold_entry_is_kept() -> None:
    """Only the entries the hold commands to zero are braked (a gripper keeps squeezing)."""
    world = _moving((2.0, 0.0))
    brake = VelocityBrake(world.model)
    assert brake.actuators.tolist() == [0, 1], "vx and vy; the suction tendon is no servo"
    ctrl = brake.ctrl(world.data, np.array([0.0, 0.7, -1.0]))
    assert ctrl[1] == 0.7 and ctrl[2] == -1.0
    f = world.model.actuator_gainprm[0, 0] * (ctrl[0] - world.data.qvel[0])
    assert f == pytest.approx(-ArenaConfig().robot_force_limit), "the full force backwards"


def test_a_model_without_velocity_servos_is_left_alone() -> None:
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j" type="slide"/><geom size=".1" mass="1"/>'
        '</body></worldbody><actuator><motor joint="j"/>'
        '<position joint="j" kp="10"/></actuator></mujoco>'
    )
    brake = VelocityBrake(model)
    data = mujoco.MjData(model)
    data.qvel[0] = 1.0
    mujoco.mj_forward(model, data)
    assert len(brake.actuators) == 0
    assert brake.ctrl(data, np.zeros(2)).tolist() == [0.0, 0.0]
