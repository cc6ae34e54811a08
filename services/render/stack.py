"""Frames of a stack's episodes from the bus: what ``m3p2i up --video`` renders.

:class:`StackFrames` subscribes to the robot's States (the paced stream, at the control
period, unless ``fps`` asks for more) and keeps one every ``1 / fps`` s of sim time
(each State a bridge publishes in lock-step); for each kept State a thread of its own asks
``controller/state`` with ``detail`` (the best sample of each alternative and
its rollout, ``services/m3p2i/inspect.py``) and keeps the replies by sim time.
:meth:`StackFrames.episodes` pairs every kept State with the controller's
iteration on that State (or, in realtime, the newest one before it), so a
frame shows what the controller did from what the bridge published. An episode
whose end is known (:meth:`StackFrames.end`, from its result) stops at the
State of its end: the stack goes on stepping until the next reset or until
``up`` stops, and those States are not the episode's. Nothing is
rendered while the stack runs: the frames are rendered afterwards
(:func:`render_episodes`), so the video costs the episode no CPU but the
queries.
"""

from __future__ import annotations

import bisect
import logging
import threading
from pathlib import Path

from ...core.scenario import Scenario
from ...schemas import keys
from ...schemas.messages import ControllerState, InfoRequest, State
from ..runtime.bus import Bus, NoReplyError, Subscription
from .episode import EpisodeVideo, Frame
from .labels import specs_of

__all__ = ["StackFrames", "render_episodes"]

log = logging.getLogger("m3p2i.render")


class StackFrames:
    """The frame States and controller states of every episode seen on ``robot``'s keys."""

    def __init__(self, bus: Bus, robot: str, scenario: Scenario, fps: float | None = None) -> None:
        self.bus = bus
        self.keys = keys.RobotKeys(robot)
        self.scenario = scenario
        self.period = 1.0 / (fps or 1.0 / float(scenario.cfg.control_period))
        self._lock = threading.Lock()
        self._states: dict[int, list[State]] = {}
        self._controller: dict[int, dict[float, ControllerState]] = {}
        self._next: dict[int, float] = {}
        self._ends: dict[int, tuple[float, str]] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.queries = 0
        self.missed = 0
        # the paced stream (the States at the control period) is enough up to that rate
        paced = self.period >= float(scenario.cfg.control_period) - 1e-9
        self._sub: Subscription | None = bus.subscribe(
            self.keys.state_paced if paced else self.keys.state, State, self._on_state,
            queue_size=256,
        )  # fmt: skip
        self._thread = threading.Thread(target=self._poll, name="video:controller", daemon=True)
        self._thread.start()

    def _on_state(self, state: State) -> None:
        if state.scenario != self.scenario.name:
            return
        with self._lock:
            due = self._next.get(state.episode, 0.0)
            if state.sim_time < due - 1e-9:
                return
            self._states.setdefault(state.episode, []).append(state)
            self._next[state.episode] = max(due + self.period, state.sim_time + 0.5 * self.period)
        self._wake.set()

    def _poll(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            try:
                cs = self.bus.get_one(
                    self.keys.controller_state, InfoRequest(detail=True), ControllerState,
                    timeout=0.5,
                )  # fmt: skip
            except NoReplyError:
                self.missed += 1
                continue
            self.queries += 1
            with self._lock:
                self._controller.setdefault(cs.episode, {})[round(cs.sim_time, 6)] = cs

    def end(self, episode: int, sim_time: float, note: str = "") -> None:
        """Episode ``episode`` ended at ``sim_time`` (s): its frames stop there, and its
        last frame is held with ``note`` written on it."""
        with self._lock:
            self._ends[episode] = (sim_time, note)

    def note(self, episode: int) -> str:
        """The note of ``episode``'s end ("" while its end is not known)."""
        with self._lock:
            return self._ends.get(episode, (0.0, ""))[1]

    def close(self) -> None:
        """Stop following (the frames kept so far stay)."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        if self._sub is not None:
            self._sub.close()
            self._sub = None

    def episodes(self) -> list[tuple[int, list[Frame]]]:
        """(episode, frames) of every episode seen, in order; each frame its State with
        the controller's iteration on it (or the newest before it; none before the first)."""
        with self._lock:
            states = {e: list(s) for e, s in self._states.items()}
            ctrl = {e: dict(c) for e, c in self._controller.items()}
            ends = dict(self._ends)
        out: list[tuple[int, list[Frame]]] = []
        for episode in sorted(states):
            by_time = ctrl.get(episode, {})
            times = sorted(by_time)
            frames: list[Frame] = []
            last = ends.get(episode, (float("inf"), ""))[0] + 1e-9
            for st in states[episode]:
                if st.sim_time > last:
                    break
                i = bisect.bisect_right(times, round(st.sim_time, 6) + 1e-9) - 1
                cs = by_time[times[i]] if i >= 0 else None
                frames.append(_frame(st, cs))
            out.append((episode, frames))
        return out


def _frame(state: State, cs: ControllerState | None) -> Frame:
    if cs is None or not cs.alternatives:
        return Frame(state)
    specs = tuple(specs_of(cs.alternatives))
    shares = {s.key: float(w) for s, w in zip(specs, cs.weight_shares, strict=False)}
    best = {b.key: b.controls for b in cs.best}
    qpos = {b.key: b.qpos for b in cs.best}
    return Frame(state, specs, shares, best, cs.rate_hz or None, qpos)


def render_episodes(
    frames: StackFrames,
    path: Path,
    *,
    width: int = 640,
    height: int = 480,
) -> EpisodeVideo | None:
    """Render every episode ``frames`` holds into one MP4 at ``path`` (each ends held for
    a second, with the note given to :meth:`StackFrames.end` written on it); None if no
    State came."""
    episodes = [(e, f) for e, f in frames.episodes() if f]
    if not episodes:
        log.warning("no State of %s came: no video written", frames.scenario.name)
        return None
    video = EpisodeVideo(frames.scenario, path, width=width, height=height,
                         fps=1.0 / frames.period)  # fmt: skip
    try:
        for episode, fs in episodes:
            for f in fs:
                video.add(f)
            end = frames.note(episode)
            video.finish(note=f"episode {episode}: {end}" if end else "")
    finally:
        video.close()
    return video
