"""Push-pull's world as a :class:`~m3p2i_aip.scenarios.addons.WorldFile` (``m3p2i export world``).

The world model (:func:`.model.build_mjcf`, variant ``world``, with the
episode's goal marker) and the start of the episode, with the moving obstacle
parked where it starts, still: a bridge that steps the model with
``mj_step`` alone then steps the same world as :class:`.world.PushPullWorld`
does (whose only extra is moving that obstacle and counting its contacts).

The States such a bridge publishes: qpos (9,), qvel (8,) from the model;
extras ``goal`` (2,), ``dyn_pos`` (2,), ``dyn_vel`` (2,) (zero) constant,
``robot_pos`` = qpos[0:2] and ``box_pose`` = qpos[2:9]; ``contacts`` is left
out (no contact with a still obstacle is counted).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..addons import WorldFile
from .cases import Start
from .config import ArenaConfig
from .model import build_mjcf
from .world import PushPullWorld

__all__ = ["world_file"]


def world_file(cfg: ArenaConfig, start: Start) -> WorldFile:
    """The world of ``start`` (validated) with the moving obstacle parked, still."""
    still = replace(start, dyn_speed=0.0)
    world = PushPullWorld(cfg, still)
    qpos, qvel, extras, _ = world.read()
    data = world.data
    return WorldFile(
        mjcf=build_mjcf(cfg, "world", goal=start.goal),
        qpos=qpos,
        qvel=qvel,
        mocap_pos=np.array(data.mocap_pos),
        mocap_quat=np.array(data.mocap_quat),
        ctrl_hold=np.zeros(world.model.nu),
        constants={"goal": extras["goal"], "dyn_pos": extras["dyn_pos"], "dyn_vel": np.zeros(2)},
        qpos_extras={"robot_pos": (0, 2), "box_pose": (2, 9)},
        notes=("the moving obstacle is parked at its start, still",),
    )
