"""One video frame of a scenario: MuJoCo's offscreen renderer (OSMesa when headless) with
the best rollout of each alternative drawn in its colour and the plan, the weight shares
and the sim time written on the frame.

The scene is the scenario's :class:`~m3p2i_aip.scenarios.addons.SceneView` posed from a
State; the rollouts are capsule segments added to MuJoCo's scene (their radius a
fixed fraction of the camera distance, so they read the same in an 8 m arena and
over a table); the text is drawn with Pillow's bundled font. Units: metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from ...core.scenario import Scenario
from ...core.types import Array
from ...schemas.messages import State
from .labels import RGB
from .scene import ViewScene

__all__ = ["Bar", "FrameRenderer", "Overlay", "RenderingUnavailableError", "Trace",
           "check_rendering"]  # fmt: skip


class RenderingUnavailableError(RuntimeError):
    """MuJoCo cannot make an OpenGL context in this process (the message says what to do)."""


_HOWTO = (
    "MuJoCo could not make an OpenGL context ({}); without a display it renders through "
    "OSMesa: install Debian's libosmesa6 and set MUJOCO_GL=osmesa before mujoco is imported "
    "(the m3p2i command sets it when there is no DISPLAY)"
)


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:
        # PyOpenGL's errors (NullFunctionError without libOSMesa) derive from Exception
        # only: what MuJoCo's GL contexts raise is an ImportError, a FatalError, a
        # RuntimeError or one of them
        gl_error = type(exc).__module__.startswith("OpenGL")
        if not (gl_error or isinstance(exc, ImportError | mujoco.FatalError | RuntimeError)):
            raise
        raise RenderingUnavailableError(_HOWTO.format(str(exc).splitlines()[0])) from None


def check_rendering() -> None:
    """:class:`RenderingUnavailableError` unless this process can render a frame."""
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    _renderer(model, 32, 32).close()


Image8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class Trace:
    """One alternative's best rollout: its colour and the path of each trace marker
    (n_markers, T + 1, 3) m (the first marker drawn thickest)."""

    colour: RGB
    path: Array


@dataclass(frozen=True)
class Bar:
    """One alternative's weight share (0..1) on the frame."""

    label: str
    colour: RGB
    share: float


@dataclass(frozen=True)
class Overlay:
    """The text of a frame: sim time (s), the plan's labels, the shares, the rate (Hz)."""

    sim_time: float
    plan: Sequence[str] = ()
    bars: Sequence[Bar] = ()
    rate_hz: float | None = None
    note: str = ""


class FrameRenderer:
    """Renders States of one scenario to RGB frames (H, W, 3) uint8."""

    def __init__(self, scenario: Scenario, width: int = 640, height: int = 480) -> None:
        if width < 16 or height < 16:
            raise ValueError(f"frame size {width}x{height} is too small")
        self.scene = ViewScene(scenario)
        model = self.scene.model
        vis = model.vis
        vis.global_.offwidth = max(int(vis.global_.offwidth), width)
        vis.global_.offheight = max(int(vis.global_.offheight), height)
        vis.headlight.ambient[:] = (0.35, 0.35, 0.35)
        vis.headlight.diffuse[:] = (0.65, 0.65, 0.65)
        self.width, self.height = width, height
        self.renderer = _renderer(model, height, width)
        self.option = mujoco.MjvOption()
        self.option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = 0
        cam = self.scene.view.camera
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = cam.lookat
        self.camera.distance = cam.distance
        self.camera.azimuth = cam.azimuth
        self.camera.elevation = cam.elevation
        self.line_px = max(2.0, height / 120)
        size = max(11, height // 34)
        self.font = ImageFont.load_default(size=size)
        self.small = ImageFont.load_default(size=max(10, int(size * 0.85)))
        self.line = int(size * 1.35)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, state: State, traces: Sequence[Trace] = (), overlay: Overlay | None = None
               ) -> Image8:  # fmt: skip
        """The frame of ``state`` with ``traces`` and ``overlay`` drawn on it."""
        self.scene.pose(state)
        self.renderer.update_scene(self.scene.data, self.camera, self.option)
        for trace in traces:
            self._add_trace(trace)
        pixels: Image8 = self.renderer.render()
        if overlay is None:
            return pixels
        return self._draw(pixels, overlay)

    # -- rollouts ---------------------------------------------------------------------
    def _add_trace(self, trace: Trace) -> None:
        scn = self.renderer.scene
        rgba = np.array([*(c / 255 for c in trace.colour), 0.9], dtype=np.float32)
        for i, path in enumerate(np.asarray(trace.path)):
            width = self.line_px * (1.0 if i == 0 else 0.6)
            for a, b in zip(path[:-1], path[1:], strict=True):
                if scn.ngeom >= scn.maxgeom:
                    return
                if not (np.isfinite(a).all() and np.isfinite(b).all()):
                    continue
                if float(np.linalg.norm(b - a)) < 1e-6:
                    continue
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(
                    g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                    np.eye(3).reshape(-1), rgba,
                )  # fmt: skip
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)
                scn.ngeom += 1

    # -- text ---------------------------------------------------------------------------
    def _draw(self, pixels: Image8, ov: Overlay) -> Image8:
        img = Image.fromarray(pixels)
        draw = ImageDraw.Draw(img, "RGBA")
        pad, line = 6, self.line
        rows = 2 + len(ov.bars) + (1 if ov.note else 0)
        bar_w = max(60, self.width // 6)
        label_w = max((draw.textlength(b.label, font=self.font) for b in ov.bars), default=0)
        plan = "plan: " + (", ".join(ov.plan) if ov.plan else "-")
        width = max(
            draw.textlength(plan, font=self.font),
            label_w + bar_w + draw.textlength(" 0.00", font=self.font) + line + 8,
        )
        draw.rectangle((0, 0, width + 2 * pad, rows * line + 2 * pad), fill=(255, 255, 255, 200))
        y = pad
        head = f"t = {ov.sim_time:6.2f} s"
        if ov.rate_hz is not None:
            head += f"   controller {ov.rate_hz:4.1f} Hz"
        draw.text((pad, y), head, fill=(0, 0, 0), font=self.font)
        y += line
        draw.text((pad, y), plan, fill=(0, 0, 0), font=self.font)
        y += line
        for bar in ov.bars:
            x = pad
            box = line - 6
            draw.rectangle((x, y + 3, x + box, y + 3 + box), fill=bar.colour)
            x += line
            draw.text((x, y), bar.label, fill=(0, 0, 0), font=self.font)
            x += int(label_w) + 6
            share = float(np.clip(bar.share, 0.0, 1.0)) if np.isfinite(bar.share) else 0.0
            draw.rectangle((x, y + 4, x + bar_w, y + line - 4), outline=(90, 90, 90))
            draw.rectangle((x, y + 4, x + int(bar_w * share), y + line - 4), fill=bar.colour)
            draw.text((x + bar_w + 4, y), f"{share:.2f}", fill=(0, 0, 0), font=self.font)
            y += line
        if ov.note:
            draw.text((pad, y), ov.note, fill=(60, 60, 60), font=self.small)
        return np.asarray(img, dtype=np.uint8)
