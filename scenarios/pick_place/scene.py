"""The pick-place scene: a Panda on a table, two cubes, a shelf with a plate, a moving stick.

Built with ``mujoco.MjSpec`` on top of an arm spec (the built-in Panda of
``arm.py`` or any compatible MJCF loaded by path). Two variants share one
state layout (same joints, same qpos / qvel order):

- ``world``: the faithful model (fine timestep, every contact pair, default
  solver) that the bridge steps;
- ``rollout``: the controller's model, coarser and lean: a larger timestep,
  no contacts for the arm links below the hand nor for the stick (the
  collision cost handles both; the stick is a mocap body that stays where the
  initial state put it during a rollout), cube B held in place by heavy
  damping on its free joint instead of resting on the table (it is the
  target, nothing should move it), cube A with condim 3 (the finger contacts
  keep torsional friction) and few solver iterations. Pyramidal friction
  cones in both: with elliptic cones and few iterations the rollout model
  let a held cube slide out of the fingers.

World frame: table centred at the origin, its top at ``table_top`` (z up),
the robot base near the table's -x edge facing +x. Units: metres, radians,
kg, seconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .arm import (
    EE_SITE,
    FINGERTIP_SITES,
    ArmConfig,
    build_arm_spec,
    load_arm_spec,
)

Variant = Literal["world", "rollout"]

CUBE_A = "cube_a"
CUBE_B = "cube_b"
STICK = "stick"

# Sensor names every pick-place model exposes (read them through SensorLayout).
SENSOR_EE_POS = "ee_pos"
SENSOR_EE_QUAT = "ee_quat"
SENSOR_EE_ZAXIS = "ee_zaxis"
SENSOR_FINGER_LEFT_POS = "fingertip_left_pos"
SENSOR_FINGER_RIGHT_POS = "fingertip_right_pos"
SENSOR_CUBE_A_POS = "cube_a_pos"
SENSOR_CUBE_A_QUAT = "cube_a_quat"
SENSOR_CUBE_B_POS = "cube_b_pos"
SENSOR_CUBE_B_QUAT = "cube_b_quat"
SENSOR_STICK_POS = "stick_pos"
# Origins of the bodies that carry arm joints 4, 5 and 7 (elbow, wrist, flange): with the
# grasp point they trace the arm's polyline from the elbow to the hand for the collision
# cost. Found by joint name, so a loaded arm MJCF gets them too.
ARM_POINT_JOINTS: tuple[str, ...] = ("joint4", "joint5", "joint7")
SENSOR_ARM_POINTS: tuple[str, ...] = ("arm_elbow_pos", "arm_wrist_pos", "arm_flange_pos")
SENSOR_NAMES: tuple[str, ...] = (
    SENSOR_EE_POS,
    SENSOR_EE_QUAT,
    SENSOR_EE_ZAXIS,
    SENSOR_FINGER_LEFT_POS,
    SENSOR_FINGER_RIGHT_POS,
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
    SENSOR_STICK_POS,
    *SENSOR_ARM_POINTS,
)

# Collision bits: the robot (contype 2, conaffinity 1) touches the rest of the
# scene (1, 1) but not itself.
_ROBOT_BITS = (2, 1)
_SCENE_BITS = (1, 1)
_NO_CONTACT = (0, 0)


class SceneConfig(BaseModel):
    """Dimensions and physics of the pick-place scene.

    Positions are world (x, y) or (x, y, z) in metres. ``shelf_xy`` is the
    centre of the stand; cube A sits on it in the shelf case, with the plate
    ``plate_clearance`` above the cube's top (a top grasp does not fit: link
    7 of a vertical hand hits the plate; a side grasp tilted 60 degrees from
    the vertical does, see ``shelf_geometry``). The stick is a horizontal capsule
    along world x at ``stick_height`` that crosses the workspace in y from
    ``stick_y_range[0]`` to ``[1]`` at ``stick_speed`` (``stick_crossings``
    legs back and forth, then it rests where the last leg ended).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    table_size: tuple[float, float] = (1.2, 1.2)
    table_top: float = Field(default=1.0, gt=0)
    table_thickness: float = Field(default=0.05, gt=0)
    base_xy: tuple[float, float] = (-0.5, 0.0)
    base_yaw: float = 0.0
    cube_edge: float = Field(default=0.05, gt=0)
    cube_mass: float = Field(default=0.1, gt=0)
    cube_friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    cube_a_xy: tuple[float, float] = (0.0, -0.05)
    cube_b_xy: tuple[float, float] = (0.0, 0.2)
    shelf_xy: tuple[float, float] = (0.0, -0.4)
    shelf_size: tuple[float, float] = (0.14, 0.16)
    shelf_height: float = Field(default=0.1, gt=0, description="stand top above the table, m")
    plate_clearance: float = Field(
        default=0.12,
        gt=0,
        description="cube top to plate, m (a vertical hand hits it, a 60-degree hand fits)",
    )
    plate_thickness: float = Field(default=0.01, gt=0)
    post_thickness: float = Field(default=0.02, gt=0)
    stick_radius: float = Field(default=0.015, gt=0)
    stick_half_length: float = Field(default=0.25, gt=0)
    stick_height: float = Field(default=1.3, gt=0)
    stick_x: float = 0.0
    stick_y_range: tuple[float, float] = (-0.45, 0.9)
    stick_crossings: int = Field(default=1, ge=0, description="legs across stick_y_range")
    stick_speed: float = Field(default=0.1, ge=0, description="m/s along y")
    stick_parked_y: float = Field(default=0.9, description="y of the stick when it is idle")
    jitter_xy: float = Field(default=0.02, ge=0, description="seeded cube xy jitter bound, m")
    jitter_yaw: float = Field(default=0.2, ge=0, description="seeded cube yaw jitter bound, rad")
    shelf_jitter_xy: float = Field(default=0.01, ge=0)
    beside_stand_dy: float = Field(
        default=-0.044,
        description="beside-stand: cube A's y off the stand's centre along its front face, m (where"
        " the pick knocked it in realtime shelf seed 8); a seed draws it along the face",
    )
    beside_stand_gap: float = Field(
        default=0.002, ge=0, description="beside-stand: cube A's nearest edge to the stand, m"
    )
    world_timestep: float = Field(default=0.002, gt=0)
    rollout_timestep: float = Field(default=0.01, gt=0)
    world_iterations: int = Field(default=50, gt=0)
    rollout_iterations: int = Field(default=4, gt=0)
    rollout_ls_iterations: int = Field(default=6, gt=0)
    rollout_cube_b_damping: float = Field(
        default=1000.0, ge=0, description="cube B free-joint damping in the rollout model, N s/m"
    )

    @property
    def cube_half(self) -> float:
        """Half the cube edge (m)."""
        return self.cube_edge / 2

    @property
    def shelf_cube_z(self) -> float:
        """Cube centre height when it rests on the shelf stand (m)."""
        return self.table_top + self.shelf_height + self.cube_half

    @property
    def table_cube_z(self) -> float:
        """Cube centre height when it rests on the table (m)."""
        return self.table_top + self.cube_half

    @property
    def base_quat(self) -> tuple[float, float, float, float]:
        """The robot base orientation (w, x, y, z): a yaw about world z."""
        return (math.cos(self.base_yaw / 2), 0.0, 0.0, math.sin(self.base_yaw / 2))


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> list[float]:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return [float(x) for x in out]


def _place_arm(spec: mujoco.MjSpec, pos: tuple[float, ...], quat: tuple[float, ...]) -> None:
    """Move every top-level body of an arm spec by the rigid transform (pos, quat)."""
    body = spec.worldbody.first_body()
    while body is not None:
        p = np.zeros(3)
        mujoco.mju_rotVecQuat(p, np.asarray(body.pos, float), np.asarray(quat, float))
        body.pos = [float(x) for x in p + np.asarray(pos, float)]
        body.quat = _quat_mul(quat, tuple(body.quat))
        body = spec.worldbody.next_body(body)


def _subtree(body: mujoco.MjsBody) -> set[str]:
    names = {body.name}
    for child in body.bodies:
        names |= _subtree(child)
    return names


def _arm_spec(cfg: SceneConfig, arm: ArmConfig | str | Path | None) -> mujoco.MjSpec:
    pos = (cfg.base_xy[0], cfg.base_xy[1], cfg.table_top)
    if arm is None or isinstance(arm, ArmConfig):
        arm_cfg = (arm or ArmConfig()).model_copy(
            update={"base_pos": pos, "base_quat": cfg.base_quat}
        )
        return build_arm_spec(arm_cfg)
    spec = load_arm_spec(arm)
    _place_arm(spec, pos, cfg.base_quat)
    return spec


def _set_bits(geom: mujoco.MjsGeom, bits: tuple[int, int]) -> None:
    geom.contype, geom.conaffinity = bits


def _classify_robot_geoms(spec: mujoco.MjSpec, variant: Variant) -> None:
    """Robot geoms: no self-collision; in the rollout model only the hand and fingers collide."""
    hand = spec.site(EE_SITE).parent
    gripper = _subtree(hand)
    for geom in spec.geoms:
        if geom.contype == 0 and geom.conaffinity == 0:
            continue  # visual only
        keep = variant == "world" or geom.parent.name in gripper
        _set_bits(geom, _ROBOT_BITS if keep else _NO_CONTACT)


def _box(
    body: mujoco.MjsBody,
    name: str,
    half: tuple[float, float, float],
    pos: tuple[float, float, float],
    rgba: tuple[float, float, float, float],
    bits: tuple[int, int] = _SCENE_BITS,
) -> mujoco.MjsGeom:
    g = body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        rgba=list(rgba),
    )
    _set_bits(g, bits)
    return g


#: The shelf's geoms above its stand, which the arm must clear.
SHELF_OBSTACLE_GEOMS: tuple[str, ...] = ("shelf_plate", "shelf_post")
#: The whole shelf, stand included: what a planned grasp's hand must clear (a cube resting
#: on the table against the stand leaves no room for a finger or the hand on that side).
SHELF_GEOMS: tuple[str, ...] = ("shelf_stand", *SHELF_OBSTACLE_GEOMS)


def robot_geoms(model: mujoco.MjModel) -> list[int]:
    """Ids of the robot's collision geoms (links, hand and fingers), whatever their contact
    bits in this model variant."""
    robot = {"hand", "finger_left", "finger_right"}
    out = []
    for g in range(model.ngeom):
        body = model.body(int(model.geom_bodyid[g])).name
        visual = int(model.geom_group[g]) >= 2 and model.geom_contype[g] == 0
        if (body.startswith("link") or body in robot) and not visual:
            out.append(g)
    return out


def _add_static(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    wb = spec.worldbody
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3.0, 3.0, 0.1],
        rgba=[0.5, 0.55, 0.6, 1],
    )
    tx, ty = cfg.table_size[0] / 2, cfg.table_size[1] / 2
    th = cfg.table_thickness / 2
    _box(wb, "table", (tx, ty, th), (0.0, 0.0, cfg.table_top - th), (0.6, 0.45, 0.3, 1.0))
    leg_h = (cfg.table_top - cfg.table_thickness) / 2
    for i, (lx, ly) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _box(
            wb,
            f"table_leg{i}",
            (0.03, 0.03, leg_h),
            (lx * (tx - 0.05), ly * (ty - 0.05), leg_h),
            (0.4, 0.3, 0.2, 1.0),
            _NO_CONTACT,
        )
    for name, (centre, half) in shelf_geometry(cfg).items():
        rgba = (0.8, 0.2, 0.2, 0.6) if name == "shelf_plate" else (0.35, 0.35, 0.4, 1.0)
        _box(wb, name, half, centre, rgba)


def shelf_geometry(
    cfg: SceneConfig,
) -> dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The shelf's boxes by geom name: (centre (3,), half extents (3,)), metres.

    The stand under cube A's place, the plate ``plate_clearance`` above the
    cube's top with the stand's footprint, and a post along the stand's -y
    edge (the side away from the robot's centre line) holding the plate: the
    front (-x), the +y side and the back stay open for a hand.
    """
    sx, sy = cfg.shelf_xy
    hx, hy = cfg.shelf_size[0] / 2, cfg.shelf_size[1] / 2
    hs = cfg.shelf_height / 2
    plate_z = cfg.shelf_cube_z + cfg.cube_half + cfg.plate_clearance + cfg.plate_thickness / 2
    post_h = (plate_z - cfg.table_top - cfg.shelf_height) / 2
    pt = cfg.post_thickness / 2
    return {
        "shelf_stand": ((sx, sy, cfg.table_top + hs), (hx, hy, hs)),
        "shelf_plate": ((sx, sy, plate_z), (hx, hy, cfg.plate_thickness / 2)),
        "shelf_post": (
            (sx, sy - hy + pt, cfg.table_top + cfg.shelf_height + post_h),
            (hx, pt, post_h),
        ),
    }


def _add_cube(
    spec: mujoco.MjSpec, cfg: SceneConfig, name: str, xy: tuple[float, float], variant: Variant
) -> None:
    body = spec.worldbody.add_body(name=name, pos=[xy[0], xy[1], cfg.table_cube_z])
    joint = body.add_freejoint(name=f"{name}_joint")
    h = cfg.cube_half
    rgba = (0.85, 0.15, 0.15, 1.0) if name == CUBE_A else (0.15, 0.7, 0.2, 1.0)
    g = _box(body, f"{name}_geom", (h, h, h), (0.0, 0.0, 0.0), rgba)
    g.mass = cfg.cube_mass
    g.friction = list(cfg.cube_friction)
    g.condim = 4
    if variant == "rollout":
        if name == CUBE_B:
            spec.add_exclude(bodyname1="world", bodyname2=name)
            joint.damping = [cfg.rollout_cube_b_damping, 0.0, 0.0]
        else:
            g.condim = 3
    body.add_site(name=f"{name}_site", size=[0.005, 0.005, 0.005], group=3)


def _add_stick(spec: mujoco.MjSpec, cfg: SceneConfig, variant: Variant) -> None:
    body = spec.worldbody.add_body(
        name=STICK, pos=[cfg.stick_x, cfg.stick_parked_y, cfg.stick_height], mocap=True
    )
    g = body.add_geom(
        name="stick_geom",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[cfg.stick_radius, cfg.stick_half_length, 0.0],
        quat=[math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0],  # capsule axis along world x
        rgba=[0.9, 0.8, 0.1, 1.0],
    )
    _set_bits(g, _SCENE_BITS if variant == "world" else _NO_CONTACT)


def _add_sensors(spec: mujoco.MjSpec) -> None:
    S, Ob = mujoco.mjtSensor, mujoco.mjtObj
    left, right = FINGERTIP_SITES
    rows = (
        (SENSOR_EE_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_SITE, EE_SITE),
        (SENSOR_EE_QUAT, S.mjSENS_FRAMEQUAT, Ob.mjOBJ_SITE, EE_SITE),
        (SENSOR_EE_ZAXIS, S.mjSENS_FRAMEZAXIS, Ob.mjOBJ_SITE, EE_SITE),
        (SENSOR_FINGER_LEFT_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_SITE, left),
        (SENSOR_FINGER_RIGHT_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_SITE, right),
        (SENSOR_CUBE_A_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_BODY, CUBE_A),
        (SENSOR_CUBE_A_QUAT, S.mjSENS_FRAMEQUAT, Ob.mjOBJ_BODY, CUBE_A),
        (SENSOR_CUBE_B_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_BODY, CUBE_B),
        (SENSOR_CUBE_B_QUAT, S.mjSENS_FRAMEQUAT, Ob.mjOBJ_BODY, CUBE_B),
        (SENSOR_STICK_POS, S.mjSENS_FRAMEPOS, Ob.mjOBJ_BODY, STICK),
    )
    arm_points = tuple(
        (name, S.mjSENS_FRAMEPOS, Ob.mjOBJ_XBODY, spec.joint(joint).parent.name)
        for name, joint in zip(SENSOR_ARM_POINTS, ARM_POINT_JOINTS, strict=True)
    )
    for name, typ, objtype, objname in (*rows, *arm_points):
        spec.add_sensor(name=name, type=typ, objtype=objtype, objname=objname)


def _set_options(spec: mujoco.MjSpec, cfg: SceneConfig, variant: Variant) -> None:
    opt = spec.option
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    if variant == "world":
        opt.timestep = cfg.world_timestep
        opt.iterations = cfg.world_iterations
    else:
        opt.timestep = cfg.rollout_timestep
        opt.iterations = cfg.rollout_iterations
        opt.ls_iterations = cfg.rollout_ls_iterations
        opt.tolerance = 1e-6


def build_scene_spec(
    cfg: SceneConfig | None = None,
    variant: Variant = "world",
    arm: ArmConfig | str | Path | None = None,
) -> mujoco.MjSpec:
    """The scene as an ``MjSpec``.

    ``arm``: ``None`` or an ``ArmConfig`` for the built-in Panda (its base
    pose is overridden by ``cfg.base_xy`` / ``cfg.base_yaw`` on the table top),
    or a path to a compatible arm MJCF (checked by ``load_arm_spec``).
    """
    if variant not in ("world", "rollout"):
        raise ValueError(f"unknown variant {variant!r}; known: world, rollout")
    cfg = cfg or SceneConfig()
    spec = _arm_spec(cfg, arm)
    spec.modelname = f"pick_place_{variant}"
    _classify_robot_geoms(spec, variant)
    _add_static(spec, cfg)
    _add_cube(spec, cfg, CUBE_A, cfg.cube_a_xy, variant)
    _add_cube(spec, cfg, CUBE_B, cfg.cube_b_xy, variant)
    _add_stick(spec, cfg, variant)
    _add_sensors(spec)
    _set_options(spec, cfg, variant)
    return spec


def build_model(
    variant: Variant = "world",
    cfg: SceneConfig | None = None,
    arm: ArmConfig | str | Path | None = None,
) -> mujoco.MjModel:
    """Compile the ``world`` or ``rollout`` variant of the scene."""
    return build_scene_spec(cfg, variant, arm).compile()


def build_world_model(
    cfg: SceneConfig | None = None, arm: ArmConfig | str | Path | None = None
) -> mujoco.MjModel:
    """The faithful model the bridge steps (``world_timestep``, all contacts)."""
    return build_model("world", cfg, arm)


def build_rollout_model(
    cfg: SceneConfig | None = None, arm: ArmConfig | str | Path | None = None
) -> mujoco.MjModel:
    """The controller's lean model (``rollout_timestep``, pruned contacts, few iterations)."""
    return build_model("rollout", cfg, arm)
