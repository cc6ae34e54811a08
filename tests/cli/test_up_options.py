"""``m3p2i up``'s command line read once into :class:`UpOptions` (cli/up_options.py).

A representative command line gives the typed parts each consumer takes (the
launcher's StackConfig, the episodes, the video, the viewer, the recorder), the
scenario's defaults fill what was not given, and a bad value is refused at that
point naming its flag. Nothing starts: these build the parser and read it.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest
from m3p2i_aip.cli.errors import UsageError
from m3p2i_aip.cli.flags import join_negative_values
from m3p2i_aip.cli.up_options import Episodes, LaunchOptions, UpOptions, add_up_args, up_options
from m3p2i_aip.cli.video import VideoOptions
from m3p2i_aip.services.episode import StackEpisode
from m3p2i_aip.services.launcher import StackConfig

from tests.support import scenario_bundle


def _options(*argv: str) -> UpOptions:
    """``m3p2i up ARGV``'s options, parsed by ``up``'s own parser."""
    p = argparse.ArgumentParser(prog="m3p2i up", exit_on_error=False)
    flags = add_up_args(p, scenario_bundle(argv[0]))
    return up_options(p.parse_args(join_negative_values(argv)), flags)


def test_a_command_line_gives_each_consumer_its_typed_part(tmp_path: Path) -> None:
    video, record, doc = tmp_path / "up.mp4", tmp_path / "up.mcap", tmp_path / "up.json"
    opts = _options(
        "push-pull", "--case", "corner-corner", "--seed", "3", "--episodes", "2",
        "--listen", "tcp/127.0.0.1:7999", "--robot", "r1", "--clock", "realtime",
        "--workers", "1", "--threads", "2", "--no-predict", "--skip", "bridge",
        "--no-restart", "--start-timeout", "5", "--timeout", "12",
        "--scenario-config", '{"controller": {"horizon": 20}}',
        "--delta", "0.1", "--box", "1,-0.5",
        "--video", str(video), "--video-size", "320x240", "--viewer", "127.0.0.1:8080",
        "--record", str(record), "--json", str(doc), "--quiet",
    )  # fmt: skip
    assert opts.scenario.name == "push-pull"
    assert opts.scenario.cfg.observer.delta == pytest.approx(0.1)  # type: ignore[attr-defined]
    assert opts.launch == LaunchOptions(
        StackConfig(
            scenario="push-pull", endpoint="tcp/127.0.0.1:7999", robot="r1", clock="realtime",
            seed=3, workers=1, threads=2, scenario_config='{"controller": {"horizon": 20}}',
            observer=("--delta", "0.1"), predict=False, skip=("bridge",),
        ),
        restart=False,
        start_timeout=5.0,
    )  # fmt: skip
    assert opts.episodes == Episodes(
        StackEpisode("corner-corner", 3, 12.0, {"box": [1.0, -0.5]}), 2
    )
    assert [opts.episodes.nth(n).seed for n in range(3)] == [3, 4, 5]
    assert opts.video == VideoOptions(video, (320, 240))
    assert (opts.viewer, opts.record, opts.json, opts.quiet) == (
        "127.0.0.1:8080",
        record,
        doc,
        True,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.quiet = False  # type: ignore[misc]


def test_what_is_not_given_is_the_scenarios_default() -> None:
    scenario = scenario_bundle("push-pull")
    opts = _options("push-pull")
    assert opts.scenario is scenario  # no threshold given: the bundle itself
    assert opts.episodes == Episodes(
        StackEpisode(scenario.default_case, 0, scenario.default_timeout, {}), 0
    )
    assert opts.launch == LaunchOptions(StackConfig("push-pull", "tcp/127.0.0.1:7447"))
    assert opts.video == VideoOptions()
    assert (opts.viewer, opts.record, opts.json, opts.quiet) == (None, None, None, False)


def test_until_done_is_one_episode() -> None:
    assert _options("push-pull", "--until-done", "--episodes", "5").episodes.count == 1
    assert _options("push-pull", "--episodes", "5").episodes.count == 5


def test_a_false_threshold_goes_to_the_observer_as_its_no_flag() -> None:
    opts = _options("pick-place", "--no-placed-requires-release", "--ori-threshold", "0.05")
    # in the order of the observer's fields
    assert opts.launch.config.observer == (
        "--ori-threshold",
        "0.05",
        "--no-placed-requires-release",
    )
    observer = opts.scenario.cfg.observer
    assert observer.placed_requires_release is False  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--case", "bogus"], "case"),
        (["--seed", "-1"], "seed"),
        (["--timeout", "0"], "timeout"),
        (["--robot", "a/b"], "robot"),
        (["--workers", "-1"], "workers"),
        (["--episodes", "-1"], "episodes"),
        (["--threads", "-1"], "threads"),
        (["--scenario-config", "[1]"], "scenario-config"),
        (["--scenario-config", '{"controller": {"horizon": -1}}'], "scenario-config"),
        (["--skip", "bogus"], "skip"),
        (["--listen", "notanendpoint"], "listen"),
        (["--delta", "-1"], "--delta"),
        (["--box", "1,x"], "--box"),
        (["--viewer", "nohost"], "--viewer"),
        (["--video-size", "641x480"], "--video-size"),
    ],
)
def test_a_bad_value_is_refused_naming_its_flag(argv: list[str], flag: str) -> None:
    with pytest.raises(UsageError) as err:
        _options("push-pull", *argv)
    assert err.value.field == flag, err.value


def test_an_unknown_scenario_is_refused_naming_the_scenario() -> None:
    ns = argparse.Namespace(scenario="nope")
    with pytest.raises(UsageError) as err:
        up_options(ns, None)
    assert err.value.field == "scenario" and "push-pull" in str(err.value)
