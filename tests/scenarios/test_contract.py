"""Every registered scenario, and the toy of tests/scenarios/toy, under one contract: what
the stack assumes of a scenario without naming it.

- a world of every case publishes States of ``state_size``, and holding
  ``hold_command`` steps its sim time on;
- in every speed case, the cost terms that ``controller/state`` reports add up to the
  cost the controller weighs (the evaluator's, with a ``SplitCost``'s shared term once
  over the alternatives that share it);
- the scene view and the world export run (or the export says, on field ``scenario``,
  that the world is more than a model can say).
"""

from __future__ import annotations

import numpy as np
import pytest
from m3p2i_aip.core.m3p2i.controller import M3P2I
from m3p2i_aip.core.m3p2i.evaluate import LocalEvaluator
from m3p2i_aip.core.m3p2i.rollout import RolloutBackend
from m3p2i_aip.core.scenario import FieldError, Scenario, state_message
from m3p2i_aip.core.types import Trajectory
from m3p2i_aip.scenarios.addons import export_world_of, scene_view_of, speed_cases_of
from m3p2i_aip.scenarios.registry import BUILTIN, get_scenario
from m3p2i_aip.schemas import ResetRequest

from tests.scenarios.toy.scenario import ToyScenario

NAMES = [*sorted(BUILTIN), "toy"]


def _scenario(name: str) -> Scenario:
    return ToyScenario() if name == "toy" else get_scenario(name)


@pytest.mark.parametrize("name", NAMES)
def test_a_world_of_every_case_publishes_its_state_size(name: str) -> None:
    scenario = _scenario(name)
    nq, nv = scenario.state_size
    assert scenario.default_case in scenario.cases
    for case in scenario.cases:
        request = ResetRequest(scenario=scenario.name, case=case, seed=3)
        scenario.check_request(request)
        world = scenario.new_world(request)
        for _ in range(2):
            state = state_message(world.read(), scenario.name)
            assert state.qpos.shape == (nq,) and state.qvel.shape == (nv,), case
            assert np.all(np.isfinite(state.qpos)) and np.all(np.isfinite(state.qvel)), case
            hold = scenario.hold_command(None)
            assert hold.shape == (scenario.rollout_model.nu,), case
            world.step(hold, scenario.cfg.control_period)
        assert world.time == pytest.approx(2 * scenario.cfg.control_period, abs=1e-6), case


@pytest.mark.parametrize("name", NAMES)
def test_the_cost_terms_add_up_to_the_cost_the_controller_weighs(name: str) -> None:
    scenario = _scenario(name)
    c = scenario.cfg.controller
    cases = speed_cases_of(scenario)
    assert cases, "bench speed needs at least one case"
    for case_name, case in cases.items():
        state = state_message(case.world.read(), scenario.name)
        state0 = scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
        specs = {s.key: s for s in scenario.sampled(case.specs)}
        bound = scenario.skills(list(specs.values()))
        env = scenario.env(state.extras, state.sim_time)
        controls, groups = M3P2I(c, seed=2).sample(bound.alternatives)
        backend = RolloutBackend(scenario.rollout_model, c.horizon, c.dt, len(controls), 2)
        try:
            weighed = LocalEvaluator(backend, scenario.layout, state0, env, bound.costs)(
                controls, groups
            ).costs
            out = backend.run(state0, controls)
        finally:
            backend.close()
        assert weighed.shape == controls.shape[:2]
        for g in groups:
            sl = slice(g.start, g.stop)
            traj = Trajectory(
                qpos=out.qpos[sl], qvel=out.qvel[sl], ctrl=controls[sl], sensor=out.sensor[sl],
                layout=scenario.layout, dt=c.dt,
            )  # fmt: skip
            terms = scenario.cost_terms(specs[g.key], traj, env)
            assert terms, f"{case_name}/{g.key}: no terms"
            total = sum(np.asarray(v, dtype=np.float64) for v in terms.values())
            ok = np.isfinite(weighed[sl])
            assert ok.mean() > 0.5, f"{case_name}/{g.key}: most samples diverged"
            np.testing.assert_allclose(
                np.asarray(total)[ok], weighed[sl][ok], rtol=1e-9, atol=1e-9,
                err_msg=f"{case_name}/{g.key}: terms {sorted(terms)}",
            )  # fmt: skip


@pytest.mark.parametrize("name", NAMES)
def test_the_scene_view_and_the_world_export_run(name: str) -> None:
    scenario = _scenario(name)
    view = scene_view_of(scenario)
    assert view is not None
    request = ResetRequest(scenario=scenario.name, case=scenario.default_case)
    try:
        exported = export_world_of(scenario, request)
    except FieldError as exc:
        assert exc.field == "scenario", exc
        return
    nq, nv = scenario.state_size
    assert exported.qpos.shape == (nq,) and exported.qvel.shape == (nv,)
    assert "<mujoco" in exported.mjcf
