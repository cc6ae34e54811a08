"""A Franka Emika Panda arm with a two-finger gripper, written in MJCF from its kinematics.

The chain follows Franka's published modified (Craig) Denavit-Hartenberg
parameters: the frame of link i is ``T_{i-1} Rx(alpha_i) Tx(a_i) Rz(q_i) Tz(d_i)``,
so each MJCF body is placed at ``pos = (a, -d sin(alpha), d cos(alpha))`` with
``quat = Rx(alpha)`` and one hinge about its local z axis. The flange sits
0.107 m along link 7's z axis; the hand is turned -pi/4 about the flange axis
(as in Franka's description) and the grasp point ("ee" site) is 0.1034 m
further, between the finger pads.

Collision geometry is primitive (capsules for the links, boxes for the
fingers); masses follow the published link masses roughly and inertias come
from the geoms. Arm joints are driven by joint-velocity actuators (rad/s,
ctrl +-2), fingers by velocity actuators in units of ``finger_speed_scale``
m/s per ctrl unit (ctrl +-1.5). Gravity of the arm is compensated (the real
arm does that in firmware) so the velocity loops only fight inertia.

Names every arm model must provide (also for arms loaded from a file):
``ARM_JOINTS``, ``ARM_ACTUATORS``, ``FINGER_JOINTS``, ``FINGER_ACTUATORS``,
``EE_SITE`` and ``FINGERTIP_SITES``. Units: metres, radians, kg, seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
from pydantic import BaseModel, ConfigDict, Field

ARM_JOINTS: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
ARM_ACTUATORS: tuple[str, ...] = tuple(f"act_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, str] = ("finger_joint_left", "finger_joint_right")
FINGER_ACTUATORS: tuple[str, str] = ("act_finger_left", "act_finger_right")
EE_SITE = "ee"
FINGERTIP_SITES: tuple[str, str] = ("fingertip_left", "fingertip_right")
BASE_BODY = "link0"
HAND_BODY = "hand"

# Franka's modified DH table, one row per joint: (a, d, alpha), metres / radians.
DH_ROWS: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D = 0.107
HAND_YAW = -math.pi / 4
TCP_D = 0.1034  # hand frame to the grasp point between the finger pads
FINGER_BASE_D = 0.0584  # hand frame to the finger joints
FINGER_LENGTH = 0.054

# Franka datasheet joint limits (rad) and velocity limits (rad/s).
JOINT_LIMITS: tuple[tuple[float, float], ...] = (
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
)
JOINT_VELOCITY_LIMITS: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
JOINT_TORQUE_LIMITS: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FINGER_RANGE: tuple[float, float] = (0.0, 0.04)  # each finger's travel, m

# Franka's "ready" pose: gripper pointing down in front of the base.
HOME_Q: tuple[float, ...] = (
    0.0,
    -math.pi / 4,
    0.0,
    -3 * math.pi / 4,
    0.0,
    math.pi / 2,
    math.pi / 4,
)

# Approximate link masses (kg), link0 .. link7, hand, one finger.
LINK_MASSES: tuple[float, ...] = (2.9, 2.74, 2.74, 2.38, 2.43, 3.5, 1.47, 0.45)
HAND_MASS = 0.73
FINGER_MASS = 0.05

# Capsules per link in the link's DH frame: (from xyz, to xyz, radius).
_Capsule = tuple[tuple[float, float, float], tuple[float, float, float], float]
LINK_CAPSULES: tuple[tuple[_Capsule, ...], ...] = (
    (((0.0, 0.0, 0.07), (0.0, 0.0, 0.16), 0.06),),  # link0 above its base plate
    (((0.0, 0.0, -0.19), (0.0, 0.0, -0.05), 0.06), ((0.0, -0.05, 0.0), (0.0, 0.05, 0.0), 0.06)),
    (((0.0, -0.06, 0.0), (0.0, -0.19, 0.0), 0.06),),
    (((0.0, 0.0, -0.13), (0.0, 0.0, -0.05), 0.06), ((0.0825, 0.0, 0.0), (0.0, 0.0, -0.05), 0.05)),
    (((0.0, 0.0, -0.05), (0.0, 0.0, 0.05), 0.06), ((0.0, 0.0, 0.0), (-0.0825, 0.12, 0.0), 0.055)),
    (((0.0, 0.0, -0.27), (0.0, 0.0, -0.06), 0.055), ((0.0, 0.0, -0.04), (0.0, 0.0, 0.0), 0.05)),
    (((0.0, 0.0, -0.04), (0.0, 0.0, 0.04), 0.05), ((0.0, 0.0, 0.0), (0.088, 0.0, 0.0), 0.045)),
    (((0.0, 0.0, -0.03), (0.0, 0.0, 0.08), 0.045),),
)


class ArmConfig(BaseModel):
    """Parameters of the built-in Panda model.

    base_pos: base frame origin in the world (m); base_quat: its orientation
    (w, x, y, z); kv: velocity-actuator gains per arm joint (N m s/rad);
    damping / armature: passive joint damping (N m s/rad) and rotor inertia
    (kg m^2) per arm joint; finger_kv: finger actuator gain before the gear
    (N s/m); finger_speed_scale: finger speed per ctrl unit (m/s), the gear
    is its inverse, so a blocked finger squeezes with
    ``finger_kv / finger_speed_scale * |ctrl|`` N (30 N at ctrl 1.5);
    friction: the finger pads' sliding / torsional / rolling friction;
    limit_torque: clamp the arm actuators at Franka's joint torque limits.

    The gains give velocity time constants of a few tens of ms (joint
    accelerations stay in the range of Franka's limits instead of jumping to
    the command in one step, which flung a held cube out of the fingers).
    Torque clamping is off by default, and the fingers are never clamped:
    with the implicit integrator a clamped velocity loop oscillates at the
    0.01 s rollout step (the integrator linearises the unclamped damping).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    kv: tuple[float, ...] = Field(default=(80.0, 80.0, 60.0, 60.0, 15.0, 12.0, 8.0))
    damping: tuple[float, ...] = Field(default=(1.0, 1.0, 1.0, 1.0, 0.3, 0.3, 0.3))
    armature: tuple[float, ...] = Field(default=(0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05))
    ctrl_limit: float = Field(default=2.0, gt=0, description="joint velocity command bound, rad/s")
    finger_ctrl_limit: float = Field(default=1.5, gt=0)
    finger_kv: float = Field(default=2.0, gt=0)
    finger_speed_scale: float = Field(default=0.1, gt=0)
    limit_torque: bool = False
    friction: tuple[float, float, float] = (1.5, 0.02, 0.0001)
    gravcomp: bool = True
    rgba: tuple[float, float, float, float] = (0.92, 0.92, 0.95, 1.0)


def _f(x: float) -> str:
    return f"{x:.12g}"


def _v(xs: tuple[float, ...] | list[float]) -> str:
    return " ".join(_f(x) for x in xs)


def dh_body_frame(a: float, d: float, alpha: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """One modified-DH row -> the child body's (pos (3,), quat (4,) w x y z) in its parent."""
    pos = (a, -d * math.sin(alpha), d * math.cos(alpha))
    quat = (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)
    return pos, quat


def _capsules(link: int, mass: float) -> str:
    caps = LINK_CAPSULES[link]
    share = mass / len(caps)
    return "".join(
        f'<geom name="link{link}_c{j}" type="capsule" fromto="{_v(a)} {_v(b)}" size="{_f(r)}" '
        f'mass="{_f(share)}" class="arm"/>'
        for j, (a, b, r) in enumerate(caps)
    )


def _gripper_xml(cfg: ArmConfig) -> str:
    hq = (math.cos(HAND_YAW / 2), 0.0, 0.0, math.sin(HAND_YAW / 2))
    gc = ' gravcomp="1"' if cfg.gravcomp else ""
    half_len = FINGER_LENGTH / 2
    tip_z = TCP_D - FINGER_BASE_D
    fingers = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        fingers.append(
            f'<body name="finger_{side}" pos="0 0 {_f(FINGER_BASE_D)}"{gc}>'
            f'<joint name="finger_joint_{side}" type="slide" axis="0 {_f(sign)} 0" '
            f'range="{_v(FINGER_RANGE)}" damping="2" armature="0.1" solreflimit="0.005 1"/>'
            f'<geom name="finger_{side}_pad" type="box" class="finger" '
            f'pos="0 {_f(sign * 0.006)} {_f(half_len)}" size="0.01 0.006 {_f(half_len)}" '
            f'mass="{_f(FINGER_MASS)}"/>'
            f'<site name="fingertip_{side}" pos="0 0 {_f(tip_z)}" size="0.004" '
            f'rgba="0 0 1 1" group="3"/>'
            "</body>"
        )
    return (
        f'<body name="{HAND_BODY}" pos="0 0 {_f(FLANGE_D)}" quat="{_v(hq)}"{gc}>'
        f'<geom name="hand_c0" type="capsule" fromto="0 -0.085 0.03 0 0.085 0.03" size="0.03" '
        f'mass="{_f(HAND_MASS)}" class="arm"/>'
        f'<site name="{EE_SITE}" pos="0 0 {_f(TCP_D)}" size="0.005" rgba="1 0 0 1" group="3"/>'
        + "".join(fingers)
        + "</body>"
    )


def arm_mjcf(cfg: ArmConfig | None = None, model_name: str = "panda") -> str:
    """The Panda as a standalone MJCF string (a model with the arm on its base, no floor).

    The arm's bodies are ``link0`` (the base, welded to the world at
    ``cfg.base_pos`` / ``cfg.base_quat``) to ``link7``, ``hand``,
    ``finger_left`` and ``finger_right``; joints, actuators and sites are
    named as in the module constants.
    """
    cfg = cfg or ArmConfig()
    if not (len(cfg.kv) == len(cfg.damping) == len(cfg.armature) == 7):
        raise ValueError("kv, damping and armature need 7 values each")
    gc = ' gravcomp="1"' if cfg.gravcomp else ""
    body = (
        f'<body name="{BASE_BODY}" pos="{_v(cfg.base_pos)}" quat="{_v(cfg.base_quat)}">'
        '<geom name="link0_plate" type="cylinder" pos="0 0 0.035" size="0.09 0.035" '
        f'mass="{_f(LINK_MASSES[0] / 2)}" class="arm"/>' + _capsules(0, LINK_MASSES[0] / 2)
    )
    for i, (a, d, alpha) in enumerate(DH_ROWS, start=1):
        pos, quat = dh_body_frame(a, d, alpha)
        lo, hi = JOINT_LIMITS[i - 1]
        body += (
            f'<body name="link{i}" pos="{_v(pos)}" quat="{_v(quat)}"{gc}>'
            f'<joint name="joint{i}" axis="0 0 1" range="{_f(lo)} {_f(hi)}" '
            f'damping="{_f(cfg.damping[i - 1])}" armature="{_f(cfg.armature[i - 1])}"/>'
            + _capsules(i, LINK_MASSES[i])
        )
    body += _gripper_xml(cfg) + "</body>" * 7 + "</body>"
    acts = "".join(
        f'<velocity name="{ARM_ACTUATORS[i]}" joint="{ARM_JOINTS[i]}" kv="{_f(cfg.kv[i])}" '
        f'ctrlrange="{_f(-cfg.ctrl_limit)} {_f(cfg.ctrl_limit)}"'
        + (
            f' forcerange="{_f(-JOINT_TORQUE_LIMITS[i])} {_f(JOINT_TORQUE_LIMITS[i])}"/>'
            if cfg.limit_torque
            else "/>"
        )
        for i in range(7)
    )
    gear = 1.0 / cfg.finger_speed_scale
    acts += "".join(
        f'<velocity name="{FINGER_ACTUATORS[k]}" joint="{FINGER_JOINTS[k]}" gear="{_f(gear)}" '
        f'kv="{_f(cfg.finger_kv)}" ctrlrange="{_f(-cfg.finger_ctrl_limit)} '
        f'{_f(cfg.finger_ctrl_limit)}"/>'
        for k in range(2)
    )
    return (
        f'<mujoco model="{model_name}">'
        '<compiler angle="radian" autolimits="true"/>'
        '<option integrator="implicitfast"/>'
        "<default>"
        f'<default class="arm"><geom rgba="{_v(cfg.rgba)}" contype="2" conaffinity="1" '
        'condim="3"/></default>'
        f'<default class="finger"><geom rgba="0.2 0.2 0.2 1" contype="2" conaffinity="1" '
        f'condim="4" friction="{_v(cfg.friction)}" solref="0.005 1" solimp="0.95 0.99 0.001"/>'
        "</default>"
        "</default>"
        f"<worldbody>{body}</worldbody>"
        f"<actuator>{acts}</actuator>"
        "</mujoco>"
    )


def build_arm_spec(cfg: ArmConfig | None = None) -> mujoco.MjSpec:
    """The built-in Panda as an ``MjSpec`` (see ``arm_mjcf``)."""
    return mujoco.MjSpec.from_string(arm_mjcf(cfg))


class ArmModelError(ValueError):
    """An arm model lacks names the pick-place scenario needs."""


def missing_arm_names(spec: mujoco.MjSpec) -> list[str]:
    """The required joint / actuator / site names absent from ``spec`` (empty if complete)."""
    joints = {j.name for j in spec.joints}
    acts = {a.name for a in spec.actuators}
    sites = {s.name for s in spec.sites}
    missing = [f"joint {n}" for n in (*ARM_JOINTS, *FINGER_JOINTS) if n not in joints]
    missing += [f"actuator {n}" for n in (*ARM_ACTUATORS, *FINGER_ACTUATORS) if n not in acts]
    missing += [f"site {n}" for n in (EE_SITE, *FINGERTIP_SITES) if n not in sites]
    return missing


def check_arm_spec(spec: mujoco.MjSpec, source: str = "arm model") -> mujoco.MjSpec:
    """Raise ``ArmModelError`` naming every missing required element; return ``spec``."""
    missing = missing_arm_names(spec)
    if missing:
        raise ArmModelError(f"{source} is missing: {', '.join(missing)}")
    return spec


def load_arm_spec(path: str | Path) -> mujoco.MjSpec:
    """Load a compatible arm MJCF from ``path`` and check its required names.

    The file must define the 7 arm joints and their actuators, the 2 finger
    joints and their actuators, the ``ee`` site and the fingertip sites
    (names as in this module). Raises ``FileNotFoundError`` or
    ``ArmModelError``.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"arm MJCF not found: {p}")
    spec = mujoco.MjSpec.from_file(str(p))
    return check_arm_spec(spec, source=str(p))
