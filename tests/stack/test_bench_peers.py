"""The peers of ``bench speed`` (bench/peers.py) and ``bench peers-quality``.

The python-loop peer and the JSON shape run in the default test run on tiny
cases; the pytorch-mppi tests need the ``bench`` extra and skip without it.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from m3p2i_aip.bench import peers as peers_mod
from m3p2i_aip.bench.peers import PythonLoopEvaluator
from m3p2i_aip.bench.speed import run_speed
from m3p2i_aip.cli.main import main
from m3p2i_aip.core.m3p2i.controller import M3P2I
from m3p2i_aip.core.m3p2i.evaluate import LocalEvaluator
from m3p2i_aip.core.m3p2i.rollout import RolloutBackend
from m3p2i_aip.core.scenario import FixedPlan, state_message
from m3p2i_aip.scenarios.addons import speed_cases_of

from tests.scenarios.toy.scenario import ToyScenario
from tests.support import scenario_bundle


class _Toy(ToyScenario):
    """The toy with a fixed plan (``bench peers-quality`` needs one)."""

    fixed_plans = {"reach": FixedPlan((("reach", {}),))}


def _case(scenario, name: str | None = None):
    cases = speed_cases_of(scenario)
    case = cases[name or next(iter(cases))]
    state = state_message(case.world.read(), scenario.name)
    bound = scenario.skills(scenario.sampled(case.specs))
    state0 = scenario.rollout_state(state.qpos, state.qvel, state.sim_time)
    return bound, state0, scenario.env(state.extras, state.sim_time)


def test_the_python_loop_rolls_out_what_mujoco_rollout_does():
    """In contact too (the robot pressing the box on a wall): each sample starts from a
    reset MjData, so the loop's costs are our backend's, bit for bit."""
    scenario = scenario_bundle("push-pull")
    bound, state0, env = _case(scenario, "contact")
    cc = scenario.cfg.controller
    controls, groups = M3P2I(cc, seed=3).sample(bound.alternatives)
    loop = PythonLoopEvaluator(
        scenario.rollout_model, scenario.layout, state0, env, bound.costs, cc.dt
    )(controls, groups)
    with RolloutBackend(scenario.rollout_model, cc.horizon, cc.dt, len(controls), 2) as be:
        ours = LocalEvaluator(be, scenario.layout, state0, env, bound.costs)(controls, groups)
    assert np.isfinite(ours.costs).all()
    np.testing.assert_array_equal(loop.costs, ours.costs)


def test_speed_reports_the_python_loop_peer_beside_ours():
    doc = run_speed(ToyScenario(), iterations=4, peers=("python-loop",), loop_iterations=2)
    row = doc["start"]  # the toy's one speed case
    loop = row["peers"]["python-loop"]
    assert set(loop) == {"iteration_ms", "speedup", "iterations", "cpu_ms", "cpu_ratio"}
    assert loop["iterations"] == 2 and loop["iteration_ms"] > 0
    assert loop["speedup"] == pytest.approx(loop["iteration_ms"] / row["iteration_ms_median"], 0.01)
    assert set(row["peers"]) == {"python-loop"}
    assert len(doc["load_average"]) == 2 and doc["cores"] >= 1


def test_a_missing_bench_extra_is_reported_not_raised(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pytorch_mppi", None)  # its import fails, as without it
    hint = "pytorch_mppi is not installed: " + peers_mod.BENCH_EXTRA
    assert peers_mod.torch_missing() == hint
    doc = run_speed(ToyScenario(), iterations=2, peers=("pytorch-mppi", "python-loop"),
                    loop_iterations=1)  # fmt: skip
    row = doc["start"]
    assert row["peers"]["pytorch-mppi"] == {"skipped": hint}
    assert row["peers"]["python-loop"]["iteration_ms"] > 0
    assert main(["bench", "peers-quality", "--trials", "1"]) == 2
    assert "m3p2i-aip[bench]' (torch and pytorch-mppi)" in capsys.readouterr().err


def test_bad_peer_options_name_the_field(capsys):
    for argv, field in (
        (["bench", "speed", "--peers", "cvxpy"], "peers"),
        (["bench", "speed", "--loop-iterations", "0"], "loop-iterations"),
        (["bench", "speed", "--lambda", "0"], "lambda"),
        (["bench", "peers-quality", "--skill", "fly"], "skill"),
        (["bench", "peers-quality", "--case", "mars"], "case"),
    ):
        assert main(argv) == 2, argv
        assert f"error: {field}:" in capsys.readouterr().err


def _speed_cost(traj, env):
    """A cost with a finite difference over the horizon, as pick-place's hand speed:
    (K, T), step 0 repeating step 1's."""
    v = np.linalg.norm(np.diff(traj.qpos, axis=1), axis=-1) / traj.dt
    return np.concatenate([v[:, :1], v], axis=1) + np.linalg.norm(traj.qpos, axis=-1)


@pytest.mark.parametrize("which", ["skill", "speed"])
def test_the_pytorch_mppi_peer_evaluates_our_discounted_cost(which):
    """Its one-step-a-call rollouts and the cost adapter give our discounted totals, for a
    cost that differences over the horizon too (the toy has no contacts, so the solver's
    warm start plays no part)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("pytorch_mppi")
    scenario = ToyScenario()
    bound, state0, env = _case(scenario)
    cc = scenario.cfg.controller
    alt = bound.alternatives[0]
    costs = bound.costs if which == "skill" else {alt.key: _speed_cost}
    controls, groups = M3P2I(cc, seed=1).sample(bound.alternatives)
    with RolloutBackend(scenario.rollout_model, cc.horizon, cc.dt, len(controls), 2) as be:
        ours = LocalEvaluator(be, scenario.layout, state0, env, costs)(controls, groups)
    discount = cc.gamma ** np.arange(cc.horizon)
    with peers_mod.TorchMppi(scenario.rollout_model, scenario.layout, cc, alt,
                             costs[alt.key], len(controls), 2) as peer:  # fmt: skip
        peer.env = env
        peer.mppi.state = torch.from_numpy(state0)
        total, _, _ = peer.mppi._compute_rollout_costs(torch.from_numpy(controls))
        np.testing.assert_allclose(total.numpy(), ours.costs @ discount, rtol=1e-9)
        u = peer.command(state0, env)
    assert u.shape == (cc.nu,) and np.all(np.abs(u) <= 1.0 + 1e-12)


def test_speed_reports_the_pytorch_mppi_peer():
    pytest.importorskip("torch")
    pytest.importorskip("pytorch_mppi")
    doc = run_speed(ToyScenario(), iterations=3, peers=("pytorch-mppi",))
    row = doc["start"]
    peer = row["peers"]["pytorch-mppi"]
    assert peer["iterations"] == 3 and peer["iteration_ms"] > 0 and peer["speedup"] > 0


def test_peers_quality_runs_each_method_through_the_episode_loop(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("pytorch_mppi")
    from m3p2i_aip.bench.peers_quality import run_peers_quality

    # lambda at the toy's cost scale (a step costs 0.1 to 2.5): with 1 it stalls at the obstacle
    doc = run_peers_quality(
        _Toy(), 1, case="open", skill="reach", first_seed=1, nthread=2, torch_lambda=0.1
    )
    rows = {r["method"]: r for r in doc["rows"]}
    assert set(rows) == {"ours", "ours-reach", "pytorch-mppi-reach"}
    assert rows["pytorch-mppi-reach"]["samples_per_iteration"] == rows["ours"][
        "samples_per_iteration"
    ] == 64  # fmt: skip
    assert rows["ours"]["success_rate"] == 1.0
    assert rows["pytorch-mppi-reach"]["success_rate"] == 1.0  # the toy's open field
    json.dumps(doc)
