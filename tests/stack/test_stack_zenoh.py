"""The whole stack as processes over Zenoh: `m3p2i up`, zenoh-cli interop, bad payloads,
and the robot bridge in its own network namespace."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.schemas import keys
from m3p2i_aip.schemas.codec import decode, encode
from m3p2i_aip.schemas.messages import Command, Health, PlannerState, RolloutRequest, State
from m3p2i_aip.services.runtime import BusSettings, open_bus

from tests.netns import free_tcp_port, netns_unavailable, veth_namespace

M3P2I = [sys.executable, "-m", "m3p2i_aip.cli.main"]
ZENOH_CLI = shutil.which("zenoh") or str(Path(sys.executable).with_name("zenoh"))


def _up(endpoint: str, tmp: Path, *extra: str) -> subprocess.Popen[str]:
    cmd = [*M3P2I, "up", "push-pull", "--case", "middle-corner", "--seed", "0", "--until-done",
           "--quiet", "--listen", endpoint, "--json", str(tmp / "up.json"), *extra]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen[str], timeout: float) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
        pytest.fail(f"m3p2i up did not finish in {timeout} s:\n{out[-4000:]}")
    return out


def _wait_alive(bus, n: int, timeout: float = 90.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        tokens = bus.liveliness(keys.liveliness_all(), timeout=1.0)
        if len(tokens) >= n:
            return tokens
        time.sleep(0.3)
    pytest.fail(f"only {tokens} alive after {timeout} s")


def _garbage(rk: keys.RobotKeys) -> list[tuple[str, bytes]]:
    state = State(
        robot="robot0", scenario="push-pull", episode=1, qpos=np.zeros(9), qvel=np.zeros(8)
    )
    wrong_version = encode(state).replace(b"\xaeschema_version\x01", b"\xaeschema_version\x63")
    nan_cmd = encode(Command(robot="robot0", episode=1, ctrl=np.zeros(3), for_sim_time=0.0))
    nan_cmd = nan_cmd.replace(np.zeros(3).tobytes(), np.full(3, np.nan).tobytes())
    huge = encode(
        State(robot="robot0", scenario="push-pull", episode=1, qpos=np.zeros(9), qvel=np.zeros(8))
    )
    huge = huge.replace(np.zeros(9).tobytes(), np.zeros(9).tobytes() + b"\0" * 8 * 5_000_000)
    rng = np.random.default_rng(0)
    payloads = [
        rng.bytes(64),
        b"\xc1",
        encode(Health(service="x", id="0", status="ok")),
        wrong_version,
        nan_cmd,
        huge,
    ]
    topics = [rk.state, rk.cmd, rk.observation, rk.plan, rk.disturbance]
    return [(t, p) for t in topics for p in payloads]


def test_stack_up_interop_and_bad_payloads(tmp_path):
    """`m3p2i up --until-done` succeeds while garbage hits every key; zenoh-cli reads the stack."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = _up(endpoint, tmp_path)
    try:
        settings = BusSettings(mode="client", connect=[endpoint], service_id="test")
        deadline = time.monotonic() + 30
        while True:  # the router lives in the `up` process: retry until it listens
            try:
                bus = open_bus(settings)
                break
            except Exception:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.3)
        with bus:
            tokens = _wait_alive(bus, 5)
            rk = keys.RobotKeys("robot0")
            health: dict[str, Health] = {}
            bus.subscribe(rk.health_all, Health, lambda h: health.__setitem__(h.service, h))
            for key, payload in _garbage(rk):
                bus.put_bytes(key, payload)
            for key in (
                rk.bridge_reset,
                rk.planner_state,
                rk.controller_state,
                rk.disturbance_inject,
            ):
                replies = bus.get_async(key, RolloutRequest.model_construct(), Health, timeout=2.0)
                del replies
            # an independent client: zenoh-cli lists the tokens and fetches the planner state
            env = dict(os.environ)
            live = subprocess.run(
                [ZENOH_CLI, "--mode", "client", "--connect", endpoint, "liveliness", "get", "-k", "@m3p2i/**"],
                capture_output=True, text=True, timeout=60, env=env,
            )  # fmt: skip
            listed = {
                json.loads(line)["key"] for line in live.stdout.splitlines() if line.startswith("{")
            }
            assert {
                "@m3p2i/robot0/bridge/0",
                "@m3p2i/robot0/aip/0",
                "@m3p2i/robot0/m3p2i/0",
            } <= listed, live
            got = subprocess.run(
                [ZENOH_CLI, "--mode", "client", "--connect", endpoint, "get", "-s", rk.planner_state,
                 "--decoder", "base64"],
                capture_output=True, text=True, timeout=60, env=env,
            )  # fmt: skip
            lines = [ln for ln in got.stdout.split() if ln.strip()]
            assert lines, got
            planner = decode(base64.b64decode(lines[0]), PlannerState)
            assert planner.robot == "robot0" and "goal" in planner.beliefs
            out = _finish(proc, 400)
            time.sleep(0.1)
        assert set(tokens) >= {"@m3p2i/robot0/bridge/0", "@m3p2i/robot0/observer/0"}
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=20)
    assert proc.returncode == 0, out[-4000:]
    doc = json.loads((tmp_path / "up.json").read_text())
    assert doc["success"] and doc["config"]["transport"] == "zenoh"
    assert [a["action"] for a in doc["plans"][0]["alternatives"]] == ["push", "pull"]
    rejected = {name: sum(h.rejected.values()) for name, h in health.items()}
    assert rejected.get("bridge", 0) > 0 and rejected.get("m3p2i", 0) > 0, rejected
    assert "result: SUCCESS" in out


@pytest.mark.netns
@pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable()))
def test_bridge_in_its_own_network_namespace(tmp_path):
    """The robot bridge runs in another network namespace and reaches the router over veth."""
    with veth_namespace() as link:
        port = free_tcp_port()
        endpoint = f"tcp/{link.host_ip}:{port}"
        # the test's own veth link: a listen beyond loopback, so --insecure
        proc = _up(endpoint, tmp_path, "--skip", "bridge", "--insecure")
        time.sleep(1.0)
        bridge_cmd = link.exec_argv(
            [*M3P2I, "serve", "bridge", "--mode", "client", "--connect", endpoint, "--scenario",
             "push-pull", "--clock", "lockstep", "--lockstep-wait", "0.5", "--log-level", "WARNING"]
        )  # fmt: skip
        bridge = subprocess.Popen(
            bridge_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        try:
            out = _finish(proc, 400)
        finally:
            bridge.terminate()
            try:
                bout, _ = bridge.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                bridge.kill()
                bout, _ = bridge.communicate()
    assert proc.returncode == 0, out[-3000:] + "\nbridge:\n" + bout[-3000:]
    doc = json.loads((tmp_path / "up.json").read_text())
    assert doc["success"]
