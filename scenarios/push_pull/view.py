"""What the renderers draw of push-pull: the world model, posed from a State.

The State's qpos (9,) is the world model's own (robot x, y; the box's free
joint); the moving obstacle (a mocap body) and the goal marker (a site on the
floor) come from the extras ``dyn_pos`` and ``goal``. The best rollouts are
drawn along the robot's and the box's centres; the episode plot draws both
paths on the arena seen from above.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ...schemas.messages import State
from ..addons import Marker, SceneView, ViewCamera
from .config import ArenaConfig
from .model import build_spec

__all__ = ["scene_view"]


class _Pose:
    """Writes a push-pull State into the world model (qpos, obstacle, goal marker)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.mocap = int(model.body_mocapid[model.body("dyn_obstacle").id])
        self.goal = int(model.site("goal").id)

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, state: State) -> None:
        data.qpos[:] = state.qpos
        data.qvel[:] = state.qvel
        data.time = state.sim_time
        dyn = state.extras.get("dyn_pos")
        if dyn is not None:
            data.mocap_pos[self.mocap, :2] = np.asarray(dyn)[:2]
        goal = state.extras.get("goal")
        if goal is not None:
            model.site_pos[self.goal, :2] = np.asarray(goal)[:2]


def scene_view(arena: ArenaConfig) -> SceneView:
    """The arena from above and a little to the south, the whole floor in view."""
    model = build_spec(arena, "world").compile()
    lim = arena.wall_inner
    return SceneView(
        model=model,
        pose=_Pose(model),
        traces=(Marker("site", "robot_center"), Marker("site", "box_center")),
        tracks=(Marker("body", "robot"), Marker("body", "box")),
        camera=ViewCamera((0.0, -0.4, 0.0), 3.0 * lim, azimuth=90.0, elevation=-65.0),
        plane=(0, 1),
        window=((-lim - 0.3, lim + 0.3), (-lim - 0.3, lim + 0.3)),
    )
