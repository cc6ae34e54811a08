"""bridge + observer + aip over a real Zenoh router on an explicit loopback port, and the
node factories' option checks."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.schemas import Plan, ResetReply, ResetRequest, RobotKeys
from m3p2i_aip.services.nodes import (
    NODE_ARGUMENTS,
    NODE_FACTORIES,
    NodeOptionError,
    add_node_arguments,
    validate_node_args,
)
from m3p2i_aip.services.runtime import (
    MemoryBus,
    Router,
    Service,
    add_bus_arguments,
    open_bus,
    settings_from_args,
)

from tests.support import watchdog

KEYS = RobotKeys("r1")


_watchdog = watchdog(40.0)


def wait_for(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def parse(name: str, argv: list[str]) -> argparse.Namespace:
    parser = add_bus_arguments(argparse.ArgumentParser())
    add_node_arguments(name, parser)
    return parser.parse_args(argv)


def test_bridge_observer_aip_over_a_zenoh_router() -> None:
    endpoint = free_loopback_endpoint()
    bus_argv = ["--mode", "client", "--connect", endpoint, "--robot", "r1"]
    argv = {
        "bridge": ["--clock", "lockstep", "--lockstep-wait", "0.3"],
        "observer": ["--delta", "0.15"],
        "aip": ["--planner-period", "1.0"],
    }
    with Router.on(endpoint):
        nodes: list[Service] = []
        test = open_bus(settings_from_args(parse("observer", [*bus_argv, "--id", "test"])))
        try:
            for name, extra in argv.items():
                ns = parse(name, [*bus_argv, "--id", name, *extra])
                settings = settings_from_args(ns)
                assert settings.multicast_scouting is False
                node = NODE_FACTORIES[name](open_bus(settings), settings, ns)
                node.health_period = 0
                node.start()
                nodes.append(node)
            plans: list[Plan] = []
            test.subscribe(KEYS.plan, Plan, plans.append)
            request = ResetRequest(scenario="push-pull", case="corner-corner", seed=2)
            replies: list[ResetReply] = []
            assert wait_for(
                lambda: bool(
                    replies or replies.extend(test.get(KEYS.bridge_reset, request, ResetReply))
                )
            )
            assert replies[0].ok and replies[0].episode == 1
            assert wait_for(lambda: bool(plans))
            assert plans[0].status == "action" and plans[0].episode == 1
            assert [a.action for a in plans[0].alternatives] == ["push", "pull"]
            goal = plans[0].alternatives[0].params["goal"]
            assert isinstance(goal, list) and len(goal) == 2
        finally:
            for node in nodes:
                node.shutdown()
            test.close()


@pytest.mark.parametrize(
    ("name", "argv", "option"),
    [
        ("bridge", ["--command-timeout", "0"], "--command-timeout"),
        ("bridge", ["--state-rate", "-5"], "--state-rate"),
        ("bridge", ["--control-period", "nan"], "--control-period"),
        ("bridge", ["--autostart", "middle-corner,x"], "--autostart"),
        ("bridge", ["--autostart", "nowhere,1"], "--autostart"),
        ("bridge", ["--scenario", "mars"], "--scenario"),
        ("observer", ["--delta", "0"], "--delta"),
        ("observer", ["--ori-threshold", "5"], "--ori-threshold"),
        ("aip", ["--planner-period", "-1"], "--planner-period"),
        ("aip", ["--scenario", "mars"], "--scenario"),
        ("disturbance", ["--script", "/nonexistent/script.json"], "--script"),
    ],
)
def test_bad_options_name_the_option(name: str, argv: list[str], option: str) -> None:
    ns = parse(name, ["--transport", "memory", *argv])
    settings = settings_from_args(ns)
    with pytest.raises(NodeOptionError, match=f"^{option}"):
        validate_node_args(name, ns)
    bus = MemoryBus()
    try:
        with pytest.raises(NodeOptionError, match=f"^{option}"):
            NODE_FACTORIES[name](bus, settings, ns)
    finally:
        bus.close()


def test_factories_build_every_node(tmp_path: Path) -> None:
    script = tmp_path / "s.json"
    script.write_text(
        '{"disturbances": [{"at_time": 1, "kind": "stop_obstacle", "target": "dyn_obstacle"}]}'
    )
    extra = {"bridge": ["--autostart", "middle-corner,3"], "disturbance": ["--script", str(script)]}
    assert (
        set(NODE_FACTORIES) == set(NODE_ARGUMENTS) == {"bridge", "observer", "aip", "disturbance"}
    )
    for name in NODE_FACTORIES:
        ns = parse(name, ["--transport", "memory", "--robot", "r2", *extra.get(name, [])])
        settings = settings_from_args(ns)
        node = NODE_FACTORIES[name](open_bus(settings), settings, ns)
        assert node.name == name and node.keys.robot == "r2" and node.owns_bus
        node.health_period = 0
        node.start()
        node.shutdown()
        assert node.bus.closed
    bad = tmp_path / "bad.json"
    bad.write_text('{"disturbances": [{"kind": "steal", "target": "box"}]}')
    with pytest.raises(NodeOptionError, match="exactly one trigger"):
        validate_node_args("disturbance", parse("disturbance", ["--script", str(bad)]))
