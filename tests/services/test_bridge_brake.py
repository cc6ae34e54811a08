"""The sim bridge brakes a robot it holds (a world with ``brake``) and drives it again
on the next command."""

from __future__ import annotations

import numpy as np
import pytest
from m3p2i_aip.scenarios import registry
from m3p2i_aip.scenarios.push_pull.world import PushPullWorld
from m3p2i_aip.schemas.messages import ResetRequest
from m3p2i_aip.services.bridge.sim import SimBridge

STILL = 0.01  # m/s


def test_the_sim_bridge_brakes_while_it_holds_and_drives_after() -> None:
    bridge = SimBridge(registry.get_scenario("push-pull"))
    bridge.reset(ResetRequest(scenario="push-pull", case="middle-corner", seed=0))
    bridge.apply_command(np.array([2.5, 0.0, 0.0]))
    bridge.advance(0.4)
    bridge.hold()
    world = bridge.world
    assert isinstance(world, PushPullWorld)
    t0 = world.time
    while np.abs(world.data.qvel[:2]).max() >= STILL:
        bridge.advance(0.005)
        assert world.time - t0 < 0.2, "braked: about 125 ms from 2.5 m/s, not 210"
    bridge.apply_command(np.array([1.0, 0.0, 0.0]))
    bridge.advance(0.3)
    assert world.data.qvel[0] == pytest.approx(1.0, abs=0.01), "a command ends the braking"
