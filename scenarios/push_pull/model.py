"""MJCF builders for the push-pull world and its coarser rollout model.

The world model is faithful: a free-jointed box resting on the floor with
friction, thick walls, a fine timestep. The rollout model is
built for speed:
the box moves on planar joints (x, y, yaw) with joint friction standing in for
floor friction, no floor contacts, frictionless (condim 1) contacts, a coarse
timestep with a lean solver, and the walls as four half-spaces that touch the
box only through four small spheres at its corners (two sphere-plane contacts
against a wall instead of four box-plane ones; a half-space cannot be
tunnelled through at a 0.05 s step); joint limits just beyond the walls are a
backstop.

Collisions are explicit ``<pair>`` elements (robot-box, robot-obstacle,
box-obstacle, robot-walls, box corners-walls) with every geom's
contype/conaffinity 0, so there is no broad phase and no pair filtering at
all: 23 fixed pair tests a step, the same contacts as the contype/conaffinity
groups this model had before, 16 to 22 % cheaper a step (measured on the
controller's own samples, single thread, process CPU time). A sphere robot
instead of the cylinder was a further 20 % in contact and predicted the box
better open-loop, but did worse in closed loop (docs/architecture.md).

Both share the robot: a cylinder on two slide joints (x, y) with velocity
actuators, and a suction actuator: a force along a spatial tendon between the robot's and
the box's centres, full (``suction_gain``) at contact and fading linearly to
nothing at ``suction_reach`` (the reference's 400 N within about 0.56 m).
A tendon actuator runs inside mujoco.rollout with no Python callback; an
adhesion actuator with margin and gap was tried and rejected: in MuJoCo 4 the
contacts inside the margin still repel, so the robot pushes from 0.16 m away.

qpos layout: world [robot x, robot y, box x y z, box quat w x y z];
rollout [robot x, robot y, box x, box y, box yaw]. ctrl: [vx, vy, suction].
"""

from __future__ import annotations

from typing import Literal

from .config import ArenaConfig

Variant = Literal["world", "rollout"]

_ROBOT_GROUP = 'contype="2" conaffinity="2"'
_SOLID = 'contype="3" conaffinity="3"'
# Rollout model: no geom collides by type/affinity; the pairs below are all.
_R_NONE = 'contype="0" conaffinity="0"'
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


def _walls(c: ArenaConfig) -> str:
    t = c.wall_thickness
    h = c.wall_height
    off = c.wall_inner + t / 2
    span = c.wall_inner + t
    parts = []
    for name, pos, size in (
        ("wall_px", (off, 0), (t / 2, span)),
        ("wall_nx", (-off, 0), (t / 2, span)),
        ("wall_py", (0, off), (span, t / 2)),
        ("wall_ny", (0, -off), (span, t / 2)),
    ):
        parts.append(
            f'<geom name="{name}" type="box" pos="{pos[0]} {pos[1]} {h / 2}" '
            f'size="{size[0]} {size[1]} {h / 2}" friction="{c.wall_friction} 0.005 0.0001" priority="1" '
            f'rgba=".5 .5 .5 1" {_SOLID}/>'
        )
    return "\n    ".join(parts)


def _wall_planes(c: ArenaConfig) -> str:
    """The rollout model's walls: four half-spaces facing inwards (no tunnelling)."""
    w = c.wall_inner
    planes = (
        ("wall_px", f"{w} 0 0", "0 -1 0 0"),
        ("wall_nx", f"{-w} 0 0", "0 1 0 0"),
        ("wall_py", f"0 {w} 0", "1 0 0 0"),
        ("wall_ny", f"0 {-w} 0", "-1 0 0 0"),
    )
    # A plane's normal is its local +z; each is turned about an axis in the floor.
    axis = {"wall_px": "0 1 0", "wall_nx": "0 1 0", "wall_py": "1 0 0", "wall_ny": "1 0 0"}
    angle = {
        "wall_px": -1.5707963,
        "wall_nx": 1.5707963,
        "wall_py": 1.5707963,
        "wall_ny": -1.5707963,
    }
    return "\n    ".join(
        f'<geom name="{n}" type="plane" pos="{p}" size="5 5 0.1" axisangle="{axis[n]} {angle[n]}" '
        f"{_R_NONE}/>"
        for n, p, _ in planes
    )


def build_mjcf(
    cfg: ArenaConfig, variant: Variant, goal: tuple[float, float] = (-3.75, -3.75)
) -> str:
    """The MJCF text of one variant; the goal (m) is only a marker site.

    Bodies start at the origin: positions are set through qpos (see world.py).
    """
    c = cfg
    bx, by, bz = (s / 2 for s in c.box_size)
    fo = c.fixed_obstacle_size
    do = c.dyn_obstacle_size
    r = c.robot_radius
    z_robot = c.robot_height / 2
    # Suction: a force along the robot-box tendon (centre distance L), gain
    # g0 + g1 L times ctrl, clamped to [-gain, 0]: full pull at contact
    # (L = r + half box), fading to none at L = suction_reach; never pushes.
    l_touch = r + bx
    g1 = c.suction_gain / (c.suction_reach - l_touch)
    g0 = -c.suction_gain - g1 * l_touch
    lim_robot = c.wall_inner - r + 0.05
    lim_box = c.wall_inner - bx + 0.05
    if variant == "world":
        defaults = ""
        pair_default = ""
        contact = ""
        robot_contact = _ROBOT_GROUP
        obstacle_contact = _SOLID
        corners = ""
        walls = _walls(c)
        robot_range = ""
        option = (
            f'<option timestep="{c.world_timestep}" integrator="implicitfast" '
            'cone="elliptic" impratio="1"/>'
        )
        box_joints = '<freejoint name="box"/>'
        box_contact = _SOLID
        floor = (
            '<geom name="floor" type="plane" size="5 5 0.1" rgba=".9 .9 .9 1" '
            'contype="1" conaffinity="1"/>'
        )
        dyn = (
            f'<body name="dyn_obstacle" mocap="true" pos="0 -2 {do[2] / 2}">'
            f'<geom name="dyn_obstacle" type="box" size="{do[0] / 2} {do[1] / 2} {do[2] / 2}" '
            f'rgba=".9 .3 .1 1" {_SOLID}/></body>'
        )
    else:
        option = (
            f'<option timestep="{c.rollout_timestep}" integrator="implicitfast" '
            'iterations="4" ls_iterations="4" cone="pyramidal" gravity="0 0 0">'
            '<flag energy="disable" filterparent="enable"/></option>'
        )
        mu_n = c.box_friction * c.box_mass * 9.81
        box_joints = (
            f'<joint name="box_x" type="slide" axis="1 0 0" range="{-lim_box} {lim_box}" '
            f'frictionloss="{mu_n:.4f}" damping="0.5"/>'
            f'<joint name="box_y" type="slide" axis="0 1 0" range="{-lim_box} {lim_box}" '
            f'frictionloss="{mu_n:.4f}" damping="0.5"/>'
            f'<joint name="box_yaw" type="hinge" axis="0 0 1" frictionloss="{mu_n * bx / 2:.4f}" '
            'damping="0.05"/>'
        )
        box_contact = _R_NONE
        defaults = 'condim="1"'
        robot_contact = _R_NONE
        obstacle_contact = _R_NONE
        pair_default = '<pair condim="1" solref="0.02 1" solimp="0.95 0.99 0.001"/>'
        contact = (
            "<contact>"
            + "".join(f'<pair geom1="{a}" geom2="{b}"/>' for a, b in _R_PAIRS)
            + "</contact>"
        )
        rs = 0.02
        corners = "".join(
            f'<geom name="box_corner{i}" type="sphere" size="{rs}" density="0" '
            f'pos="{sx * (bx - rs)} {sy * (by - rs)} 0" {_R_NONE}/>'
            for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)))
        )
        walls = _wall_planes(c)
        robot_range = f'range="{-lim_robot} {lim_robot}"'
        floor = ""
        dyn = ""
    goal_marker = (
        f'<site name="goal" type="box" pos="{goal[0]} {goal[1]} 0.001" '
        f'size="{c.goal_size / 2} {c.goal_size / 2} 0.001" rgba=".2 .8 .2 .5"/>'
    )
    return f"""<mujoco model="push_pull_{variant}">
  <compiler angle="radian" autolimits="true"/>
  {option}
  <default>
    <geom {defaults} friction="{c.box_friction} 0.005 0.0001" solref="0.02 1" solimp="0.95 0.99 0.001"/>
    {pair_default}
  </default>
  <worldbody>
    {floor}
    {walls}
    <geom name="fixed_obstacle" type="box" pos="{c.fixed_obstacle_pos[0]} {c.fixed_obstacle_pos[1]} {fo[2] / 2}"
          size="{fo[0] / 2} {fo[1] / 2} {fo[2] / 2}" rgba=".3 .3 .8 1" {obstacle_contact}/>
    {goal_marker}
    <body name="robot" pos="0 0 {z_robot}">
      <joint name="robot_x" type="slide" axis="1 0 0" {robot_range}/>
      <joint name="robot_y" type="slide" axis="0 1 0" {robot_range}/>
      <geom name="robot" type="cylinder" size="{r} {c.robot_height / 2}"
            mass="{c.robot_mass}" friction="{c.wall_friction} 0.005 0.0001" priority="1" rgba=".1 .6 .9 1"
            {robot_contact}/>
      <site name="robot_center" size="0.01"/>
    </body>
    <body name="box" pos="0 0 {bz}">
      {box_joints}
      <geom name="box" type="box" size="{bx} {by} {bz}" mass="{c.box_mass}" rgba=".5 .1 .6 1" {box_contact}/>
      <site name="box_center" size="0.01"/>
      {corners}
    </body>
    {dyn}
  </worldbody>
  {contact}
  <tendon>
    <spatial name="suction">
      <site site="robot_center"/>
      <site site="box_center"/>
    </spatial>
  </tendon>
  <actuator>
    <velocity name="vx" joint="robot_x" kv="{c.robot_kv}" ctrlrange="{-c.speed_limit} {c.speed_limit}"
              forcerange="{-c.robot_force_limit} {c.robot_force_limit}"/>
    <velocity name="vy" joint="robot_y" kv="{c.robot_kv}" ctrlrange="{-c.speed_limit} {c.speed_limit}"
              forcerange="{-c.robot_force_limit} {c.robot_force_limit}"/>
    <general name="suction" tendon="suction" ctrlrange="0 1" gaintype="affine"
             gainprm="{g0:.6f} {g1:.6f} 0" biastype="none" forcerange="{-c.suction_gain} 0"/>
  </actuator>
</mujoco>
"""
