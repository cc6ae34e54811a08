"""``m3p2i up <scenario>``: the whole stack as local processes around an embedded router.

The router runs inside this process, listening on ``--listen`` (default
tcp/127.0.0.1:7447, multicast off); every service is a child process
(``services/launcher.py``), so the stack on one machine is the same set of
processes as in containers or across hosts. This process then joins as a
local peer too: it resets the bridge for each episode, follows it
(``services/episode.py``), prints a status line and, with ``--until-done``,
exits after one episode with its result. Every child is stopped on exit,
Ctrl-C or SIGTERM. The scenario's episode options (``--stick``, ``--box``,
...) go with each reset; its observer thresholds to the observer. Its options
are :class:`UpOptions` (``cli/up_options.py``), read and checked before anything starts.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

from ..services.episode import EpisodeError, follow_episode
from ..services.launcher import (
    Stack,
    local_peer_settings,
    skipped_tokens,
    stack_commands,
    stack_tokens,
    wait_for_tokens,
)
from ..services.runtime import BusSettings, Router, open_bus
from .output import write_json
from .record import recording
from .run import result_line
from .up_options import UpOptions
from .video import stack_video, viewer_commands

__all__ = ["cmd_up"]


def cmd_up(options: UpOptions) -> int:
    """Start router and services, run the episodes, stop everything."""
    scenario, launch, episodes = options.scenario, options.launch, options.episodes
    config = launch.config
    endpoint, robot = config.endpoint, config.robot
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_signal)
    stack = Stack(restart=launch.restart)
    result: dict[str, Any] | None = None
    status = None if options.quiet else (lambda line: print(line, flush=True))
    try:
        with Router(BusSettings(mode="router", listen=[endpoint])):
            children = stack_commands(config, scenario) + viewer_commands(options.viewer, config)
            for name, cmd in children:
                stack.spawn(name, cmd)
            with (
                open_bus(local_peer_settings(endpoint, robot, "up")) as bus,
                recording(bus, options.record, robot, scenario=scenario.name),
                stack_video(bus, options.video, robot, scenario) as video_end,
            ):
                wait_for_tokens(bus, stack_tokens(config), [stack], launch.start_timeout)
                if not options.quiet:
                    print(
                        f"stack up on {endpoint}: {', '.join(n for n, _ in stack.children)}",
                        flush=True,
                    )
                if config.skip:  # the services that join from elsewhere (a robot's bridge)
                    if not options.quiet:
                        print(f"waiting for {', '.join(config.skip)} to join on {endpoint} "
                              f"(at most {launch.start_timeout:g} s) ...", flush=True)  # fmt: skip
                    wait_for_tokens(bus, skipped_tokens(config), [stack], launch.start_timeout)
                done = 0
                while not stop.is_set():
                    episode = episodes.nth(done)
                    result = follow_episode(
                        bus, robot, scenario, episode, stack=stack, status=status
                    )
                    result["config"].update(
                        clock=config.clock, workers=config.workers, endpoint=endpoint
                    )
                    video_end(result)
                    done += 1
                    print(result_line(scenario, result, f"episode={done} seed={episode.seed} "),
                          flush=True)  # fmt: skip
                    write_json(options.json, result)
                    if done == episodes.count:
                        break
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
