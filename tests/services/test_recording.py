"""Recording a stack's messages to MCAP and replaying them, over the in-memory bus.

The start of a lock-step push-pull episode (bridge, observer, planner and
controller nodes) is recorded; the file holds a channel and a schema per key; the
replay publishes the same bytes on the same keys in the same order, and a fresh
lock-step controller fed the replayed States and Plans answers them.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.schemas import Command, RobotKeys, State
from m3p2i_aip.schemas.codec import decode
from m3p2i_aip.schemas.messages import ResetReply, ResetRequest
from m3p2i_aip.schemas.topics import key_exprs, message_type
from m3p2i_aip.services.aip.node import AipNode
from m3p2i_aip.services.bridge import BridgeConfig, BridgeNode, SimBridge
from m3p2i_aip.services.m3p2i.node import ControllerNode, ControllerOptions
from m3p2i_aip.services.observer import ObserverNode
from m3p2i_aip.services.recording import Recorder, read_recording, replay
from m3p2i_aip.services.runtime import MemoryNetwork
from mcap.reader import make_reader

from tests.support import scenario_bundle, wait_for, watchdog

_watchdog = watchdog(90.0)
KEYS = RobotKeys("r1")


def _record_episode_start(path: Path, states: int) -> None:
    pp = scenario_bundle("push-pull")
    net = MemoryNetwork()
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
    nodes = [
        BridgeNode(net.bus("bridge"), SimBridge(pp), BridgeConfig(clock="lockstep"),
                   robot="r1", health_period=0.2, owns_bus=True),
        ObserverNode(net.bus("obs"), pp, robot="r1", health_period=0, owns_bus=True),
        AipNode(net.bus("aip"), pp, robot="r1", health_period=0, owns_bus=True),
        ControllerNode(net.bus("ctl"), pp, robot="r1", options=opts, health_period=0,
                       owns_bus=True),
    ]  # fmt: skip
    test = net.bus("test")
    with Recorder(test, path, [KEYS.all], metadata={"robot": "r1"}) as rec:
        for node in nodes:
            node.start()
        try:
            reset = ResetRequest(scenario="push-pull", case="middle-corner", seed=0)
            assert test.get_one(KEYS.bridge_reset, reset, ResetReply, timeout=10.0).ok
            assert wait_for(lambda: rec.stats.written[KEYS.state] >= states, timeout=60.0)
        finally:
            for node in reversed(nodes):
                node.shutdown()
    assert rec.stats.skipped == {}
    test.close()


def test_record_then_replay_gives_the_recorded_messages(tmp_path: Path) -> None:
    path = tmp_path / "episode.mcap"
    _record_episode_start(path, states=25)

    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["m3p2i"]["robot"] == "r1" and meta["m3p2i"]["keys"] == KEYS.all
    topics = {c.topic: c for c in summary.channels.values()}
    assert {KEYS.state, KEYS.cmd, KEYS.observation, KEYS.plan, KEYS.health("bridge", "0")} <= set(
        topics
    )
    for channel in topics.values():
        schema = summary.schemas[channel.schema_id]
        model = message_type(channel.topic)
        assert model is not None and channel.metadata["m3p2i.type"] == model.__name__
        assert schema.name == f"m3p2i.{model.__name__}" and schema.encoding == "jsonschema"
        assert json.loads(schema.data)["title"] == model.__name__
    recorded = list(read_recording(path))
    states = [decode(r.data, State) for r in recorded if r.key == KEYS.state]
    assert [s.seq for s in states] == list(range(states[0].seq, states[0].seq + len(states)))
    assert [r.log_time for r in recorded] == sorted(r.log_time for r in recorded)
    for r in recorded:  # log time is the message's own stamp
        model = message_type(r.key)
        assert model is not None
        msg = decode(r.data, model)
        assert abs(r.log_time - msg.wall_time * 1e9) < 1e3 and r.sequence == msg.seq

    # replay everything onto a fresh network: the same bytes, per key, in order
    net = MemoryNetwork()
    got: dict[str, list[bytes]] = defaultdict(list)
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        with lock:
            got[key].append(payload)

    listener = net.bus("listener")
    listener.subscribe_raw(KEYS.all, on_sample)
    stats = replay(net.bus("replayer"), path, speed=float("inf"))
    assert stats.total == len(recorded)
    assert wait_for(lambda: sum(len(v) for v in got.values()) == len(recorded))
    expected: dict[str, list[bytes]] = defaultdict(list)
    for r in recorded:
        expected[r.key].append(r.data)
    assert dict(got) == dict(expected)
    assert [decode(p, State) for p in got[KEYS.state]] == states

    # a lock-step controller consumes a replay of States and Plans at the recorded pace x4
    net = MemoryNetwork()
    answered: list[Command] = []
    client = net.bus("client")
    client.subscribe(KEYS.cmd, Command, answered.append, queue_size=1024)
    opts = ControllerOptions(threads=1, remote=False, pace="lockstep")
    pp = scenario_bundle("push-pull")
    with ControllerNode(net.bus("ctl"), pp, robot="r1", options=opts, health_period=0) as ctl:
        keys = key_exprs(["state", "plan"], "r1")
        sent = replay(net.bus("replayer"), path, speed=4.0, keys=keys)
        assert set(sent.sent) == {KEYS.state, KEYS.plan}
        assert wait_for(lambda: len(answered) >= 5, timeout=30.0)
        assert ctl.logic.iterations >= 5
    times = {round(s.sim_time, 6) for s in states}
    assert all(round(c.for_sim_time, 6) in times for c in answered)
    assert all(np.isfinite(c.ctrl).all() for c in answered)


def test_key_names_and_bad_speed(tmp_path: Path) -> None:
    assert key_exprs(["state", "health/**", "m3p2i/*/plan"], "r1") == [
        "m3p2i/r1/state",
        "m3p2i/r1/health/**",
        "m3p2i/*/plan",
    ]
    assert key_exprs(["cmd"], None) == ["m3p2i/*/cmd"]
    with pytest.raises(ValueError):
        key_exprs(["a//b"], "r1")
    net = MemoryNetwork()
    with Recorder(net.bus("r"), tmp_path / "empty.mcap", [KEYS.all]):
        time.sleep(0.01)
    assert list(read_recording(tmp_path / "empty.mcap")) == []
    with pytest.raises(ValueError, match="speed"):
        replay(net.bus("p"), tmp_path / "empty.mcap", speed=0.0)


def test_a_recorder_behind_writes_everything_that_came_before_it_closes(tmp_path: Path) -> None:
    """On a busy host the recorder falls behind; closing it writes what was queued (a
    recording of an episode missed its last 0.4 s when close gave up after 5 s)."""
    net = MemoryNetwork()
    pub = net.bus("pub")
    rec = Recorder(net.bus("rec"), tmp_path / "r.mcap", ["m3p2i/r1/**"])
    on_sample = rec._on_sample

    def behind(key: str, payload: bytes) -> None:  # a handler slower than the stream
        time.sleep(0.025)
        on_sample(key, payload)

    rec._on_sample = behind  # type: ignore[method-assign]
    rec.start()
    state = State(robot="r1", scenario="push-pull", episode=1, qpos=np.zeros(9), qvel=np.zeros(8))
    publisher = pub.publisher(KEYS.state, State)
    n = 240  # 6 s of work queued: more than the 5 s close once waited
    for i in range(n):
        publisher.put(state.model_copy(update={"seq": i + 1, "sim_time": 0.01 * i}))
    assert rec.written < n  # still behind when it is closed
    rec.close()
    assert rec.written == n
