"""The push-pull world and its coarser rollout model, built with ``mujoco.MjSpec``.

qpos layout: world [robot x, robot y, box x y z, box quat w x y z]; rollout [robot x,
robot y, box x, box y, box yaw]. ctrl: [vx, vy, suction]. What each model keeps and
leaves out, and the suction: docs/scenarios.md, "Push-pull models".
"""

from __future__ import annotations

from typing import Literal

import mujoco

from .config import ArenaConfig

__all__ = ["Variant", "build_mjcf", "build_spec"]

Variant = Literal["world", "rollout"]

_G = mujoco.mjtGeom
#: (contype, conaffinity) of each group. The rollout model's geoms collide by no
#: type/affinity: its pairs below are all its contacts.
_ROBOT_GROUP = (2, 2)
_SOLID = (3, 3)
_NONE = (0, 0)
_R_WALLS = ("wall_px", "wall_nx", "wall_py", "wall_ny")
_R_CORNERS = tuple(f"box_corner{i}" for i in range(4))
# A box against a wall makes two sphere-plane contacts (its corner spheres)
# instead of four box-plane ones; the box geom itself touches only the robot
# and the fixed obstacle.
_R_PAIRS: tuple[tuple[str, str], ...] = (
    ("robot", "box"),
    ("robot", "fixed_obstacle"),
    ("box", "fixed_obstacle"),
    *(("robot", w) for w in _R_WALLS),
    *((c, w) for c in _R_CORNERS for w in _R_WALLS),
)
_SOLREF = [0.02, 1.0]
_SOLIMP = (0.95, 0.99, 0.001)  # width and power stay MuJoCo's defaults
_HALF_PI = 1.5707963  # the walls' turn, rad (as the MJCF of the first models wrote it)


def _rounded(x: float, digits: int) -> float:
    """``x`` as ``digits`` decimals (the values the models were tuned with)."""
    return float(f"{x:.{digits}f}")


def _geom(
    body: mujoco.MjsBody, name: str, kind: mujoco.mjtGeom, bits: tuple[int, int], **attrs: object
) -> mujoco.MjsGeom:
    geom = body.add_geom(name=name, type=kind, **attrs)
    geom.contype, geom.conaffinity = bits
    return geom


def _site(body: mujoco.MjsBody, name: str, **attrs: object) -> None:
    site = body.add_site(name=name, **attrs)
    site.size[0] = 0.01


def _walls(wb: mujoco.MjsBody, c: ArenaConfig) -> None:
    """The world model's walls: four thick boxes."""
    t, h = c.wall_thickness, c.wall_height
    off = c.wall_inner + t / 2
    span = c.wall_inner + t
    for name, pos, size in (
        ("wall_px", (off, 0.0), (t / 2, span)),
        ("wall_nx", (-off, 0.0), (t / 2, span)),
        ("wall_py", (0.0, off), (span, t / 2)),
        ("wall_ny", (0.0, -off), (span, t / 2)),
    ):
        _geom(
            wb, name, _G.mjGEOM_BOX, _SOLID, pos=[*pos, h / 2], size=[*size, h / 2],
            friction=[c.wall_friction, 0.005, 0.0001], priority=1, rgba=[0.5, 0.5, 0.5, 1],
        )  # fmt: skip


def _wall_planes(wb: mujoco.MjsBody, c: ArenaConfig) -> None:
    """The rollout model's walls: four half-spaces facing inwards (no tunnelling). A
    plane's normal is its local +z; each is turned about an axis in the floor."""
    w = c.wall_inner
    for name, pos, axis, angle in (
        ("wall_px", (w, 0.0), (0.0, 1.0, 0.0), -_HALF_PI),
        ("wall_nx", (-w, 0.0), (0.0, 1.0, 0.0), _HALF_PI),
        ("wall_py", (0.0, w), (1.0, 0.0, 0.0), _HALF_PI),
        ("wall_ny", (0.0, -w), (1.0, 0.0, 0.0), -_HALF_PI),
    ):
        g = _geom(wb, name, _G.mjGEOM_PLANE, _NONE, pos=[*pos, 0.0], size=[5, 5, 0.1])
        g.alt.type = mujoco.mjtOrientation.mjORIENTATION_AXISANGLE
        g.alt.axisangle = [*axis, angle]


def _options(spec: mujoco.MjSpec, c: ArenaConfig, variant: Variant) -> None:
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    o = spec.option
    o.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if variant == "world":
        o.timestep = c.world_timestep
        o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        o.impratio = 1.0
        return
    o.timestep = c.rollout_timestep
    o.iterations = 4
    o.ls_iterations = 4
    o.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    o.gravity = [0.0, 0.0, 0.0]


def _defaults(spec: mujoco.MjSpec, c: ArenaConfig, variant: Variant) -> None:
    g = spec.default.geom
    g.friction = [c.box_friction, 0.005, 0.0001]
    g.solref = _SOLREF
    g.solimp[:3] = _SOLIMP
    if variant == "rollout":
        g.condim = 1
        p = spec.default.pair
        p.condim = 1
        p.solref = _SOLREF
        p.solimp[:3] = _SOLIMP


def build_spec(
    cfg: ArenaConfig, variant: Variant, goal: tuple[float, float] = (-3.75, -3.75)
) -> mujoco.MjSpec:
    """The spec of one variant; the goal (m) is only a marker site.

    Bodies start at the origin: positions are set through qpos (see world.py).
    """
    c = cfg
    world = variant == "world"
    bx, by, bz = (s / 2 for s in c.box_size)
    fo = c.fixed_obstacle_size
    r = c.robot_radius
    # Suction: a force along the robot-box tendon (centre distance L), gain
    # g0 + g1 L times ctrl, clamped to [-gain, 0]: full pull at contact
    # (L = r + half box), fading to none at L = suction_reach; never pushes.
    l_touch = r + bx
    g1 = c.suction_gain / (c.suction_reach - l_touch)
    g0 = -c.suction_gain - g1 * l_touch
    spec = mujoco.MjSpec()
    spec.modelname = f"push_pull_{variant}"
    _options(spec, c, variant)
    _defaults(spec, c, variant)
    wb = spec.worldbody
    if world:
        _geom(wb, "floor", _G.mjGEOM_PLANE, (1, 1), size=[5, 5, 0.1], rgba=[0.9, 0.9, 0.9, 1])
        _walls(wb, c)
    else:
        _wall_planes(wb, c)
    _geom(
        wb, "fixed_obstacle", _G.mjGEOM_BOX, _SOLID if world else _NONE,
        pos=[c.fixed_obstacle_pos[0], c.fixed_obstacle_pos[1], fo[2] / 2],
        size=[fo[0] / 2, fo[1] / 2, fo[2] / 2], rgba=[0.3, 0.3, 0.8, 1],
    )  # fmt: skip
    half = c.goal_size / 2
    wb.add_site(
        name="goal", type=_G.mjGEOM_BOX, pos=[goal[0], goal[1], 0.001],
        size=[half, half, 0.001], rgba=[0.2, 0.8, 0.2, 0.5],
    )  # fmt: skip

    robot = wb.add_body(name="robot", pos=[0, 0, c.robot_height / 2])
    lim_robot = c.wall_inner - r + 0.05
    for name, axis in (("robot_x", [1, 0, 0]), ("robot_y", [0, 1, 0])):
        j = robot.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        if not world:
            j.range = [-lim_robot, lim_robot]
    _geom(
        robot, "robot", _G.mjGEOM_CYLINDER, _ROBOT_GROUP if world else _NONE,
        size=[r, c.robot_height / 2, 0], mass=c.robot_mass,
        friction=[c.wall_friction, 0.005, 0.0001], priority=1, rgba=[0.1, 0.6, 0.9, 1],
    )  # fmt: skip
    _site(robot, "robot_center")

    box = wb.add_body(name="box", pos=[0, 0, bz])
    if world:
        box.add_freejoint(name="box")
    else:
        lim_box = c.wall_inner - bx + 0.05
        mu_n = c.box_friction * c.box_mass * 9.81
        for name, axis in (("box_x", [1, 0, 0]), ("box_y", [0, 1, 0])):
            box.add_joint(
                name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis,
                range=[-lim_box, lim_box], frictionloss=_rounded(mu_n, 4), damping=0.5,
            )  # fmt: skip
        box.add_joint(
            name="box_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
            frictionloss=_rounded(mu_n * bx / 2, 4), damping=0.05,
        )  # fmt: skip
    _geom(
        box, "box", _G.mjGEOM_BOX, _SOLID if world else _NONE, size=[bx, by, bz],
        mass=c.box_mass, rgba=[0.5, 0.1, 0.6, 1],
    )  # fmt: skip
    _site(box, "box_center")
    if not world:
        rs = 0.02
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            _geom(
                box, f"box_corner{i}", _G.mjGEOM_SPHERE, _NONE, size=[rs, 0, 0], density=0,
                pos=[sx * (bx - rs), sy * (by - rs), 0],
            )  # fmt: skip
    if world:
        do = c.dyn_obstacle_size
        dyn = wb.add_body(name="dyn_obstacle", mocap=True, pos=[0, -2, do[2] / 2])
        _geom(
            dyn, "dyn_obstacle", _G.mjGEOM_BOX, _SOLID,
            size=[do[0] / 2, do[1] / 2, do[2] / 2], rgba=[0.9, 0.3, 0.1, 1],
        )  # fmt: skip
    else:
        for a, b in _R_PAIRS:
            spec.add_pair(geomname1=a, geomname2=b)

    suction = spec.add_tendon(name="suction")
    suction.wrap_site("robot_center")
    suction.wrap_site("box_center")
    for name, joint in (("vx", "robot_x"), ("vy", "robot_y")):
        act = spec.add_actuator(
            name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=[-c.speed_limit, c.speed_limit],
            forcerange=[-c.robot_force_limit, c.robot_force_limit],
        )  # fmt: skip
        act.set_to_velocity(kv=c.robot_kv)
    spec.add_actuator(
        name="suction", target="suction", trntype=mujoco.mjtTrn.mjTRN_TENDON,
        ctrlrange=[0, 1], gaintype=mujoco.mjtGain.mjGAIN_AFFINE,
        gainprm=[_rounded(g0, 6), _rounded(g1, 6), 0] + [0] * 7,
        biastype=mujoco.mjtBias.mjBIAS_NONE, forcerange=[-c.suction_gain, 0],
    )  # fmt: skip
    return spec


def build_mjcf(
    cfg: ArenaConfig, variant: Variant, goal: tuple[float, float] = (-3.75, -3.75)
) -> str:
    """The MJCF text of :func:`build_spec` (what ``m3p2i export world`` writes)."""
    return str(build_spec(cfg, variant, goal).to_xml())
