"""``m3p2i up``'s options: its flags, and the parsed command line as one typed, checked object.

argparse parses once; :func:`up_options` reads the Namespace once, fills in the
scenario's defaults (case, timeout) and checks every value before anything starts,
so that a bad one stops ``up`` with one line naming its flag (exit 2). Each part
then goes to the one that takes it: the launcher its :class:`StackConfig`, the
episode loop its :class:`Episodes`, the video its :class:`VideoOptions`, the
viewer its ``HOST:PORT``, the recorder its file.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, replace
from pathlib import Path

from ..core.scenario import Scenario
from ..schemas import keys
from ..services.episode import StackEpisode
from ..services.launcher import StackConfig
from ..services.manifest import STACK
from ..services.runtime.config import BusSettings, add_insecure_argument, exposure_refusal
from .errors import UsageError
from .run import episode_request
from .scenario_args import (
    ScenarioFlags,
    add_scenario_flags,
    configured,
    known_scenario,
    scenario_help,
)
from .video import VideoOptions, add_video_args, add_viewer_arg, video_size

__all__ = ["Episodes", "LaunchOptions", "UpOptions", "add_up_args", "up_options"]

#: The transports an ``--listen`` endpoint may name.
_ENDPOINT_PREFIXES = ("tcp/", "tls/", "udp/", "quic/")


@dataclass(frozen=True)
class LaunchOptions:
    """The stack to start and how: ``config`` for the launcher; ``restart``: start a service
    again when it exits; ``start_timeout``: seconds to wait for the services to join."""

    config: StackConfig
    restart: bool = True
    start_timeout: float = 60.0


@dataclass(frozen=True)
class Episodes:
    """The episodes to run: the first one (each next one at the next seed) and how many
    (0: until Ctrl-C)."""

    first: StackEpisode
    count: int = 0

    def nth(self, done: int) -> StackEpisode:
        """The episode after ``done`` episodes."""
        return replace(self.first, seed=self.first.seed + done)


@dataclass(frozen=True)
class UpOptions:
    """Everything ``m3p2i up`` was asked for, checked.

    scenario: the bundle, configured with the observer thresholds given; viewer: the
    live view's ``HOST:PORT`` (None: none); record: the MCAP file of the robot's
    messages (None: none); json: where the last episode's result goes; quiet: no
    status lines.
    """

    scenario: Scenario
    launch: LaunchOptions
    episodes: Episodes
    video: VideoOptions = VideoOptions()
    viewer: str | None = None
    record: Path | None = None
    json: Path | None = None
    quiet: bool = False


def add_up_args(p: argparse.ArgumentParser, scenario: Scenario | None) -> ScenarioFlags | None:
    """The options of ``up`` (and the scenario's, when the scenario is known)."""
    p.add_argument("scenario", help=scenario_help())
    cases = "|".join(scenario.cases) if scenario else "the scenario's cases"
    default = f" (default {scenario.default_case})" if scenario else ""
    p.add_argument("--case", default=None, help=f"{cases}{default}")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="endpoint of the embedded router")
    add_insecure_argument(p)
    p.add_argument("--robot", default="robot0", help="robot namespace")
    p.add_argument("--until-done", action="store_true", help="exit after one episode")
    p.add_argument("--json", type=Path, help="write the (last) episode result here")
    p.add_argument("--workers", type=int, default=0, help="remote rollout worker processes")
    p.add_argument("--clock", default="lockstep", choices=["lockstep", "realtime"])
    timeout = f" (default {scenario.default_timeout:g})" if scenario else ""
    p.add_argument("--timeout", type=float, default=None, help=f"episode timeout, sim s{timeout}")
    p.add_argument(
        "--episodes", type=int, default=0, help="stop after N episodes (0: until Ctrl-C)"
    )
    p.add_argument("--threads", type=int, default=None, help="controller's local rollout threads")
    p.add_argument(
        "--scenario-config",
        default=None,
        help="JSON overrides of the scenario's config for the controller (and its workers), "
        'e.g. \'{"sampling": {"fine_samples": 40}}\'',
    )
    p.add_argument(
        "--predict",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="realtime: the controller plans from the State predicted at the time its "
        "command takes effect (default: the scenario's)",
    )
    p.add_argument("--start-timeout", type=float, default=60.0, help="seconds to wait for services")
    p.add_argument(
        "--skip",
        action="append",
        default=[],
        metavar="SERVICE",
        help=f"do not start SERVICE here (it joins from elsewhere, e.g. a robot's bridge); "
        f"one of {', '.join(STACK)}",
    )
    p.add_argument(
        "--restart",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="start a service again when it exits or is killed (backoff 0.2 s to 8 s, at most "
        "5 times each; default on)",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE.mcap",
        help="record every message of the robot's keys to an MCAP file (cli/record.py)",
    )
    add_video_args(p, plot=False)
    add_viewer_arg(p)
    p.add_argument("--quiet", action="store_true")
    if scenario is None:
        p.epilog = "The scenario's own options: m3p2i up <scenario> --help"
        return None
    return add_scenario_flags(p, scenario)


def _at_least(name: str, value: int, low: int) -> None:
    if value < low:
        raise UsageError(name, f"must be >= {low}")


def _check_rendering() -> None:
    """``--video``: stop at start when this machine cannot render (no OSMesa, no display)."""
    from ..services.render.frames import RenderingUnavailableError, check_rendering

    try:
        check_rendering()
    except RenderingUnavailableError as exc:
        raise UsageError("--video", str(exc)) from None


def _check_viewer(text: str) -> None:
    from ..services.viewer.node import parse_http

    try:
        parse_http(text)
    except ValueError as exc:
        raise UsageError("--viewer", str(exc)) from None


def up_options(ns: argparse.Namespace, flags: ScenarioFlags | None) -> UpOptions:
    """``up``'s parsed arguments (with ``flags``, the scenario's, from :func:`add_up_args`)
    as :class:`UpOptions`; :class:`UsageError` naming the flag of the first bad value."""
    if flags is None:
        known_scenario(ns.scenario)  # raises naming the scenario
        raise UsageError("scenario", f"cannot read the options of {ns.scenario!r}")
    values = flags.read(ns)
    scenario = values.scenario
    timeout = scenario.default_timeout if ns.timeout is None else ns.timeout
    first = StackEpisode(ns.case or scenario.default_case, ns.seed, timeout, values.episode)
    episode_request(scenario, first.case, first.seed, first.options)
    try:
        keys.RobotKeys(ns.robot)
    except ValueError as err:
        raise UsageError("robot", str(err)) from None
    _at_least("workers", ns.workers, 0)
    _at_least("episodes", ns.episodes, 0)
    if not timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    if ns.threads is not None:
        _at_least("threads", ns.threads, 0)
    if ns.scenario_config is not None:
        configured(scenario, None, ns.scenario_config)
    for name in ns.skip:
        if name not in STACK:
            raise UsageError("skip", f"unknown service {name!r}; known: {', '.join(STACK)}")
    if not ns.listen.startswith(_ENDPOINT_PREFIXES):
        raise UsageError(
            "listen", f"expected an endpoint like tcp/127.0.0.1:7447, got {ns.listen!r}"
        )
    # the embedded router's settings: the endpoint, and TLS and a login from M3P2I_*
    router = BusSettings(mode="router", listen=[ns.listen])
    refusal = exposure_refusal(router, ns.insecure, logging.getLogger("m3p2i.up"))
    if refusal is not None:
        raise UsageError("listen", refusal)
    if ns.video is not None:
        _check_rendering()
    if ns.viewer is not None:
        _check_viewer(ns.viewer)
    config = StackConfig(
        scenario=scenario.name,
        endpoint=ns.listen,
        robot=ns.robot,
        clock=ns.clock,
        seed=ns.seed,
        workers=ns.workers,
        threads=ns.threads,
        scenario_config=ns.scenario_config,
        observer=values.observer_argv(),
        predict=ns.predict,
        skip=tuple(ns.skip),
    )
    return UpOptions(
        scenario=scenario,
        launch=LaunchOptions(config, restart=ns.restart, start_timeout=ns.start_timeout),
        episodes=Episodes(first, count=1 if ns.until_done else ns.episodes),
        video=VideoOptions(ns.video, video_size(ns.video_size)),
        viewer=ns.viewer,
        record=ns.record,
        json=ns.json,
        quiet=ns.quiet,
    )
