"""``m3p2i up <scenario>``: the whole stack as local processes around an embedded router.

The router runs inside this process, listening on ``--listen`` (default
tcp/127.0.0.1:7447, multicast off); every service is a child process
(``services/launcher.py``), so the stack on one machine is the same set of
processes as in containers or across hosts. This process then joins as a
local peer too: it resets the bridge for each episode, follows it
(``services/episode.py``), prints a status line and, with ``--until-done``,
exits after one episode with its result. Every child is stopped on exit,
Ctrl-C or SIGTERM. The scenario's episode options (``--stick``, ``--box``,
...) go with each reset; its observer thresholds to the observer.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

from ..core.scenario import Scenario
from ..schemas import keys
from ..services.episode import EpisodeError, StackEpisode, follow_episode
from ..services.launcher import (
    Stack,
    StackConfig,
    local_peer_settings,
    skipped_tokens,
    stack_commands,
    stack_tokens,
    wait_for_tokens,
)
from ..services.manifest import STACK
from ..services.runtime import BusSettings, Router, open_bus
from .errors import UsageError
from .flags import flag_of
from .output import write_json
from .record import recording
from .run import episode_request, result_line
from .scenario_args import ScenarioFlags, add_scenario_flags, configured, scenario_help
from .video import add_video_args, add_viewer_arg, check_up_args, stack_video, viewer_commands

__all__ = ["add_up_args", "cmd_up"]


def add_up_args(p: argparse.ArgumentParser, scenario: Scenario | None) -> ScenarioFlags | None:
    """The options of ``up`` (and the scenario's, when the scenario is known)."""
    p.add_argument("scenario", help=scenario_help())
    cases = "|".join(scenario.cases) if scenario else "the scenario's cases"
    default = f" (default {scenario.default_case})" if scenario else ""
    p.add_argument("--case", default=None, help=f"{cases}{default}")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="endpoint of the embedded router")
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


def _validate(args: argparse.Namespace, flags: ScenarioFlags) -> Scenario:
    """Check the options and fill the scenario's defaults; return the scenario."""
    scenario = configured(
        flags.scenario, flags.observer_overrides(args), observer_flags=flags.observer
    )
    args.case = args.case or scenario.default_case
    if args.timeout is None:
        args.timeout = scenario.default_timeout
    episode_request(scenario, args.case, args.seed, flags.episode_options(args))
    try:
        keys.RobotKeys(args.robot)
    except ValueError as err:
        raise UsageError("robot", str(err)) from None
    for name, value, low in (("workers", args.workers, 0), ("episodes", args.episodes, 0)):
        if value < low:
            raise UsageError(name, f"must be >= {low}")
    if not args.timeout > 0:
        raise UsageError("timeout", "must be > 0 seconds")
    if args.threads is not None and args.threads < 0:
        raise UsageError("threads", "must be >= 0")
    if args.scenario_config is not None:
        configured(scenario, None, args.scenario_config)
    for name in args.skip:
        if name not in STACK:
            raise UsageError("skip", f"unknown service {name!r}; known: {', '.join(STACK)}")
    if not args.listen.startswith(("tcp/", "tls/", "udp/", "quic/")):
        raise UsageError(
            "listen", f"expected an endpoint like tcp/127.0.0.1:7447, got {args.listen!r}"
        )
    return scenario


def _observer_flags(args: argparse.Namespace, flags: ScenarioFlags) -> tuple[str, ...]:
    """The observer threshold flags set on the command line, for the observer process."""
    out: list[str] = []
    for name, value in flags.observer_values(args).items():
        flag = flag_of(name)
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        else:
            out += [flag, str(value)]
    return tuple(out)


def cmd_up(args: argparse.Namespace, flags: ScenarioFlags | None) -> int:
    """Start router and services, run episodes, stop everything."""
    if flags is None:
        from .scenario_args import known_scenario

        known_scenario(args.scenario)
        raise UsageError("scenario", f"cannot read the options of {args.scenario!r}")
    scenario = _validate(args, flags)
    size = check_up_args(args)
    options = flags.episode_options(args)
    config = StackConfig(
        scenario=scenario.name,
        endpoint=args.listen,
        robot=args.robot,
        clock=args.clock,
        seed=args.seed,
        workers=args.workers,
        threads=args.threads,
        scenario_config=args.scenario_config,
        observer=_observer_flags(args, flags),
        predict=args.predict,
        skip=tuple(args.skip),
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_signal)
    stack = Stack(restart=args.restart)
    result: dict[str, Any] | None = None
    status = None if args.quiet else (lambda line: print(line, flush=True))
    try:
        with Router(BusSettings(mode="router", listen=[args.listen])):
            for name, cmd in stack_commands(config, scenario) + viewer_commands(args, scenario):
                stack.spawn(name, cmd)
            with (
                open_bus(local_peer_settings(args.listen, args.robot, "up")) as bus,
                recording(bus, args.record, args.robot, scenario=scenario.name),
                stack_video(bus, args.video, args.robot, scenario, size) as video_end,
            ):
                wait_for_tokens(bus, stack_tokens(config), [stack], args.start_timeout)
                if not args.quiet:
                    print(
                        f"stack up on {args.listen}: {', '.join(n for n, _ in stack.children)}",
                        flush=True,
                    )
                if config.skip:  # the services that join from elsewhere (a robot's bridge)
                    if not args.quiet:
                        print(f"waiting for {', '.join(config.skip)} to join on {args.listen} "
                              f"(at most {args.start_timeout:g} s) ...", flush=True)  # fmt: skip
                    wait_for_tokens(bus, skipped_tokens(config), [stack], args.start_timeout)
                seed = args.seed
                done = 0
                while not stop.is_set():
                    episode = StackEpisode(args.case, seed, args.timeout, options)
                    result = follow_episode(
                        bus, args.robot, scenario, episode, stack=stack, status=status
                    )
                    result["config"].update(
                        clock=args.clock, workers=args.workers, endpoint=args.listen
                    )
                    video_end(result)
                    done += 1
                    print(result_line(scenario, result, f"episode={done} seed={seed} "),
                          flush=True)  # fmt: skip
                    write_json(args.json, result)
                    if args.until_done or (args.episodes and done >= args.episodes):
                        break
                    seed += 1
    except KeyboardInterrupt:
        print("stopping ...", file=sys.stderr, flush=True)
    except (EpisodeError, RuntimeError) as exc:
        print(f"m3p2i: error: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        stack.close()
        signal.signal(signal.SIGTERM, old_term)
    if result is None:
        return 1
    return 0 if result["success"] else 1
