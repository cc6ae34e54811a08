"""The scene-view add-on: what the video, the live view and the episode plot draw of a
scenario, and the default view of a scenario without its own."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import mujoco

from ...core.scenario import Scenario
from ...schemas.messages import State

__all__ = ["Marker", "PoseFn", "SceneView", "SceneViewer", "ViewCamera", "copy_qpos",
           "scene_view_of"]  # fmt: skip


@dataclass(frozen=True)
class Marker:
    """A point of a MuJoCo model the renderers follow: a site or a body, by name or id."""

    kind: Literal["site", "body"]
    ref: str | int


@dataclass(frozen=True)
class ViewCamera:
    """A free camera: the point looked at (3,) m, distance m, azimuth and elevation in
    degrees (MuJoCo's ``mjvCamera`` convention)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float = 90.0
    elevation: float = -45.0


#: Writes a State of the scenario into a view model and its data (qpos, mocap bodies,
#: markers such as the goal); the caller runs the kinematics.
PoseFn = Callable[[mujoco.MjModel, mujoco.MjData, State], None]


@dataclass
class SceneView:
    """What the renderers draw of a scenario.

    model: a model of the world to draw (the caller's own copy: ``pose`` may move
    its markers); pose: a State into that model; traces: points of the *rollout*
    model drawn along each alternative's best rollout (the first one the most
    visible); tracks: points of ``model`` whose path the episode plot draws;
    camera: the video's camera; plane: the two world axes (0 x, 1 y, 2 z) of the
    episode plot's trajectory panel; window: that panel's ((lo, hi), (lo, hi)) in m
    (None: the paths and the scene's outlines).
    """

    model: mujoco.MjModel
    pose: PoseFn
    traces: tuple[Marker, ...] = ()
    tracks: tuple[Marker, ...] = ()
    camera: ViewCamera = ViewCamera((0.0, 0.0, 0.0), 3.0)
    plane: tuple[int, int] = (0, 1)
    window: tuple[tuple[float, float], tuple[float, float]] | None = None


@runtime_checkable
class SceneViewer(Protocol):
    """A scenario with its own scene to draw (a world model richer than its rollout model)."""

    def scene_view(self) -> SceneView:
        """A fresh view (its own model)."""
        ...


def copy_qpos(model: mujoco.MjModel, data: mujoco.MjData, state: State) -> None:
    """A State whose qpos is ``model``'s, written into ``data``; ValueError otherwise."""
    if state.qpos.shape != (model.nq,):
        raise ValueError(f"the view model has nq {model.nq}, the State qpos {state.qpos.shape}")
    data.qpos[:] = state.qpos
    data.time = state.sim_time


def scene_view_of(scenario: Scenario) -> SceneView:
    """A fresh view of ``scenario``; without its own, the rollout model drawn at the
    State's qpos (the default world has its joint layout), the first body traced, the
    camera on the model's extent."""
    if isinstance(scenario, SceneViewer):
        return scenario.scene_view()
    model = copy.deepcopy(scenario.rollout_model)
    traces = (Marker("body", 1),) if model.nbody > 1 else ()
    center = tuple(float(x) for x in model.stat.center)
    distance = max(4.0, 3.0 * float(model.stat.extent))
    camera = ViewCamera((center[0], center[1], center[2]), distance, elevation=-60.0)
    return SceneView(model, copy_qpos, traces, traces, camera)
