"""Frames of a stack episode from the bus (services/render/stack.py): a lock-step
push-pull episode on an in-memory bus, its States with the controller's iterations on
them (``controller/state`` with detail), rendered into an MP4 with the rollouts as the
controller rolled them out."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.services.render.stack import StackFrames, render_episodes
from m3p2i_aip.services.render.video import read_frames, video_info
from m3p2i_aip.services.runtime import MemoryNetwork, Service

from tests.support import make_node, scenario_bundle, wait_for, watchdog

_watchdog = watchdog(300.0)

PP = ["--scenario", "push-pull"]


@pytest.fixture
def stack() -> Iterator[tuple[MemoryNetwork, list[Service]]]:
    net = MemoryNetwork()
    nodes: list[Service] = []
    try:
        for name, argv in (
            ("observer", PP),
            ("aip", PP),
            ("m3p2i", [*PP, "--pace", "lockstep", "--no-remote"]),
        ):
            node = make_node(name, argv, net.bus(name), robot="r1")
            node.health_period = 0
            node.start()
            nodes.append(node)
        yield net, nodes
    finally:
        for node in reversed(nodes):
            node.shutdown()


def test_a_lockstep_episode_from_the_bus_into_a_video(stack, tmp_path: Path) -> None:
    net, nodes = stack
    scenario = scenario_bundle("push-pull")
    frames = StackFrames(net.bus("video"), "r1", scenario)
    bridge = make_node("bridge", [*PP, "--clock", "lockstep", "--autostart", "middle-corner,0"],
                       net.bus("bridge"), robot="r1")  # fmt: skip
    bridge.health_period = 0
    bridge.start()
    nodes.append(bridge)
    try:
        assert wait_for(lambda: sum(len(f) for _, f in frames.episodes()) >= 30, 240.0)
    finally:
        frames.close()
    ((episode, fs),) = frames.episodes()
    times = [f.state.sim_time for f in fs]
    assert np.allclose(np.diff(times), 0.04, atol=1e-6)  # every State of the lock-step bridge
    with_rollouts = [f for f in fs if f.best_qpos]
    assert len(with_rollouts) >= len(fs) - 3 and frames.queries >= len(fs) - 3
    f = with_rollouts[-1]
    assert {s.key for s in f.specs} == set(f.best_qpos) == set(f.shares)
    video = render_episodes(frames, tmp_path / "up.mp4", width=320, height=240)
    assert video is not None
    info = video_info(tmp_path / "up.mp4")
    assert info.fps == 25.0 and info.frames == len(fs) + 25
    images = read_frames(tmp_path / "up.mp4")
    assert np.abs(images[0].astype(int) - images[len(fs) - 1]).mean() > 0.5
    # its end known (up gives it the result): the frames stop at the end's State, and
    # the States the stack stepped on after it are not the episode's
    end = fs[len(fs) // 2].state.sim_time
    frames.end(episode, end, "success at the middle")
    ((_, ended),) = frames.episodes()
    assert len(ended) == len(fs) // 2 + 1 and ended[-1].state.sim_time == end
    assert frames.note(episode) == "success at the middle"
    video = render_episodes(frames, tmp_path / "ended.mp4", width=320, height=240)
    assert video is not None and video_info(tmp_path / "ended.mp4").frames == len(ended) + 25
