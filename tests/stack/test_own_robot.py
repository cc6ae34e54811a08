"""Your own robot on the stack: ``m3p2i export world``, a bridge written without the
package (examples/minimal_bridge.py: its imports, an episode, its messages against the
committed JSON Schemas) and a hardware bridge of an emulated robot in its own network
namespace (examples/emulated_robot: ``m3p2i serve bridge --hardware``)."""

from __future__ import annotations

import ast
import base64
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import jsonschema
import msgpack
import numpy as np
import pytest
import zenoh
from m3p2i_aip.cli.main import main
from m3p2i_aip.schemas.codec import decode, encode
from m3p2i_aip.schemas.export import JSON_DIR
from m3p2i_aip.schemas.messages import Ack, Estop, ResetRequest, State
from m3p2i_aip.services.runtime.config import is_loopback

from tests.netns import free_tcp_port, netns_unavailable, veth_namespace
from tests.support import scenario_bundle

ROOT = Path(__file__).resolve().parents[2]
MINIMAL = ROOT / "examples" / "minimal_bridge.py"
EMULATED = ROOT / "examples" / "emulated_robot"
M3P2I = [sys.executable, "-m", "m3p2i_aip.cli.main"]
CASE, SEED = "middle-corner", 0

#: Runs a script with every import of m3p2i_aip refused (argv: the script, its arguments).
NO_PACKAGE = """
import runpy, sys
class NoPackage:
    def find_spec(self, name, path=None, target=None):
        if name == "m3p2i_aip" or name.startswith("m3p2i_aip."):
            raise ImportError("the bridge imported " + name)
sys.meta_path.insert(0, NoPackage())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def schema(name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(
        json.loads((JSON_DIR / f"{name}.schema.json").read_text())
    )


def as_json(value: Any) -> Any:
    """A msgpack-decoded message as the JSON the schemas describe (bin data as base64)."""
    if isinstance(value, dict):
        return {k: as_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [as_json(v) for v in value]
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    return value


def export_world(path: Path) -> Path:
    assert main(["export", "world", "push-pull", "--case", CASE, "--seed", str(SEED), "-o",
                 str(path)]) == 0  # fmt: skip
    return path


def test_the_minimal_bridge_imports_only_zenoh_msgpack_mujoco_and_the_stdlib() -> None:
    tree = ast.parse(MINIMAL.read_text())
    names = {
        a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
    }
    names |= {n.module.split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and n.module and not n.level}  # fmt: skip
    assert not any(isinstance(n, ast.ImportFrom) and n.level for n in ast.walk(tree))
    outside = names - set(sys.stdlib_module_names) - {"__future__"}
    assert outside == {"zenoh", "msgpack", "mujoco"}, outside
    run = subprocess.run([sys.executable, "-c", NO_PACKAGE, str(MINIMAL), "--help"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 0 and "--world" in run.stdout, run.stderr


def test_export_world_writes_the_world_model_with_the_start(tmp_path: Path, capsys) -> None:
    path = export_world(tmp_path / "world.xml")
    info = json.loads(capsys.readouterr().out)
    assert (info["nq"], info["nv"], info["nu"]) == (9, 8, 3)
    sys.path.insert(0, str(MINIMAL.parent))
    try:
        import minimal_bridge
    finally:
        sys.path.remove(str(MINIMAL.parent))
    world = minimal_bridge.World(str(path))
    scenario = scenario_bundle("push-pull")
    request = ResetRequest(scenario="push-pull", case=CASE, seed=SEED)
    qpos, qvel, extras, _ = scenario.new_world(request).read()
    np.testing.assert_allclose(world.data.qpos, qpos)
    np.testing.assert_allclose(world.data.qvel, qvel)
    assert (world.scenario, world.case, world.seed) == ("push-pull", CASE, SEED)
    made = {k: minimal_bridge.vector(v) for k, v in world.extras().items()}
    for name in ("goal", "box_pose", "robot_pos", "dyn_pos"):
        np.testing.assert_allclose(made[name], extras[name], err_msg=name)
    assert made["dyn_vel"] == [0.0, 0.0], "the obstacle is parked, still"
    # stepped with the held command, the file's world is the scenario's (obstacle still)
    still = scenario.new_world(request.model_copy(update={"options": {"no_obstacle": True}}))
    still.step(np.zeros(3), 0.2)
    world.step(world.hold, 0.2)
    np.testing.assert_allclose(world.data.qpos, still.read()[0], atol=1e-9)
    assert main(["export", "world", "pick-place", "-o", str(tmp_path / "x.xml")]) == 2


class Tap:
    """A plain Zenoh client on the stack's router: the raw payloads on some keys."""

    def __init__(self, endpoint: str, keys: list[str]) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.lock = threading.Lock()
        self.got: dict[str, list[bytes]] = {k: [] for k in keys}
        self.subs = [self.session.declare_subscriber(k, self._on(k)) for k in keys]

    def _on(self, key: str) -> Any:
        def put(sample: zenoh.Sample) -> None:
            with self.lock:
                self.got[key].append(sample.payload.to_bytes())

        return put

    def count(self, key: str) -> int:
        with self.lock:
            return len(self.got[key])

    def query(self, key: str, payload: bytes) -> list[bytes]:
        return [r.ok.payload.to_bytes() for r in self.session.get(key, payload=payload, timeout=5.0)
                if r.ok is not None]  # fmt: skip

    def close(self) -> None:
        self.session.close()


@contextmanager
def open_tap(endpoint: str, keys: list[str], deadline_s: float = 60.0) -> Iterator[Tap]:
    deadline = time.monotonic() + deadline_s
    while True:  # the router lives in the `up` process: retry until it listens
        try:
            tap = Tap(endpoint, keys)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    try:
        yield tap
    finally:
        tap.close()


def up(endpoint: str, tmp: Path) -> subprocess.Popen[str]:
    cmd = [*M3P2I, "up", "push-pull", "--case", CASE, "--seed", str(SEED), "--skip", "bridge",
           "--clock", "realtime", "--until-done", "--quiet", "--listen", endpoint,
           *([] if is_loopback(endpoint) else ["--insecure"]),  # a veth link of the test's
           "--json", str(tmp / "up.json")]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(*procs: subprocess.Popen[str], timeout: float = 400.0) -> list[str]:
    """Wait for the first (``up``), then stop the others; every one's output."""
    outs = []
    for i, proc in enumerate(procs):
        if i > 0 and proc.poll() is None:
            proc.terminate()
        try:
            out, _ = proc.communicate(timeout=timeout if i == 0 else 20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        outs.append(out or "")
    return outs


def _minimal_bridge_episode(
    tmp_path: Path,
) -> tuple[subprocess.Popen[str], list[str], list[bytes], dict[str, bytes]]:
    """`up --skip bridge --clock realtime` with examples/minimal_bridge.py joining it:
    the stack's process, both outputs, the States and the two replies seen on the bus."""
    tmp_path.mkdir()
    world = export_world(tmp_path / "world.xml")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    stack = up(endpoint, tmp_path)
    bridge = subprocess.Popen(
        [sys.executable, "-c", NO_PACKAGE, str(MINIMAL), "--connect", endpoint, "--world",
         str(world), "--log-level", "WARNING"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    replies: dict[str, bytes] = {}
    try:
        with open_tap(endpoint, ["m3p2i/robot0/state", "m3p2i/robot0/cmd"]) as tap:
            deadline = time.monotonic() + 120
            while tap.count("m3p2i/robot0/state") < 50 and time.monotonic() < deadline:
                time.sleep(0.1)
            wrong = ResetRequest(scenario="push-pull", case="corner-corner", seed=SEED)
            replies["ResetReply"] = tap.query("m3p2i/robot0/bridge/reset", encode(wrong))[0]
            other = Estop(robot="robot9", reason="not this robot")
            replies["Ack"] = tap.query("m3p2i/robot0/bridge/estop", encode(other))[0]
            outs = finish(stack, bridge)
            states = list(tap.got["m3p2i/robot0/state"])
    finally:
        for proc in (stack, bridge):
            if proc.poll() is None:
                proc.kill()
    return stack, outs, states, replies


def test_a_bridge_without_the_package_runs_an_episode(tmp_path: Path) -> None:
    """examples/minimal_bridge.py (m3p2i_aip refused at import) joins `up --skip bridge
    --clock realtime`; the episode succeeds; its State, ResetReply and Ack validate
    against the committed JSON Schemas and decode with the package's codec.

    What this checks is the bridge's interoperation, and a realtime episode of the
    controller ends in its timeout now and then (1 in 375 in two 10-minute soaks): a
    first episode that ran to its end and failed is run once more, in a fresh stack.
    """
    for attempt in range(2):
        run_dir = tmp_path / f"try{attempt}"
        stack, outs, states, replies = _minimal_bridge_episode(run_dir)
        failed_episode = stack.returncode == 1 and "result: FAIL" in outs[0]
        if not (failed_episode and attempt == 0):
            break
        print(f"first episode failed, run again: {outs[0].strip().splitlines()[-1]}")
    assert stack.returncode == 0, outs[0][-3000:] + "\nbridge:\n" + outs[1][-3000:]
    doc = json.loads((run_dir / "up.json").read_text())
    assert doc["success"] and doc["pos_error"] < 0.3, doc
    assert "imported m3p2i_aip" not in outs[1] and "Traceback" not in outs[1], outs[1]
    assert len(states) > 100
    validator = schema("State")
    for payload in (*states[:5], *states[-5:]):
        validator.validate(as_json(msgpack.unpackb(payload, raw=False)))
        assert decode(payload, State).scenario == "push-pull"
    reset = msgpack.unpackb(replies["ResetReply"], raw=False)
    schema("ResetReply").validate(as_json(reset))
    assert reset["ok"] is False and reset["error"].startswith("case:"), reset
    ack = decode(replies["Ack"], Ack)
    schema("Ack").validate(as_json(msgpack.unpackb(replies["Ack"], raw=False)))
    assert not ack.ok and ack.error.startswith("robot:")


@pytest.mark.slow
@pytest.mark.netns
@pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable()))
def test_an_emulated_robot_in_its_own_network_namespace_runs_an_episode(tmp_path: Path) -> None:
    """examples/emulated_robot: the robot (emulator.py: 100 Hz encoders and mocap with lag,
    jitter, noise) and its hardware bridge (`m3p2i serve bridge --hardware`) in another
    network namespace; `up --skip bridge --clock realtime` on the host; the episode
    succeeds. Prints the episode's figures (time, rates, latency)."""
    world = export_world(tmp_path / "world.xml")
    with veth_namespace() as link:
        endpoint = f"tcp/{link.host_ip}:{free_tcp_port()}"
        stack = up(endpoint, tmp_path)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        robot = subprocess.Popen(
            link.exec_argv([sys.executable, str(EMULATED / "emulator.py"), "--world", str(world),
                            "--log-level", "WARNING"]),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        bridge = subprocess.Popen(
            link.exec_argv([*M3P2I, "serve", "bridge", "--hardware",
                            f"{EMULATED / 'bridge.py'}:EmulatedRobot", "--hardware-config",
                            str(EMULATED / "robot.json"), "--mode", "client", "--connect",
                            endpoint, "--log-level", "WARNING"]),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        try:
            with open_tap(endpoint, ["m3p2i/robot0/state"]) as tap:
                outs = finish(stack, bridge, robot)
                states = [decode(p, State) for p in tap.got["m3p2i/robot0/state"]]
        finally:
            for proc in (stack, bridge, robot):
                if proc.poll() is None:
                    proc.kill()
    assert stack.returncode == 0, "\n".join(o[-2500:] for o in outs)
    doc = json.loads((tmp_path / "up.json").read_text())
    assert doc["success"], doc
    episode = [s for s in states if s.episode == max(s.episode for s in states)]
    latency = [s.command_latency for s in episode if s.command_latency is not None]
    span = episode[-1].sim_time - episode[0].sim_time
    figures = {
        "time_s": doc["time"],
        "pos_error_m": doc["pos_error"],
        "controller_hz_median": doc["controller_hz_median"],
        "state_hz": round(len(episode) / span, 1) if span > 0 else 0.0,
        "command_latency_ms_median": round(1000 * statistics.median(latency), 1),
        "command_latency_ms_p90": round(1000 * float(np.percentile(latency, 90)), 1),
        "wall_s": doc["config"]["wall_s"],
    }
    print("emulated robot episode:", json.dumps(figures))
    assert figures["state_hz"] > 50 and latency, figures
