"""Record, replay and look inside a running stack (`m3p2i up` over Zenoh, as processes).

One `up --record F.mcap` run, and while it runs: `m3p2i echo` prints States as JSON
lines, zenoh-cli reads the planner's and the controller's state as JSON, `m3p2i set`
changes a cost weight (and a bad `set` is refused naming the field while the
controller goes on), `m3p2i get` and `m3p2i status` show it. Then the file opens in
the `mcap` reader with a channel and a JSON-Schema schema per key and every State of
the episode, and `m3p2i replay` publishes exactly the recorded messages again.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.schemas.codec import decode
from m3p2i_aip.schemas.messages import ControllerState, PlannerState, State
from m3p2i_aip.services.recording import read_recording
from m3p2i_aip.services.runtime import BusSettings, Router, open_bus
from mcap.reader import make_reader

M3P2I = [sys.executable, "-m", "m3p2i_aip.cli.main"]
ZENOH_CLI = shutil.which("zenoh") or str(Path(sys.executable).with_name("zenoh"))
#: Generous: the machine may be shared with other heavy work.
WAIT = 300.0


class Lines:
    """Collects a process's output lines on a thread; waits for one that matches."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, text: str, timeout: float = WAIT) -> str:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for line in self.lines:
                    if text in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    tail = "\n".join(self.lines[-40:])
                    pytest.fail(f"no line with {text!r} (exit {self.proc.poll()}):\n{tail}")
                self.cond.wait(min(left, 1.0))


def _run(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _done(proc: subprocess.Popen[str], timeout: float = WAIT) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{proc.args} did not finish in {timeout} s:\n{out[-2000:]}\n{err[-2000:]}")
    return proc.returncode, out, err


def test_record_echo_json_set_status_and_replay(tmp_path: Path) -> None:
    ep = free_loopback_endpoint()
    record = tmp_path / "up.mcap"
    up = subprocess.Popen(
        [*M3P2I, "up", "push-pull", "--case", "middle-corner", "--seed", "0", "--listen", ep,
         "--record", str(record), "--json", str(tmp_path / "up.json")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out = Lines(up)
    try:
        out.wait_for("stack up on")
        remote = ["--connect", ep]
        echo = _run([*M3P2I, "echo", "m3p2i/robot0/state", "--count", "3", *remote])
        planner = _run([ZENOH_CLI, "--mode", "client", "--connect", ep, "get", "-s",
                        "m3p2i/robot0/planner/state?format=json", "--decoder", "text"])  # fmt: skip
        controller = _run([ZENOH_CLI, "--mode", "client", "--connect", ep, "get", "-s",
                           "m3p2i/robot0/controller/state?format=json;detail=true",
                           "--decoder", "text"])  # fmt: skip
        good = _run([*M3P2I, "set", "controller", "weights.box_goal=28", *remote])
        bad = _run([*M3P2I, "set", "controller", "weights.box_gol=1", *remote])
        status = _run([*M3P2I, "status", "--json", *remote])

        rc, text, err = _done(echo)
        lines = [json.loads(ln) for ln in text.splitlines() if ln.strip()]
        assert rc == 0 and len(lines) == 3, (text, err)
        for doc in lines:
            State.model_validate(doc)  # the JSON form validates as the message
            assert doc["robot"] == "robot0" and len(doc["qpos"]) == 9

        rc, text, err = _done(planner)
        assert rc == 0, err
        doc = json.loads(text.splitlines()[0])
        ps = PlannerState.model_validate(doc)
        assert ps.robot == "robot0" and isinstance(doc["beliefs"]["goal"], list)

        rc, text, err = _done(controller)
        assert rc == 0, err
        cs = ControllerState.model_validate(json.loads(text.splitlines()[0]))
        if cs.alternatives:  # asked after the first iteration: the best of each alternative
            assert len(cs.best) == len(cs.alternatives)
            assert all(b.controls.shape == (15, 3) and b.cost_terms for b in cs.best)

        rc, text, err = _done(good)
        assert rc == 0, err
        assert json.loads(text) == {"ok": True, "version": 1, "changes": {"weights.box_goal": 28}}
        rc, text, err = _done(bad)
        assert rc == 2 and "weights.box_gol" in err, (rc, text, err)

        rc, text, err = _done(_run([*M3P2I, "get", "controller", "config", *remote]))
        cfg = json.loads(text)
        assert rc == 0 and cfg["version"] == 1 and cfg["config"]["weights"]["box_goal"] == 28.0

        rc, text, err = _done(status)
        assert rc == 0, err
        services = {s["service"]: s for s in json.loads(text)["services"]}
        assert {"bridge", "observer", "aip", "m3p2i", "disturbance"} <= set(services)
        topics = {t["key"]: t for t in services["m3p2i"]["topics"]}
        assert topics["state"]["dir"] == "sub" and topics["cmd"]["dir"] == "pub"
        assert topics["controller/config"]["dir"] == "ans"

        # the episode ends with success although a set was refused; the change applied
        out.wait_for("result: SUCCESS episode=1")
        rc, text, err = _done(_run([*M3P2I, "query", "controller", *remote]))
        state = json.loads(text)
        assert state["config_version"] == 1
        assert state["config_changes"] == {"weights.box_goal": 28}
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()

    # -- the recording: any MCAP reader opens it; a channel with a schema per key ----------
    with record.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        for key in ("state", "cmd", "observation", "plan", "health/bridge/0", "health/m3p2i/0"):
            channel = channels[f"m3p2i/robot0/{key}"]
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "msgpack" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == channel.metadata["m3p2i.type"]
        states = [
            decode(m.data, State) for _, _, m in reader.iter_messages(topics=["m3p2i/robot0/state"])
        ]
    result = json.loads((tmp_path / "up.json").read_text())
    assert result["success"]
    # every State of the episode is there: the bridge numbers them, none is missing
    seqs = [s.seq for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    # up.json is the last episode's that ended: the first, or the next one when it ended
    # before the test stopped up
    ended = [s for s in states if s.episode == result["config"]["episode"]]
    assert ended[0].sim_time == 0.0 and max(s.sim_time for s in ended) >= result["time"] - 1e-9
    assert all(
        abs(s.wall_time * 1e9 - t) < 1e3 for s, t in zip(states, _log_times(record), strict=True)
    )

    # -- replay: the same messages again, on the same keys ---------------------------------
    ep2 = free_loopback_endpoint()
    got: dict[str, list[bytes]] = defaultdict(list)
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        with lock:
            got[key].append(payload)

    with Router(BusSettings(mode="router", listen=[ep2])):
        settings = BusSettings(mode="client", connect=[ep2], service_id="test")
        with open_bus(settings) as bus:
            bus.subscribe_raw("m3p2i/robot0/**", on_sample, queue_size=100_000)
            replay = [
                *M3P2I,
                "replay",
                str(record),
                "--speed",
                "20",
                "--wait",
                "2",
                "--connect",
                ep2,
            ]
            rc, text, err = _done(_run(replay))
            assert rc == 0, err
            sent = json.loads(text)
            expected: dict[str, list[bytes]] = defaultdict(list)
            for rec in read_recording(record):
                expected[rec.key].append(rec.data)
            assert sent["sent"] == sum(len(v) for v in expected.values())
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                with lock:
                    if sum(len(v) for v in got.values()) >= sent["sent"]:
                        break
                time.sleep(0.1)
    counts = {k: (len(v), len(got.get(k, []))) for k, v in expected.items()}
    assert all(a == b for a, b in counts.values()), counts  # (recorded, replayed) per key
    assert dict(got) == dict(expected)  # byte for byte, in order on every key
    replayed = [decode(p, State) for p in got["m3p2i/robot0/state"]]
    assert replayed == states


def _log_times(path: Path) -> list[int]:
    with path.open("rb") as stream:
        return [
            m.log_time
            for _, _, m in make_reader(stream).iter_messages(topics=["m3p2i/robot0/state"])
        ]
