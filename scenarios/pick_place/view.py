"""What the renderers draw of pick-place: the world model, posed from a State.

The State's qpos (23,) is the world model's own (arm, fingers, both cubes'
free joints); the stick (a mocap body) comes from the extra ``stick_pos``. The
best rollouts are drawn along the grasp point and cube A; the episode plot
draws their paths (and cube B's) seen from the side (y, z): the shelf, the lift over the
table and the descent onto cube B.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from ...schemas.messages import State
from ..addons import Marker, SceneView, ViewCamera
from .arm import EE_SITE, ArmConfig
from .scene import CUBE_A, CUBE_B, STICK, SceneConfig, build_world_model

__all__ = ["scene_view"]


class _Pose:
    """Writes a pick-place State into the world model (qpos and the stick)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.stick = int(model.body(STICK).mocapid[0])

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, state: State) -> None:
        data.qpos[:] = state.qpos
        data.qvel[:] = state.qvel
        data.time = state.sim_time
        stick = state.extras.get("stick_pos")
        if stick is not None:
            data.mocap_pos[self.stick] = np.asarray(stick)[:3]


def scene_view(scene: SceneConfig, arm: ArmConfig | str | Path) -> SceneView:
    """The table from the front-right of the robot, shelf and both cubes in view."""
    model = build_world_model(scene, arm)
    top = scene.table_top
    return SceneView(
        model=model,
        pose=_Pose(model),
        traces=(Marker("site", EE_SITE), Marker("body", CUBE_A)),
        tracks=(Marker("site", EE_SITE), Marker("body", CUBE_A), Marker("body", CUBE_B)),
        camera=ViewCamera((0.0, -0.1, top + 0.12), 2.0, azimuth=150.0, elevation=-30.0),
        plane=(1, 2),
        window=((-0.65, 0.65), (top - 0.05, top + 0.6)),
    )
