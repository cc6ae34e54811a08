"""``--video``, ``--plot`` and ``--viewer``: seeing what ``run`` and ``up`` did.

- ``run --video PATH``: every controller step of the in-process episode becomes
  a frame (25 fps of sim time at the 40 ms control period), rendered as it
  happens (``services/render/episode.py``);
- ``run --plot PATH``: the episode's weight shares over time with the plan
  changes marked, and the paths on the arena or the workspace (``bench/plots.py``);
- ``up --video PATH``: the States on the bus, one every control period of sim
  time, each with the controller's iteration on it (``controller/state`` with
  detail), rendered when ``up`` stops (``services/render/stack.py``).
- ``up --viewer HOST:PORT``: ``m3p2i serve viewer`` as one more child of the stack.

``--video-size WxH`` sets the frame size (default 640x480).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.scenario import Scenario
from ..services.loop import EpisodeResult, StepRecord
from ..services.runtime import Bus
from .errors import UsageError

if TYPE_CHECKING:
    from ..services.launcher import StackConfig

__all__ = [
    "RunOutputs",
    "VideoOptions",
    "add_video_args",
    "add_viewer_arg",
    "stack_video",
    "video_size",
    "viewer_commands",
]


def add_video_args(p: argparse.ArgumentParser, *, plot: bool) -> None:
    """``--video`` and ``--video-size`` (and ``--plot`` for ``run``)."""
    p.add_argument(
        "--video", type=Path, default=None, metavar="PATH.mp4",
        help="render the episode headless to an MP4 (MuJoCo's renderer, OSMesa): the best "
        "rollout of each alternative, the plan, the shares, the sim time",
    )  # fmt: skip
    p.add_argument("--video-size", default="640x480", metavar="WxH",
                   help="frame size of --video (default 640x480)")  # fmt: skip
    if plot:
        p.add_argument("--plot", type=Path, default=None, metavar="PATH.png",
                       help="draw the episode: weight shares over time with the plan "
                       "changes, and the paths on the arena or the workspace")  # fmt: skip


def video_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480); :class:`UsageError` naming ``--video-size``."""
    w, sep, h = text.lower().partition("x")
    try:
        width, height = int(w), int(h)
    except ValueError:
        raise UsageError("--video-size", f"expected WxH, e.g. 640x480, got {text!r}") from None
    if not sep or not (32 <= width <= 3840 and 32 <= height <= 2160):
        raise UsageError("--video-size", f"expected WxH within 32x32..3840x2160, got {text!r}")
    if width % 2 or height % 2:
        raise UsageError("--video-size", f"width and height must be even, got {text!r}")
    return width, height


def _kb(path: Path) -> str:
    return f"{path.stat().st_size / 1024:.0f} KB"


@dataclass
class RunOutputs:
    """The video and the plot of one ``run`` episode, fed by the loop's ``on_step``."""

    scenario: Scenario
    video: Path | None
    plot: Path | None
    size: tuple[int, int] = (640, 480)

    def __post_init__(self) -> None:
        from ..services.render.episode import EpisodeLogger, EpisodeVideo
        from ..services.render.frames import RenderingUnavailableError

        try:
            self._video = (
                EpisodeVideo(self.scenario, self.video, width=self.size[0], height=self.size[1])
                if self.video is not None
                else None
            )
        except RenderingUnavailableError as exc:
            raise UsageError("--video", str(exc)) from None
        self._log = EpisodeLogger(self.scenario) if self.plot is not None else None
        self._final = None

    @property
    def active(self) -> bool:
        return self._video is not None or self._log is not None

    def on_step(self, rec: StepRecord) -> None:
        from ..services.render.episode import Frame

        ms = rec.result.report.total_ms
        rate = 1000.0 / ms if ms > 0 else None  # in sim time the rate it could run at
        frame = Frame(rec.state, rec.specs, rec.result.report.shares, rec.best, rate)
        if self._video is not None:
            self._video.add(frame)
        if self._log is not None:
            self._log.add(frame)

    def finish(self, result: EpisodeResult | None) -> None:
        """Close the video (the last frame held a second) and draw the plot; print where
        they are (also with ``--quiet``: they are what was asked for)."""
        end = result.end if result is not None else "interrupted"
        if self._video is not None:
            try:
                self._video.finish(note=end)
            finally:
                self._video.close()
            stats = self._video.stats
            print(f"video: {self.video} ({self._video.writer.frames} frames at "
                  f"{self._video.fps:g} fps, {_kb(self._video.path)}, "
                  f"{stats.median_ms:.0f} ms a frame)", flush=True)  # fmt: skip
        if self._log is not None and self.plot is not None:
            from ..bench.plots import episode_figure

            title, note = self.scenario.name, end
            if result is not None:
                title = f"{self.scenario.name} {result.case}: {result.end} at {result.time:.2f} s"
                note = ""
            self._log.log.title = title
            episode_figure(self._log.finish(end=note), self.plot)
            print(f"plot: {self.plot}", flush=True)


@dataclass(frozen=True)
class VideoOptions:
    """``up --video``: the MP4 to render the stack's episodes into (None: no video) and the
    frame size (width, height) in pixels."""

    path: Path | None = None
    size: tuple[int, int] = (640, 480)


def _no_video(result: Mapping[str, Any]) -> None:
    return None


@contextlib.contextmanager
def stack_video(
    bus: Bus, video: VideoOptions, robot: str, scenario: Scenario
) -> Iterator[Callable[[Mapping[str, Any]], None]]:
    """``up --video``: follow the robot's States and controller states while the block
    runs, render them into ``video.path`` when it ends (also on Ctrl-C). The block is given
    the function to call with each episode's result (``follow_episode``'s): that
    episode's frames stop at its end, where its result is written."""
    path, (width, height) = video.path, video.size
    if path is None:
        yield _no_video
        return
    from ..services.render.stack import StackFrames, render_episodes

    frames = StackFrames(bus, robot, scenario)

    def ended(result: Mapping[str, Any]) -> None:
        note = f"{result['end']} at {result['time']:.2f} s"
        frames.end(int(result["config"]["episode"]), float(result["time"]), note)

    try:
        yield ended
    finally:
        frames.close()
        print(f"video: rendering {path} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        rendered = render_episodes(frames, path, width=width, height=height)
        if rendered is not None:
            print(f"video: {path} ({rendered.writer.frames} frames at {rendered.fps:g} fps, "
                  f"{_kb(path)}, {rendered.stats.median_ms:.0f} ms a frame, "
                  f"{time.perf_counter() - t0:.1f} s)", flush=True)  # fmt: skip


def add_viewer_arg(p: argparse.ArgumentParser) -> None:
    """``--viewer HOST:PORT`` of ``up``."""
    p.add_argument(
        "--viewer", default=None, metavar="HOST:PORT",
        help="also serve the live view in a browser on HOST:PORT (m3p2i serve viewer; "
        "127.0.0.1 keeps it on this machine)",
    )  # fmt: skip


def viewer_commands(http: str | None, config: StackConfig) -> list[tuple[str, list[str]]]:
    """``up --viewer HOST:PORT``: the viewer's command line as one more child of the stack
    ``config`` describes (a local peer like the others, at the niceness of the services off
    the control path); none without ``http``."""
    if http is None:
        return []
    from ..services.launcher import OFF_PATH_NICE, child_command

    extra = ["--scenario", config.scenario, "--http", http, "--nice", str(OFF_PATH_NICE)]
    return [("viewer", child_command("viewer", config.endpoint, config.robot, extra))]
