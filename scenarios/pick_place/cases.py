"""Benchmark cases, start configurations and the moving stick's script.

Cases:
- ``vanilla``: cube A on the table in front of the robot, cube B beside it;
- ``shelf``: cube A on the shelf stand under the plate (a top grasp is
  blocked, a side grasp works);
- ``table``: the vanilla placement, named for the top / side grasp study;
- ``beside-stand``: cube A on the table against the front (-x) face of the
  shelf's stand, where a cube knocked off the stand comes to rest (the side
  grasp's hand does not fit between cube and stand, a vertical hand's wrist
  is in the plate).

A start configuration fixes the arm (home pose, fingers open), both cubes'
poses (seeded jitter in x, y and yaw) and whether the stick moves. Units:
metres, radians, seconds; quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from ...core.types import Array
from ..rotations import yaw_quat
from .arm import ARM_JOINTS, FINGER_JOINTS, FINGER_RANGE, HOME_Q
from .scene import CUBE_A, CUBE_B, STICK, SceneConfig

Case = Literal["vanilla", "shelf", "table", "beside-stand"]
CASES: tuple[str, ...] = ("vanilla", "shelf", "table", "beside-stand")


@dataclass(frozen=True)
class StartConfig:
    """One start state of the scene.

    arm_q: (7,) arm joint angles (rad); fingers: (2,) finger openings (m);
    cube_a / cube_b: (7,) free-joint qpos, position (3,) then quaternion (4,);
    stick_moving: whether the stick crosses the workspace (``stick_state``) or stays parked;
    seed: the episode's seed (the cubes' jitter; the reactive hand draws from it too).
    """

    case: str
    arm_q: Array
    fingers: Array
    cube_a: Array
    cube_b: Array
    stick_moving: bool
    seed: int = 0


def start_configuration(
    case: str = "vanilla",
    seed: int | None = None,
    cfg: SceneConfig | None = None,
    stick_moving: bool = False,
) -> StartConfig:
    """The start state of ``case``; ``seed`` adds bounded uniform jitter to the cubes.

    ``seed=None`` gives the nominal placement. Jitter: x, y within
    ``cfg.jitter_xy`` (``cfg.shelf_jitter_xy`` for a cube on the shelf) and
    yaw within ``cfg.jitter_yaw``; beside the stand the seed draws cube A's
    place along the stand's front face (``beside_stand``). Raises
    ``ValueError`` for unknown cases.
    """
    if case not in CASES:
        raise ValueError(f"unknown pick-place case {case!r}; known: {', '.join(CASES)}")
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng(seed) if seed is not None else None

    def jitter(bound: float) -> tuple[float, float, float]:
        if rng is None:
            return 0.0, 0.0, 0.0
        dx, dy = rng.uniform(-bound, bound, 2)
        return float(dx), float(dy), float(rng.uniform(-cfg.jitter_yaw, cfg.jitter_yaw))

    if case == "shelf":
        ax, ay = cfg.shelf_xy
        az = cfg.shelf_cube_z
        ja = jitter(cfg.shelf_jitter_xy)
    elif case == "beside-stand":
        ax, ay, yaw = beside_stand(cfg, rng)
        az = cfg.table_cube_z
        ja = (0.0, 0.0, yaw)
    else:
        ax, ay = cfg.cube_a_xy
        az = cfg.table_cube_z
        ja = jitter(cfg.jitter_xy)
    jb = jitter(cfg.jitter_xy)
    bx, by = cfg.cube_b_xy
    cube_a = np.concatenate([[ax + ja[0], ay + ja[1], az], yaw_quat(ja[2])])
    cube_b = np.concatenate([[bx + jb[0], by + jb[1], cfg.table_cube_z], yaw_quat(jb[2])])
    return StartConfig(
        case=case,
        arm_q=np.array(HOME_Q, dtype=float),
        fingers=np.full(2, FINGER_RANGE[1]),
        cube_a=cube_a,
        cube_b=cube_b,
        stick_moving=stick_moving,
    )


def beside_stand(cfg: SceneConfig, rng: np.random.Generator | None = None) -> tuple[float, ...]:
    """Cube A's (x, y, yaw) on the table against the stand's front (-x) face, its nearest
    edge ``cfg.beside_stand_gap`` m from it: at ``cfg.beside_stand_dy`` along the face
    with yaw 0, or with ``rng`` anywhere along it that keeps the cube's face against the
    stand's (|dy| up to the stand's half width less the cube's) with yaw within
    ``cfg.jitter_yaw``."""
    sx, sy = cfg.shelf_xy
    half_x, half_y = cfg.shelf_size[0] / 2, cfg.shelf_size[1] / 2
    dy, yaw = cfg.beside_stand_dy, 0.0
    if rng is not None:
        span = half_y - cfg.cube_half
        dy = float(rng.uniform(-span, span))
        yaw = float(rng.uniform(-cfg.jitter_yaw, cfg.jitter_yaw))
    reach = cfg.cube_half * (abs(np.cos(yaw)) + abs(np.sin(yaw)))
    return float(sx - half_x - cfg.beside_stand_gap - reach), float(sy + dy), yaw


def stick_state(
    t: float, cfg: SceneConfig | None = None, moving: bool = True
) -> tuple[Array, Array]:
    """The stick's centre position (3,) (m) and velocity (3,) (m/s) at time ``t`` (s).

    Moving: ``cfg.stick_crossings`` legs across ``cfg.stick_y_range`` at
    ``cfg.stick_speed``, starting at the low end towards +y (a triangle wave),
    then at rest where the last leg ended. Parked: at ``cfg.stick_parked_y``
    with zero velocity.
    """
    cfg = cfg or SceneConfig()
    pos = np.array([cfg.stick_x, cfg.stick_parked_y, cfg.stick_height])
    vel = np.zeros(3)
    lo, hi = cfg.stick_y_range
    span = hi - lo
    if not moving or cfg.stick_speed == 0.0 or span <= 0.0:
        return pos, vel
    s = cfg.stick_speed * t
    legs = cfg.stick_crossings
    if s >= legs * span:
        pos[1] = hi if legs % 2 else lo
        return pos, vel
    s %= 2 * span
    if s <= span:
        pos[1], vel[1] = lo + s, cfg.stick_speed
    else:
        pos[1], vel[1] = hi - (s - span), -cfg.stick_speed
    return pos, vel


def move_stick(
    model: mujoco.MjModel, data: mujoco.MjData, cfg: SceneConfig | None = None, moving: bool = True
) -> tuple[Array, Array]:
    """Set the stick's mocap pose for ``data.time``; return its (position, velocity)."""
    pos, vel = stick_state(float(data.time), cfg, moving)
    mocap = int(model.body(STICK).mocapid[0])
    data.mocap_pos[mocap] = pos
    return pos, vel


def apply_start(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    start: StartConfig,
    cfg: SceneConfig | None = None,
) -> None:
    """Reset ``data`` and write ``start`` into it (qpos, zero velocities, stick pose, forward)."""
    mujoco.mj_resetData(model, data)
    for name, q in zip(ARM_JOINTS, start.arm_q, strict=True):
        data.qpos[model.joint(name).qposadr[0]] = q
    for name, q in zip(FINGER_JOINTS, start.fingers, strict=True):
        data.qpos[model.joint(name).qposadr[0]] = q
    for body, qpos in ((CUBE_A, start.cube_a), (CUBE_B, start.cube_b)):
        adr = int(model.joint(f"{body}_joint").qposadr[0])
        data.qpos[adr : adr + 7] = qpos
    move_stick(model, data, cfg, start.stick_moving)
    mujoco.mj_forward(model, data)
