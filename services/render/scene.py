"""A scenario's :class:`~m3p2i_aip.scenarios.addons.SceneView` with its own MjData: a State
in, the kinematics run, marker positions and geom poses out (the video, the live view
and the episode plot read the scene through this)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ...core.scenario import Scenario
from ...core.types import Array
from ...scenarios.addons import Marker, SceneView, scene_view_of
from ...schemas.messages import State

__all__ = ["MarkerRef", "ViewScene", "marker_name", "resolve"]


@dataclass(frozen=True)
class MarkerRef:
    """A marker resolved in one model: ``site`` or ``body`` and its id."""

    kind: str
    id: int

    def position(self, data: mujoco.MjData) -> Array:
        """Its world position (3,) m in ``data`` (after the kinematics)."""
        src = data.site_xpos if self.kind == "site" else data.xpos
        return np.array(src[self.id])


def resolve(model: mujoco.MjModel, marker: Marker) -> MarkerRef:
    """``marker`` in ``model``; KeyError naming it if the model has no such site or body."""
    count = model.nsite if marker.kind == "site" else model.nbody
    if isinstance(marker.ref, int):
        if not 0 <= marker.ref < count:
            raise KeyError(f"no {marker.kind} {marker.ref} (the model has {count})")
        return MarkerRef(marker.kind, marker.ref)
    obj = mujoco.mjtObj.mjOBJ_SITE if marker.kind == "site" else mujoco.mjtObj.mjOBJ_BODY
    i = mujoco.mj_name2id(model, obj, marker.ref)
    if i < 0:
        raise KeyError(f"the model has no {marker.kind} {marker.ref!r}")
    return MarkerRef(marker.kind, int(i))


def marker_name(model: mujoco.MjModel, marker: Marker) -> str:
    """A name to show for ``marker`` (its own, or ``body 1``)."""
    if isinstance(marker.ref, str):
        return marker.ref
    ref = resolve(model, marker)
    obj = mujoco.mjtObj.mjOBJ_SITE if ref.kind == "site" else mujoco.mjtObj.mjOBJ_BODY
    return mujoco.mj_id2name(model, obj, ref.id) or f"{ref.kind} {ref.id}"


class ViewScene:
    """The view model of a scenario posed from States (one per renderer: it owns its data)."""

    def __init__(self, scenario: Scenario, view: SceneView | None = None) -> None:
        self.view = view if view is not None else scene_view_of(scenario)
        self.model = self.view.model
        self.data = mujoco.MjData(self.model)
        self.tracks = [resolve(self.model, m) for m in self.view.tracks]
        self.track_names = [marker_name(self.model, m) for m in self.view.tracks]
        mujoco.mj_forward(self.model, self.data)

    def pose(self, state: State) -> None:
        """Write ``state`` into the view and run the kinematics (no dynamics)."""
        self.view.pose(self.model, self.data, state)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def track_points(self) -> Array:
        """Positions (n_tracks, 3) of the view's tracks now."""
        if not self.tracks:
            return np.zeros((0, 3))
        return np.stack([t.position(self.data) for t in self.tracks])
