"""The viewer node: a live, read-only view of one robot in the browser.

It subscribes to the robot's State (latest only) and Plan, asks
``controller/state`` (with ``detail``: the best sample of each alternative and
its rollout on the rollout model) a few times a second, and serves a page with
viser (a three.js client shipped inside the ``viser`` wheel, so the browser
loads nothing from anywhere else): the scenario's scene in 3D, posed from each
State (the scenario's ``scene_view``); the best rollout of each alternative as
a line in its colour (the same colours as the video); the plan, the sim time
and the controller's rate as text; the weight share of each alternative over
the last ``history`` s of sim time as a chart. The page has no control that
acts on the robot: it only shows (the camera is each browser's own). It binds
to 127.0.0.1 unless ``--http`` names another address.

Update rate: the scene is posed at most ``rate`` times a second (default 20),
the controller asked at most ``controller_rate`` times (default 10).
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ...core.scenario import Scenario, state_problem
from ...schemas.messages import ControllerState, InfoRequest, Plan, State
from ..render.labels import Palette, specs_of
from ..render.scene import ViewScene
from ..render.traces import TraceRoller
from ..runtime.bus import Bus, NoReplyError
from ..runtime.service import Service

__all__ = ["ViewerNode", "ViewerOptions", "parse_http"]


def _no_share(*args: object, **kwargs: object) -> None:
    """In place of viser's ``request_share_url``: no tunnel to anywhere."""


def parse_http(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port); ValueError naming what is wrong."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, e.g. 127.0.0.1:8080, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"the port of {text!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"the port of {text!r} is outside 0..65535")
    return host, number


class ViewerOptions(BaseModel):
    """Options of the viewer node (``m3p2i serve viewer``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    http: str = Field(
        default="127.0.0.1:8080",
        description="HOST:PORT of the page (loopback unless told otherwise; port 0: any free)",
        json_schema_extra={"metavar": "HOST:PORT"},
    )
    rate: float = Field(default=20.0, gt=0, le=60, description="scene updates per second")
    controller_rate: float = Field(
        default=10.0, gt=0, le=30, description="controller/state queries per second"
    )
    history: float = Field(
        default=20.0, gt=0, le=600, description="sim seconds of weight shares in the chart"
    )
    rollouts: bool = Field(
        default=True, description="draw the best rollout of each alternative (a detail query)"
    )

    @field_validator("http")
    @classmethod
    def _host_port(cls, value: str) -> str:
        parse_http(value)
        return value


class ViewerNode(Service):
    """Serves the live view of ``robot`` (see the module docstring).

    Attributes:
        updates: scene updates sent; queries: controller states received;
        url: the page's address once started.
    """

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        options: ViewerOptions | None = None,
        *,
        robot: str = "robot0",
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        super().__init__(
            bus, "viewer", robot=robot, service_id=service_id,
            health_period=health_period, owns_bus=owns_bus,
        )  # fmt: skip
        self.options = options or ViewerOptions()
        self.scenario = scenario
        self.host, self.port = parse_http(self.options.http)
        self.scene = ViewScene(scenario)
        self.roller = TraceRoller(scenario)
        self.palette = Palette()
        self._lock = threading.Lock()
        self._state: State | None = None
        self._plan: Plan | None = None
        self._cs: ControllerState | None = None
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []
        self._history: deque[tuple[float, dict[str, float]]] = deque()
        self._episode: int | None = None
        self._chart: Any = None
        self._chart_keys: tuple[str, ...] = ()
        self._lines: dict[str, Any] = {}
        self.server: Any = None
        self.updates = 0
        self.queries = 0
        self.last_sim_time = 0.0
        self.url = ""

    # -- lifecycle ------------------------------------------------------------------
    def setup(self) -> None:
        """The page's server and scene, the subscriptions, the update threads."""
        import viser

        label = f"m3p2i {self.scenario.name} {self.keys.robot}"
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner: we log
            server = viser.ViserServer(host=self.host, port=self.port, verbose=False,
                                       label=label)  # fmt: skip
        # read-only and local: a page may ask the server for a public share link (a
        # tunnel through viser's relay); this one never opens one
        server.request_share_url = _no_share  # type: ignore[method-assign]
        self.server = server
        port = int(server.get_port())
        self.url = f"http://{self.host}:{port}/"
        server.gui.configure_theme(show_share_button=False, control_width="large")
        server.scene.set_up_direction("+z")
        self._camera(server)
        server.scene.add_light_directional("/sun", intensity=1.5, wxyz=(0.88, 0.28, -0.36, 0.1))
        from .scene import MjViserScene  # here: trimesh takes a second or two to import

        self.mj = MjViserScene(server, self.scene.model, self.scene.data)
        self._text = server.gui.add_markdown("waiting for the first State ...")
        self._shares = server.gui.add_markdown("")
        self.bus.subscribe(self.keys.state_paced, State, self._on_state, latest_only=True)
        self.bus.subscribe(self.keys.plan, Plan, self._on_plan, latest_only=True)
        for name, target in (("viewer:scene", self._scene_loop),
                             ("viewer:controller", self._controller_loop)):  # fmt: skip
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self.log.info("live view on %s", self.url)

    def teardown(self) -> None:
        self._wake.set()
        for t in self._threads:
            t.join(timeout=3.0)
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()

    def _camera(self, server: Any) -> None:
        cam = self.scene.view.camera
        az, el = math.radians(cam.azimuth), math.radians(cam.elevation)
        forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                            math.sin(el)])  # fmt: skip
        look = np.asarray(cam.lookat, dtype=np.float64)
        # three.js' default field of view (75 degrees) is wider than MuJoCo's (45)
        server.initial_camera.position = tuple(look - 0.75 * cam.distance * forward)
        server.initial_camera.look_at = tuple(look)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    # -- inputs ---------------------------------------------------------------------
    def _on_state(self, state: State) -> None:
        problem = state_problem(self.scenario, state)
        if problem is not None:
            self.reject(self.keys.state_paced, problem)
            return
        with self._lock:
            self._state = state
        self._wake.set()

    def _on_plan(self, plan: Plan) -> None:
        with self._lock:
            self._plan = plan

    def _controller_loop(self) -> None:
        period = 1.0 / self.options.controller_rate
        request = InfoRequest(detail=self.options.rollouts)
        while not self.stop_event.wait(period):
            if self._state is None:
                continue
            try:
                cs = self.bus.get_one(
                    self.keys.controller_state, request, ControllerState, timeout=1.0
                )
            except NoReplyError:
                continue
            with self._lock:
                self._cs = cs
            self.queries += 1

    # -- the page -------------------------------------------------------------------
    def _scene_loop(self) -> None:
        period = 1.0 / self.options.rate
        next_at = time.monotonic()
        while not self.stop_event.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            if self.stop_event.is_set():
                return
            delay = next_at - time.monotonic()
            if delay > 0 and self.stop_event.wait(delay):
                return
            next_at = time.monotonic() + period
            with self._lock:
                state, cs, plan = self._state, self._cs, self._plan
            if state is None:
                continue
            try:
                self._update(state, cs, plan)
            except Exception as exc:  # the page must not take the node down
                self.log.exception("view update failed: %s", exc)

    def _update(self, state: State, cs: ControllerState | None, plan: Plan | None) -> None:
        server = self.server
        if state.episode != self._episode:
            self._episode = state.episode
            self._history.clear()
        if cs is not None and cs.episode != state.episode:
            cs = None
        self.scene.pose(state)
        specs = specs_of(cs.alternatives) if cs is not None else []
        self.palette.see(specs)
        with server.atomic():
            self.mj.update(self.scene.data)
            self._traces(state, cs)
        shares: dict[str, float] = {}
        if cs is not None:
            shares = {s.key: float(w) for s, w in zip(specs, cs.weight_shares, strict=False)}
        if cs is not None and (not self._history or self._history[-1][0] < cs.sim_time):
            self._history.append((cs.sim_time, shares))
        while self._history and self._history[0][0] < state.sim_time - self.options.history:
            self._history.popleft()
        self._text.content = self._status(state, cs, plan)
        self._shares.content = self._share_lines(specs, shares)
        self._chart_update()
        self.updates += 1
        self.last_sim_time = state.sim_time

    def _traces(self, state: State, cs: ControllerState | None) -> None:
        """The best rollout of each alternative, as the controller rolled it out."""
        paths: dict[str, np.ndarray] = {}
        if cs is not None and cs.best:
            paths = self.roller.along(state, {b.key: b.qpos for b in cs.best})
        drawn: dict[str, Any] = {}
        for i, (key, path) in enumerate(paths.items()):
            colour = self.palette.colour(key)
            for j, line in enumerate(path):
                if len(line) < 2:
                    continue
                name = f"/rollouts/{i}_{j}"
                segs = np.stack([line[:-1], line[1:]], axis=1).astype(np.float32)
                drawn[name] = self.server.scene.add_line_segments(
                    name, points=segs, colors=colour, thickness=4.0 if j == 0 else 2.5,
                    thickness_units="screen",
                )  # fmt: skip
        for name, handle in self._lines.items():
            if name not in drawn:
                handle.remove()
        self._lines = drawn

    def _status(self, state: State, cs: ControllerState | None, plan: Plan | None) -> str:
        rate = f"{cs.rate_hz:.1f} Hz" if cs is not None else "-"
        if plan is not None and plan.status == "action":
            labels = self.palette_labels(specs_of(plan.alternatives))
            plan_text = ", ".join(labels)
        else:
            plan_text = plan.status if plan is not None else "-"
        line = self.scenario.status(state)
        return (
            f"**t = {state.sim_time:.2f} s** · episode {state.episode}  \n"
            f"plan: **{plan_text}**  \ncontroller: **{rate}**  \n{line}"
        )

    def palette_labels(self, specs: list[Any]) -> list[str]:
        self.palette.see(specs)
        out: list[str] = []
        for s in specs:
            label = self.palette.label(s.key)
            if label not in out:
                out.append(label)
        return out

    def _share_lines(self, specs: list[Any], shares: dict[str, float]) -> str:
        rows = []
        for s in specs:
            r, g, b = self.palette.colour(s.key)
            share = shares.get(s.key, 0.0)
            bar = "█" * int(round(20 * share)) + "░" * (20 - int(round(20 * share)))
            rows.append(
                f'<span style="color:rgb({r},{g},{b})">■ {self.palette.label(s.key)}</span> '
                f"`{bar}` {share:.2f}"
            )
        return "  \n".join(rows)

    def _chart_update(self) -> None:
        if not self._history:
            return
        keys = tuple(self.palette.keys)
        t = np.array([h[0] for h in self._history], dtype=np.float64)
        ys = [np.array([h[1].get(k, 0.0) for h in self._history]) for k in keys]
        if keys != self._chart_keys or self._chart is None:
            if self._chart is not None:
                self._chart.remove()
            import viser.uplot as up

            series: list[Any] = [up.Series(label="sim time (s)")]
            for k in keys:
                r, g, b = self.palette.colour(k)
                series.append(up.Series(label=self.palette.label(k), stroke=f"rgb({r},{g},{b})",
                                        width=2))  # fmt: skip
            self._chart = self.server.gui.add_uplot(
                data=(t, *ys), series=tuple(series), title="weight share",
                scales={"x": up.Scale(time=False), "y": up.Scale(range=(0.0, 1.0))},
                aspect=1.6,
            )  # fmt: skip
            self._chart_keys = keys
        else:
            self._chart.data = (t, *ys)
