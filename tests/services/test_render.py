"""Seeing an episode: the scene views, the best rollouts, frames, MP4s and the episode plot
(services/render, bench/plots.py), and ``run --video`` / ``--plot`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from m3p2i_aip.bench.plots import paper_value, table_figure
from m3p2i_aip.cli.main import main
from m3p2i_aip.core.m3p2i.controller import Group
from m3p2i_aip.core.types import CostSpec
from m3p2i_aip.scenarios.addons import scene_view_of
from m3p2i_aip.scenarios.base import ScenarioBase
from m3p2i_aip.services.render.episode import EpisodeLogger, EpisodeVideo, Frame
from m3p2i_aip.services.render.footprint import _hull
from m3p2i_aip.services.render.frames import Bar, FrameRenderer, Overlay, Trace
from m3p2i_aip.services.render.labels import Palette, short_labels
from m3p2i_aip.services.render.traces import TraceRoller, best_controls
from m3p2i_aip.services.render.video import read_frames, video_info

from tests.scenarios.toy.scenario import ToyScenario
from tests.support import request_for, scenario_bundle, state_of, watchdog

_watchdog = watchdog(240.0)

SCENARIOS = ("push-pull", "pick-place")


def _bundle(name: str) -> ScenarioBase:
    return ToyScenario() if name == "dot" else scenario_bundle(name)  # type: ignore[return-value]


def test_short_labels_tell_the_alternatives_apart() -> None:
    pp = [CostSpec("push", {"obj": "box", "goal": [1.0, 2.0]}), CostSpec("pull", {"obj": "box"})]
    assert list(short_labels(pp).values()) == ["push", "pull"]
    reach = [CostSpec("reach", {"grasp": "top"}), CostSpec("reach", {"grasp": "side"})]
    assert list(short_labels(reach).values()) == ["reach top", "reach side"]
    fine = [CostSpec("prePlace", {}), CostSpec("prePlace", {"noise": 0.6})]
    assert list(short_labels(fine).values()) == ["prePlace", "prePlace noise=0.6"]
    pal = Palette()
    pal.see(reach)
    pal.see(fine)
    assert pal.keys == [s.key for s in (*reach, *fine)]
    assert len({pal.colour(k) for k in pal.keys}) == 4


def test_best_controls_is_each_groups_cheapest_discounted_sample() -> None:
    controls = np.arange(4 * 2 * 1, dtype=np.float64).reshape(4, 2, 1)
    costs = np.array([[1.0, 9.0], [2.0, 0.0], [np.inf, 0.0], [5.0, 5.0]])
    discount = np.array([1.0, 0.5])
    best = best_controls(controls, [Group("a", 0, 2), Group("b", 2, 4)], costs, discount)
    np.testing.assert_array_equal(best["a"], controls[1])  # 2.0 < 1 + 4.5
    np.testing.assert_array_equal(best["b"], controls[3])  # the other one diverged
    all_bad = best_controls(controls, [Group("c", 2, 3)], costs, discount)
    assert all_bad == {}


def test_hull_of_a_square_and_its_inside() -> None:
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
    assert len(_hull(pts)) == 4


def test_paper_values_parse() -> None:
    assert paper_value("0.1061 (0.0212)") == (0.1061, 0.0212)
    assert paper_value("3.5") == (3.5, 0.0)
    assert paper_value("time-out") is None


@pytest.mark.parametrize("name", [*SCENARIOS, "dot"])
def test_every_scenario_renders_a_frame_with_traces(name: str) -> None:
    scenario = _bundle(name)
    world = scenario.new_world(request_for(scenario, scenario.default_case, 0))
    state = state_of(scenario, world)
    roller = TraceRoller(scenario)
    cc = scenario.cfg.controller
    u = np.tile((np.asarray(cc.u_max) + np.asarray(cc.u_min)) / 2 + 0.3 * np.asarray(cc.u_max),
                (cc.horizon, 1))  # fmt: skip
    paths = roller.roll(state, {"a": u})
    n = len(scene_view_of(scenario).traces)
    assert paths["a"].shape == (n, cc.horizon + 1, 3) and np.isfinite(paths["a"]).all()
    # the same path again from rollout-model positions (what controller/state sends)
    m, d = scenario.rollout_model, mujoco.MjData(scenario.rollout_model)
    mujoco.mj_setState(m, d, scenario.rollout_state(state.qpos, state.qvel, state.sim_time),
                       mujoco.mjtState.mjSTATE_FULLPHYSICS)  # fmt: skip
    qpos = []
    for t in range(cc.horizon):
        d.ctrl[:] = u[t]
        for _ in range(roller.substeps):
            mujoco.mj_step(m, d)
        qpos.append(d.qpos.copy())
    np.testing.assert_allclose(roller.along(state, {"a": np.array(qpos)})["a"], paths["a"])
    with FrameRenderer(scenario, 160, 120) as fr:
        plain = fr.render(state)
        ov = Overlay(1.0, ["a"], [Bar("a", (255, 0, 0), 0.7)], 25.0)
        drawn = fr.render(state, [Trace((255, 0, 0), paths["a"])], ov)
    assert plain.shape == (120, 160, 3) and plain.max() > 60  # a scene, not a blank
    assert np.abs(drawn.astype(int) - plain).sum() > 0


def test_episode_video_and_log_from_frames(tmp_path: Path) -> None:
    scenario = scenario_bundle("push-pull")
    world = scenario.new_world(request_for(scenario, "middle-corner", 0))
    specs = (CostSpec("push", {"obj": "box"}), CostSpec("pull", {"obj": "box"}))
    u = np.zeros((scenario.cfg.controller.horizon, 3))
    u[:, 0] = 1.0
    path = tmp_path / "v.mp4"
    logger = EpisodeLogger(scenario)
    with EpisodeVideo(scenario, path, width=160, height=120, hold=0.2) as video:
        for i in range(10):
            world.step(np.array([1.0, 0.0, 0.0]), 0.04)
            f = Frame(state_of(scenario, world), specs, {specs[0].key: i / 9,
                      specs[1].key: 1 - i / 9}, {specs[0].key: u})  # fmt: skip
            video.add(f)
            logger.add(f)
        video.finish(note="done")
    info = video_info(path)
    assert (info.frames, info.fps, info.width, info.height) == (10 + 5, 25.0, 160, 120)
    log = logger.finish(end="done")
    assert len(log.times) == 10 and set(log.tracks) == {"robot", "box"}
    assert log.track_array("robot")[-1, 0] > log.track_array("robot")[0, 0]
    assert any(fp.role == "end" for fp in log.footprints)


def test_table_figure_beside_the_paper(tmp_path: Path) -> None:
    table = scenario_bundle("push-pull").table
    rows = [
        {"case": c, "method": m, "trials": 2, "pos_error_mean": 0.1, "pos_error_std": 0.01,
         "ori_error_mean": 0.01, "ori_error_std": 0.0, "time_mean": 4.0, "time_std": 1.0}
        for c in ("middle-corner", "corner-corner") for m in ("push", "multi", "aip")
    ]  # fmt: skip
    trials = [{"case": "middle-corner", "method": "aip", "success": True, "pos_error": 0.11,
               "ori_error": 0.0, "time": 3.5}]  # fmt: skip
    out = table_figure(table, rows, trials, tmp_path / "t.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    t2 = scenario_bundle("pick-place").table
    rows2 = [{"case": "vanilla", "method": "aip", "trials": 1, "pos_error_mean": 0.003,
              "pos_error_std": 0.0, "time_mean": 4.0, "time_std": 0.0}]  # fmt: skip
    assert table_figure(t2, rows2, [], tmp_path / "t2.png").exists()


def test_run_writes_a_playable_video_and_a_plot(tmp_path: Path, capsys) -> None:
    """The issue's check: ``m3p2i run push-pull --case middle-corner --video out.mp4``."""
    video, plot, doc = tmp_path / "out.mp4", tmp_path / "ep.png", tmp_path / "r.json"
    code = main(["run", "push-pull", "--case", "middle-corner", "--video", str(video),
                 "--plot", str(plot), "--video-size", "320x240", "--quiet",
                 "--json", str(doc)])  # fmt: skip
    out = capsys.readouterr().out
    result = json.loads(doc.read_text())
    assert code == 0 and result["success"], out
    info = video_info(video)
    steps = round(result["time"] / 0.04)
    # one frame per controller step (25 fps of sim time) and the end held for 1 s
    assert info.fps == 25.0 and (info.width, info.height) == (320, 240)
    assert info.frames == steps + 25, (info, steps)
    assert info.frames / info.fps >= result["time"]
    frames = read_frames(video)
    first, mid, last = frames[0], frames[steps // 2], frames[steps - 1]
    assert np.abs(first.astype(int) - mid).mean() > 0.5
    assert np.abs(mid.astype(int) - last).mean() > 0.5
    assert plot.read_bytes()[:4] == b"\x89PNG" and plot.stat().st_size > 20_000
    assert f"video: {video}" in out and f"plot: {plot}" in out


def test_video_size_is_checked(capsys) -> None:
    assert main(["run", "push-pull", "--video", "/tmp/x.mp4", "--video-size", "641x480"]) == 2
    assert "--video-size" in capsys.readouterr().err
