"""The controller's run-time config (``controller/config``: get, set, refused with the field
named, applied at the next iteration, recorded in ``controller/state``), the best
trajectory and cost terms of each alternative (``InfoRequest.detail``), and JSON replies."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from m3p2i_aip.cli.errors import UsageError
from m3p2i_aip.cli.introspect import parse_assignment
from m3p2i_aip.core.m3p2i.rollout import RolloutBackend
from m3p2i_aip.core.scenario import FieldError
from m3p2i_aip.core.types import CostSpec, EnvState, SensorLayout, Trajectory
from m3p2i_aip.schemas import ConfigReply, ConfigRequest, ControllerState, InfoRequest
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions
from m3p2i_aip.services.m3p2i.tuning import Limits, check_change, nested
from m3p2i_aip.services.runtime import MemoryNetwork

from tests.services.test_controller_node_bus import KEYS, Commands, plan, state
from tests.support import scenario_bundle, watchdog

_watchdog = watchdog(40.0)


def _set(client, **values) -> ConfigReply:  # type: ignore[no-untyped-def]
    request = ConfigRequest(values={k.replace("__", "."): v for k, v in values.items()})
    return client.get_one(KEYS.controller_config, request, ConfigReply, timeout=5.0)


def test_set_get_applied_at_the_next_iteration_and_refused_naming_the_field() -> None:
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ) as node:
        client.publish(KEYS.plan, plan())
        client.publish(KEYS.state, state(0.1))
        assert cmds.wait_for(0.1) is not None
        got = client.get_one(KEYS.controller_config, ConfigRequest(), ConfigReply)
        assert got.ok and got.version == 0 and got.config["weights"]["box_goal"] == 30.0
        assert got.config["controller"]["samples_per_alternative"] == 200

        reply = _set(
            client,
            weights__box_goal=20,
            controller__sampler__sigma=[2.0, 2.0, 0.0001],
            controller__samples_per_alternative=150,
        )
        assert reply.ok and reply.version == 1, reply
        assert reply.config["weights"]["box_goal"] == 20.0
        # accepted, not applied yet: the controller runs the old config until its next iteration
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert cs.config_version == 0 and node.logic.scenario.cfg.weights.box_goal == 30.0
        client.publish(KEYS.state, state(0.14))
        assert cmds.wait_for(0.14) is not None
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert cs.config_version == 1
        assert cs.config_changes == {
            "weights.box_goal": 20,
            "controller.sampler.sigma": [2.0, 2.0, 0.0001],
            "controller.samples_per_alternative": 150,
        }
        assert cs.timings_ms["pool.local.samples"] == 300  # two alternatives of 150
        assert node.logic.ccfg.sampler.sigma == [2.0, 2.0, 0.0001]
        assert node.logic.spec["config"]["weights"]["box_goal"] == 20.0  # what workers rebuild from

        for values, field in (
            ({"weights.box_gol": 1.0}, "weights.box_gol"),
            ({"weights.box_goal": -1.0}, "weights.box_goal"),
            ({"controller.sampler.sigma": [0.0, 1.0, 1.0]}, "controller.sampler.sigma"),
            ({"controller.samples_per_alternative": 5000}, "controller.samples_per_alternative"),
            ({"controller.horizon": 500}, "controller.horizon"),
            ({"controller.u_min": [-3.0, -3.0]}, "controller.u_min"),
            ({"observer.delta": 0.2}, "observer.delta"),
        ):
            bad = client.get_one(
                KEYS.controller_config, ConfigRequest(values=values), ConfigReply, timeout=5.0
            )
            assert not bad.ok and bad.field == field, (values, bad)
            assert bad.error.startswith(field) and bad.version == 1
        # refused changes changed nothing, and the controller keeps running
        client.publish(KEYS.state, state(0.18))
        cmd = cmds.wait_for(0.18)
        assert cmd is not None and np.isfinite(cmd.ctrl).all()
        cs = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert cs.config_version == 1 and node.logic.scenario.cfg.weights.box_goal == 20.0
        assert node.logic.refused_plans == 0 and node.logic.skipped == 0


def test_best_trajectories_and_cost_terms_and_json_replies() -> None:
    net = MemoryNetwork()
    client = net.bus("client")
    cmds = Commands(client)
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
    with ControllerNode(
        net.bus("ctl"), scenario_bundle("push-pull"), robot="r1", options=opts, health_period=0
    ):
        client.publish(KEYS.plan, plan())
        for i, t in enumerate((0.1, 0.14, 0.18)):
            client.publish(KEYS.state, state(t))
            assert cmds.wait_for(t) is not None, i
        plain = client.get_one(KEYS.controller_state, InfoRequest(), ControllerState)
        assert plain.best == []
        cs = client.get_one(KEYS.controller_state, InfoRequest(detail=True), ControllerState)
        assert [b.key for b in cs.best] == [f"{a.action}(goal=[1.0, 1.0],obj=box)" for a in
                                            cs.alternatives]  # fmt: skip
        for b, best_cost in zip(cs.best, cs.best_costs, strict=True):
            assert b.controls.shape == (15, 3) and b.qpos.shape == (15, 5)
            assert b.cost == pytest.approx(best_cost, rel=1e-9)
            # the terms of the extra rollout add up to the cost the weights saw
            assert sum(b.cost_terms.values()) == pytest.approx(b.cost, rel=1e-6)
            assert {"robot_box", "box_goal", "dyn_obs"} <= set(b.cost_terms)
        assert "align_push" in cs.best[0].cost_terms and "suction" in cs.best[1].cost_terms

        # the same reply as JSON, through the bus and as raw bytes with their encoding
        js = client.get_one(
            KEYS.controller_state, InfoRequest(), ControllerState, parameters="format=json"
        )
        assert [a.action for a in js.alternatives] == ["push", "pull"]
        replies: list = []
        done = threading.Event()
        client._get(KEYS.controller_state, b"", 2.0, replies.append, done.set,
                    parameters="format=json;detail=true")  # fmt: skip
        assert done.wait(5.0) and replies and replies[0].encoding == "application/json"
        doc = json.loads(replies[0].payload)
        assert doc["robot"] == "r1" and len(doc["best"]) == 2
        assert isinstance(doc["weight_shares"], list) and len(doc["best"][0]["controls"]) == 15
        # a query in msgpack is answered in msgpack, and says so
        replies.clear()
        done.clear()
        client._get(KEYS.controller_state, b"", 2.0, replies.append, done.set)
        assert done.wait(5.0) and replies[0].encoding == "application/msgpack"
        # a bad selector parameter is refused with its name
        replies.clear()
        done.clear()
        client._get(KEYS.controller_state, b"", 2.0, replies.append, done.set,
                    parameters="format=json;detial=true")  # fmt: skip
        assert done.wait(5.0) and replies[0].payload is None
        assert "detial" in (replies[0].error or "")


def test_cost_terms_add_up_for_every_scenario(push_pull, pick_place) -> None:  # type: ignore[no-untyped-def]
    """Scenario.cost_terms: push-pull's and pick-place's terms sum to their cost."""
    rng = np.random.default_rng(0)
    K, T = 8, 6
    traj = Trajectory(
        qpos=rng.normal(size=(K, T, 5)) * 0.4, qvel=rng.normal(size=(K, T, 5)),
        ctrl=np.concatenate([rng.normal(size=(K, T, 2)), rng.uniform(size=(K, T, 1))], -1),
        sensor=np.zeros((K, T, 0)), layout=SensorLayout({}), dt=0.05,
    )  # fmt: skip
    env = EnvState(0.0, {"dyn_pos": np.array([0.3, 0.2, 0.05]), "dyn_vel": np.array([0.2, 0, 0])})
    for action in ("push", "pull"):
        spec = CostSpec(action, {"obj": "box", "goal": [-3.75, -3.75]})
        cost = push_pull.skills([spec]).costs[spec.key](traj, env)
        terms = push_pull.cost_terms(spec, traj, env)
        np.testing.assert_allclose(sum(terms.values()), cost, rtol=1e-12, atol=1e-12)
    case = next(iter(pick_place.speed_cases().values()))
    qpos, qvel, extras, t = case.world.read()
    spec = case.specs[0]
    c = pick_place.cfg.controller
    with RolloutBackend(pick_place.rollout_model, c.horizon, c.dt, 4, nthread=1) as backend:
        controls = rng.normal(size=(4, c.horizon, c.nu)) * 0.3
        out = backend.run(pick_place.rollout_state(qpos, qvel, t), controls)
    traj = Trajectory(out.qpos, out.qvel, controls, out.sensor, pick_place.layout, c.dt)
    env = pick_place.env(extras, t)
    cost = pick_place.skills([spec]).costs[spec.key](traj, env)
    terms = pick_place.cost_terms(spec, traj, env)
    assert spec.action in terms and "collision" in terms
    np.testing.assert_allclose(sum(terms.values()), cost, rtol=1e-12, atol=1e-9)


def test_change_checks_and_assignments(push_pull) -> None:  # type: ignore[no-untyped-def]
    assert nested({"a.b": 1, "a.c": 2, "d": 3}) == {"a": {"b": 1, "c": 2}, "d": 3}
    with pytest.raises(FieldError, match="a.b"):
        nested({"a": 1, "a.b": 2})
    limits = Limits(max_plan_samples=800, max_steps=60)
    assert check_change(push_pull, {}, [], limits) is push_pull
    new = check_change(push_pull, {"controller.gamma": 0.9}, [], limits)
    assert new.cfg.controller.gamma == 0.9 and push_pull.cfg.controller.gamma == 0.95
    with pytest.raises(FieldError) as err:
        check_change(push_pull, {"controller.dt": 0.07}, [], limits)
    assert err.value.field == "controller.dt"
    assert parse_assignment("weights.box_goal=20") == ("weights.box_goal", 20)
    assert parse_assignment("controller.sampler.sigma=2,2,0.0001") == (
        "controller.sampler.sigma",
        [2.0, 2.0, 0.0001],
    )
    assert parse_assignment("a=[1, 2]") == ("a", [1, 2])
    assert parse_assignment("a=text") == ("a", "text")
    with pytest.raises(UsageError):
        parse_assignment("novalue")
