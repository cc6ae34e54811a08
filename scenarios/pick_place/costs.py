"""Pick-place running costs (paper Section V-B), vectorised numpy over rollout batches.

Every cost implements ``CostFn``: ``(Trajectory, EnvState) -> (K, T)`` and reads the
scene's sensors by name (``traj.s("ee_pos")`` is (K, T, 3)); kernels.py holds the same
formulas compiled. Units: metres, radians; costs are unitless. The terms, which are the
paper's and which ours, and why: docs/scenarios.md, "Pick-place costs".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.numerics import dot, exp, norm
from ...core.types import Array, CostSpec, EnvState, Trajectory
from ..rotations import quat_y_axis, row_norm
from . import kernels
from .arm import JOINT_LIMITS
from .geometry import (
    abs_cosine,
    quat_to_mat,
    segment_segment_closest,
    segment_segment_distance,
    symmetric_orientation_error,
)
from .obstacles import POINT_RADII, Box, clearance, clearance_points
from .scene import (
    SENSOR_ARM_POINTS,
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
    SENSOR_EE_POS,
    SENSOR_EE_QUAT,
    SENSOR_EE_ZAXIS,
    SENSOR_FINGER_LEFT_POS,
    SENSOR_FINGER_RIGHT_POS,
    SceneConfig,
)
from .side_grasp import SideGrasp, SideGraspPlanner

ENV_STICK_POS = "stick_pos"
ENV_STICK_VEL = "stick_vel"
#: The cubes' poses the side-grasp planner reads from the EnvState (sensor names).
CUBE_POSE_SENSORS: tuple[str, ...] = (
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
)
ACTIONS: tuple[str, ...] = ("reach", "pick", "prePlace", "place")
GRASPS: tuple[str, ...] = ("top", "side")


class CostWeights(BaseModel):
    """Weights and geometry of the pick-place costs; each field's description says what it
    weighs or measures, its unit and where its value comes from (docs/scenarios.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reach: float = Field(
        default=10.0,
        ge=0,
        description="C_reach: per m of grasp point to the reach target (paper eq. C_reach; "
        "reference 10)",
    )
    tilt: float = Field(
        default=3.0,
        ge=0,
        description="C_reach's tilt term: per unit of | |cos(z_ee, z_A)| - psi | (paper eq. "
        "C_reach, whose form lacks the outer absolute value; reference 3)",
    )
    face: float = Field(
        default=3.0,
        ge=0,
        description="reach: per unit of min_j (1 - |y_ee . a_j|), the fingers' closing axis off a "
        "face normal of cube A (ours, after the reference's hand-axis alignment)",
    )
    reach_offset: float = Field(
        default=-0.005,
        description="reach target's offset along z from cube A's centre, m, negative below (ours "
        "for the grasp point; the reference aims 0.05 m above from finger frames 0.045"
        " m above the pads)",
    )
    reach_slow: float = Field(
        default=0.5,
        ge=0,
        description="reach: per m/s of grasp-point speed, weighted exp(-distance / "
        "reach_slow_scale): arrive at rest (ours)",
    )
    reach_hover: float = Field(
        default=5.0,
        ge=0,
        description="top reach: per m below the hover height, times psi and the xy offset over "
        "reach_near (clipped to 1): come down only once centred (ours)",
    )
    reach_hover_height: float = Field(
        default=0.06,
        ge=0,
        description="top reach: the hover height above the reach target, m (ours)",
    )
    reach_near: float = Field(
        default=0.03,
        gt=0,
        description="top reach: xy offset of the grasp point at which the hover gate is full, m "
        "(ours)",
    )
    reach_hover_far: float = Field(
        default=40.0,
        ge=0,
        description="top reach: per m below the hover height, added from one to two reach_near off"
        " the cube: lift before moving over a moved cube (ours)",
    )
    reach_slow_scale: float = Field(
        default=0.05,
        gt=0,
        description="reach: the arrival-speed term's decay length with the distance to the target,"
        " m (ours)",
    )
    gripper: float = Field(
        default=10.0,
        ge=0,
        description="C_pick and C_place: per unit of the fingertip gap over max_gap, 0 closed .. 1"
        " open (pick) or of 1 minus it (place) (paper eq. C_pick, C_place; weight "
        "ours, the reference's is not recorded)",
    )
    pick_reach: float = Field(
        default=30.0,
        ge=0,
        description="pick: per m of grasp point off the reach target while the fingers close "
        "(ours; the paper's C_pick is the gripper term alone)",
    )
    pick_still: float = Field(
        default=5.0,
        ge=0,
        description="pick: per m/s of grasp-point speed while the fingers close (ours)",
    )
    preplace_dist: float = Field(
        default=20.0,
        ge=0,
        description="C_preplace's C_dist(O, P): per m of cube A to the pre-place point (paper eq. "
        "C_preplace; reference 10, raised with the lift term, no measurement recorded)",
    )
    preplace_ori: float = Field(
        default=25.0,
        ge=0,
        description="C_preplace's C_ori(O, P): per unit of phi(A, B), 0..2 (paper eq. C_preplace, "
        "phi; reference 15, 25 measured over 50 + 50 trials)",
    )
    preplace_hold: float = Field(
        default=5.0,
        ge=0,
        description="prePlace: per unit of fingertip gap over max_gap: keep the cube squeezed "
        "while carried (ours)",
    )
    preplace_height: float = Field(
        default=0.055,
        description="the pre-place point P above cube B's centre, m (reference 0.055; the paper: a"
        " few centimetres)",
    )
    preplace_lift: float = Field(
        default=30.0,
        ge=0,
        description="prePlace: per m of cube A below P's height plus preplace_hover, times the "
        "away fraction: carry it over B, not into B's side (ours)",
    )
    preplace_hover: float = Field(
        default=0.05,
        ge=0,
        description="prePlace: extra height over the pre-place point while cube A is away from it,"
        " m (ours)",
    )
    preplace_near: float = Field(
        default=0.03,
        gt=0,
        description="prePlace: horizontal distance to P at which the away fraction is full, m "
        "(ours)",
    )
    preplace_ori_near: float = Field(
        default=0.03,
        ge=0,
        description="prePlace: phi(A, B) at which the away fraction is full, so A comes down only "
        "turned like B; 0 turns it off (ours)",
    )
    place: float = Field(
        default=10.0,
        ge=0,
        description="place: per m of cube A off the place point on cube B's top while the fingers "
        "open (ours; the paper's C_place is the gripper term alone)",
    )
    cube_edge: float = Field(
        default=0.05,
        gt=0,
        description="cube edge, m: the place point's height above cube B's centre (the scene's; "
        "reference 0.05, paper 0.06)",
    )
    max_gap: float = Field(
        default=0.08,
        gt=0,
        description="fingertip gap of the fully open gripper, m, the gripper term's scale (ours: "
        "the arm model's fingers)",
    )
    stick: float = Field(
        default=10.0,
        ge=0,
        description="collision: per robot capsule, of exp(-clearance / stick_scale) to the moving "
        "stick predicted at constant velocity (ours, in the form of the paper's "
        "C_dyn_obs; the paper writes none for pick-place)",
    )
    stick_scale: float = Field(
        default=0.05,
        gt=0,
        description="collision: the stick clearance's decay length, m (ours)",
    )
    stick_radius: float = Field(
        default=0.015,
        ge=0,
        description="the stick's radius, m (the scene's; ours)",
    )
    stick_half_length: float = Field(
        default=0.25,
        ge=0,
        description="the stick's half length, m (the scene's; ours)",
    )
    stick_axis: tuple[float, float, float] = Field(
        default=(1.0, 0.0, 0.0),
        description="the stick's axis in the world, a direction (the scene's; ours)",
    )
    stick_shadow: float = Field(
        default=3.0,
        ge=0,
        description="collision: time scale of the stick's shadow, s: a capsule ahead of the moving"
        " stick counts its gap across the stick's path, weighted exp(-ahead / (speed x"
        " this)); 0 turns it off (ours)",
    )
    arm_radius: float = Field(
        default=0.06,
        ge=0,
        description="collision: radius of the elbow-wrist-flange-grasp point capsules, m (ours: "
        "the arm model)",
    )
    hand_half_width: float = Field(
        default=0.085,
        ge=0,
        description="collision and shelf clearance: the hand capsule's half length across the "
        "hand, m (ours: the arm model)",
    )
    hand_back: float = Field(
        default=0.0734,
        description="collision and shelf clearance: the hand capsule's centre behind the grasp "
        "point, m (ours: the arm model)",
    )
    hand_radius: float = Field(
        default=0.03,
        ge=0,
        description="collision: the hand capsule's radius, m (ours: the arm model)",
    )
    side_psi: float = Field(
        default=0.5,
        ge=0,
        lt=1,
        description="side reach: psi, the |cos| of the gripper axis to z_A (paper psi = 0; the "
        "reference's tilted approach; ours 0.5)",
    )
    side_standoff: float = Field(
        default=0.16,
        gt=0,
        description="side reach: the pre-grasp point back along the planned approach, m (ours)",
    )
    side_gate_near: float = Field(
        default=0.03,
        gt=0,
        description="side reach: distance off the approach line beyond which the distance runs "
        "through the pre-grasp point, m (ours)",
    )
    side_gate_dead: float = Field(
        default=0.01,
        ge=0,
        description="side reach: distance off the approach line that is free, m (ours)",
    )
    side_guide: float = Field(
        default=1.0,
        ge=0,
        description="side reach: per rad^2 of |q - q_ref|^2 towards the planned pre-grasp and "
        "grasp joints (ours)",
    )
    side_guide_fade: float = Field(
        default=0.05,
        gt=0,
        description="side reach: distance off the approach line at which the joint guide is full, "
        "m (ours)",
    )
    top_clearance: float = Field(
        default=20.0,
        ge=0,
        description="top reach: cost-to-go of exp(-max(c, 0) / top_clearance_scale), c the signed "
        "distance of a top grasp's hand on cube A to the shelf (vertical, or leaning when the "
        "vertical one comes near it and no side grasp is found: SidePlannerConfig.top_leans), m "
        "(ours)",
    )
    top_clearance_scale: float = Field(
        default=0.005,
        gt=0,
        description="top reach: the blocked top grasp's decay length, m (ours)",
    )
    side_blocked: float = Field(
        default=20.0,
        ge=0,
        description="side reach: cost-to-go while the planner finds no side grasp of cube A, as "
        "top_clearance's for a blocked top grasp (ours)",
    )
    obstacle: float = Field(
        default=1.0,
        ge=0,
        description="every action: per clearance point of the arm and hand, of exp(-clearance / "
        "obstacle_scale) to the shelf's plate and post (ours)",
    )
    obstacle_scale: float = Field(
        default=0.01,
        gt=0,
        description="shelf clearance: decay length, m (ours)",
    )
    table: float = Field(
        default=1.0,
        ge=0,
        description="every action: per fingertip, of exp(-height above the table top / "
        "table_scale) (ours)",
    )
    table_scale: float = Field(
        default=0.01,
        gt=0,
        description="table term: decay length, m (ours)",
    )
    table_top: float = Field(
        default=1.0,
        description="the table top's height, m (the scene's; reference 1.0)",
    )
    limits: float = Field(
        default=2.0,
        ge=0,
        description="every action: per arm joint, of relu(limit_margin - room to its nearer limit)"
        " / limit_margin (ours: the null space drifted onto the limits)",
    )
    limit_margin: float = Field(
        default=0.3,
        gt=0,
        description="joint-limit term: the room to a limit below which it counts, rad (ours)",
    )
    joint_limits: tuple[tuple[float, float], ...] = Field(
        default=JOINT_LIMITS,
        description="the seven arm joints' position limits (lo, hi), rad (Franka's datasheet, per "
        "REFERENCE.md)",
    )
    joint_speed: float = Field(
        default=0.06,
        ge=0,
        description="every action: per rad^2/s^2 of the arm's sum of squared joint velocities, "
        "MPPI's usual control cost (ours)",
    )

    @classmethod
    def for_scene(cls, scene: SceneConfig, **overrides: Any) -> CostWeights:
        """Weights with the geometry (cube, stick, table) taken from a scene config."""
        geometry: dict[str, Any] = {
            "cube_edge": scene.cube_edge,
            "stick_radius": scene.stick_radius,
            "stick_half_length": scene.stick_half_length,
            "stick_axis": (1.0, 0.0, 0.0),
            "table_top": scene.table_top,
        }
        return cls(**{**geometry, **overrides})


def gripper_opening(traj: Trajectory, w: CostWeights) -> Array:
    """Fingertip gap over the full opening, (K, T), 0 closed .. 1 open (clipped)."""
    gap = row_norm(traj.s(SENSOR_FINGER_LEFT_POS) - traj.s(SENSOR_FINGER_RIGHT_POS))
    return np.asarray(np.clip(gap / w.max_gap, 0.0, 1.0))


def _reach_target(traj: Trajectory, w: CostWeights) -> Array:
    return traj.s(SENSOR_CUBE_A_POS) + np.array([0.0, 0.0, w.reach_offset])


def finger_face_misalignment(traj: Trajectory, cube_axes: Array | None = None) -> Array:
    """min_j (1 - |y_ee . a_j|) over cube A's axes a_j, (K, T) in [0, 1 - 1/sqrt 3]:
    0 when the fingers close along a face normal of cube A. ``cube_axes``
    (K, T, 3, 3), cube A's rotation matrices, if the caller has them."""
    y_ee = quat_y_axis(traj.s(SENSOR_EE_QUAT))
    axes = quat_to_mat(traj.s(SENSOR_CUBE_A_QUAT)) if cube_axes is None else cube_axes
    dots = np.abs(np.einsum("...a,...aj->...j", y_ee, axes))
    return np.asarray(1.0 - dots.max(axis=-1))


def ee_speed(traj: Trajectory) -> Array:
    """Grasp-point speed (K, T) in m/s by finite differences over the horizon
    (step 0 repeats the speed of step 1)."""
    ee = traj.s(SENSOR_EE_POS)
    v = row_norm(np.diff(ee, axis=1)) / traj.dt
    return np.asarray(np.concatenate([v[:, :1], v], axis=1))


def reach_cost(
    traj: Trajectory, env: EnvState, psi: float, w: CostWeights, side: SideGrasp | None = None
) -> Array:
    """C_reach(ee, A, psi), (K, T): distance to the reach target plus |tilt cosine - psi|,
    plus (ours) w_slow |v_ee| exp(-dist / slow_scale): arrive at rest, so that
    the pick does not start with the hand still moving, and an approach rule.

    Without ``side`` (the top grasp): psi w_hover a max(z_target + hover - z_ee, 0)
    with a = xy distance over ``reach_near`` clipped to 1: come down only once
    centred over the cube, or a finger pad lands on the cube's top. (Ours) plus
    psi w_hover_far clip(xy / reach_near - 1, 0, 1) max(...): from one to two
    ``reach_near`` off the cube the gate grows to w_hover + w_hover_far (45 per m).
    The hover gate alone (5 per m) is weaker than the reach term's pull down
    (about 6 per m at a 3 to 4 cm offset): a cube moved beside the descending
    hand got a finger pad on its edge, and the hand pushed it across the table
    for 5 to 10 s (reactive seeds 3, 10, 12, 18, 35, 36; seed 14 lost it).
    Within ``reach_near`` the gate is unchanged, so a centred descent is too. With a
    planned side grasp (``side_grasp``) the distance runs through its
    pre-grasp point instead (``side_approach``)."""
    ee = traj.s(SENSOR_EE_POS)
    target = _reach_target(traj, w)
    offset = ee - target
    dist = row_norm(offset)
    cube_axes = quat_to_mat(traj.s(SENSOR_CUBE_A_QUAT))
    cos = abs_cosine(traj.s(SENSOR_EE_ZAXIS), cube_axes[..., :, 2])
    slow = ee_speed(traj) * exp(-dist / w.reach_slow_scale)
    face = w.face * finger_face_misalignment(traj, cube_axes) if w.face > 0 else 0.0
    cost = w.tilt * np.abs(cos - psi) + face + w.reach_slow * slow
    if side is None:
        xy = row_norm(offset[..., :2]) / w.reach_near
        gate = w.reach_hover * np.clip(xy, 0, 1)
        if w.reach_hover_far > 0:
            gate = gate + w.reach_hover_far * np.clip(xy - 1.0, 0, 1)
        low = np.maximum(target[..., 2] + w.reach_hover_height - ee[..., 2], 0.0)
        return np.asarray(cost + w.reach * dist + psi * gate * low)
    funnel, guide = side_approach(traj, offset, side, w)
    return np.asarray(cost + w.reach * funnel + w.side_guide * guide)


def side_approach(
    traj: Trajectory, offset: Array, side: SideGrasp, w: CostWeights
) -> tuple[Array, Array]:
    """The side grasp's approach (ours): a distance through the pre-grasp point (m) and a
    joint-space guide (rad^2), both (K, T), from the grasp point's offset (K, T, 3)
    to the reach target.

    With s the distance back along the planned approach, l the distance off
    its line and f = clip((l - ``side_gate_dead``) / ``side_gate_near``, 0, 1)
    (a centimetre off the line is free: the open fingers leave 1.5 cm either
    side of the cube, and a hand that cannot line up exactly stalled 2 cm
    short, where f > 0 made every step in cost more): the distance is
    (1 - f) s + f (|p_ee - p_pre| + standoff), so s on the line and the way
    through the pre-grasp point p_pre off it (the top's hover gate along the
    approach line: the plate is in the straight way, and a finger coming in
    off the line lands on the cube); the two agree at p_pre. The guide is
    min(l / ``side_guide_fade``, 1) |q - q_ref(s)|^2 towards the planned
    pre-grasp joints, moving to the grasp joints as s falls (q_ref = q_grasp
    + min(s / standoff, 1) (q_pre - q_grasp)): it brings the arm through the
    wrist turn onto the line, where it fades.
    """
    back = -side.approach
    along = dot(offset, back)
    off_line = row_norm(offset - along[..., None] * back)
    f = np.clip((off_line - w.side_gate_dead) / w.side_gate_near, 0, 1)
    via_pre = row_norm(offset - side.standoff * back) + side.standoff
    funnel = (1.0 - f) * row_norm(offset) + f * via_pre
    lam = np.clip(along / side.standoff, 0.0, 1.0)[..., None]
    q_ref = side.q_grasp + lam * (side.q_pre - side.q_grasp)
    n = len(side.q_grasp)
    fade = np.clip(off_line / w.side_guide_fade, 0, 1)
    guide = fade * ((traj.qpos[..., :n] - q_ref) ** 2).sum(-1)
    return np.asarray(funnel), np.asarray(guide)


def top_clearance_cost(
    traj: Trajectory, env: EnvState, w: CostWeights, planner: SideGraspPlanner
) -> Array:
    """(Ours) the top grasp's cost-to-go for a blocked target, (K, T), the same at every
    step: w exp(-max(c, 0) / scale) with c the signed distance (m) of the robot's
    geoms at the IK joints of a top grasp of cube A to the shelf (a vertical hand, or,
    when that comes near it and no side grasp is found, one leaning away from it;
    ``SideGraspPlanner.top_clearance``, for ``start_cube_poses``).
    Under the plate c < 0 (link 7 is in it): the 0.16 s horizon cannot see that the
    top grasp ends there, and without it the top alternative kept the weight while
    its hand rested at the plate's edge. Beside the stand the vertical hand's wrist
    is in the plate too, but a hand leaning 20 to 30 degrees clears it (c > 0)."""
    return np.full(traj.sensor.shape[:2], top_clearance_value(traj, env, w, planner))


def top_clearance_value(
    traj: Trajectory, env: EnvState, w: CostWeights, planner: SideGraspPlanner
) -> float:
    """:func:`top_clearance_cost`'s one value (0 without weight or obstacles). A leaning
    hand counts only while no side grasp is found: the top reach aims at a vertical
    hand and leans only as far as the shelf's clearance term pushes it, slower than a
    planned side grasp (cube A against the stand's +y face: with the lean counted the
    top alternative took the weight from the side grasp and placed in 15 s or not at
    all, against 7 to 8 s from the side)."""
    if w.top_clearance == 0 or not planner.obstacle_geoms:
        return 0.0
    poses = start_cube_poses(traj, env)
    c = planner.top_clearance(poses[0], poses[1], planner.plan(*poses) is None)
    return w.top_clearance * math.exp(-max(c, 0.0) / w.top_clearance_scale)


def obstacle_cost(traj: Trajectory, w: CostWeights, obstacles: tuple[Box, ...]) -> Array:
    """(Ours) w_obstacle sum_p exp(-max(c_p, 0) / scale) over the robot's clearance points
    (obstacles.py) to the shelf's plate and post, (K, T). The rollout model lets only
    the hand collide; the arm links would pass through the plate in a rollout."""
    elbow, wrist, flange = (traj.s(n) for n in SENSOR_ARM_POINTS)
    rot = quat_to_mat(traj.s(SENSOR_EE_QUAT))
    pts = clearance_points(
        elbow, wrist, flange, traj.s(SENSOR_EE_POS), rot, w.hand_back, w.hand_half_width
    )
    c = clearance(pts, np.asarray(POINT_RADII), obstacles)
    return np.asarray(w.obstacle * exp(-np.maximum(c, 0.0) / w.obstacle_scale).sum(axis=-1))


def start_cube_poses(traj: Trajectory, env: EnvState) -> tuple[Array, Array, Array, Array]:
    """Cube A's and B's positions (3,) and quaternions (4,) at the rollouts' start: from
    ``env`` (``CUBE_POSE_SENSORS``, as the world and the bridge's State extras carry
    them), so that every slice of a batch and every process plans for the same poses;
    without them, the first sample's first step."""
    if all(n in env.values for n in CUBE_POSE_SENSORS):
        a_pos, a_quat, b_pos, b_quat = (np.asarray(env.values[n]) for n in CUBE_POSE_SENSORS)
    else:
        a_pos, a_quat, b_pos, b_quat = (traj.s(n)[0, 0] for n in CUBE_POSE_SENSORS)
    return a_pos, a_quat, b_pos, b_quat


def side_plan_for(traj: Trajectory, env: EnvState, planner: SideGraspPlanner) -> SideGrasp | None:
    """The planner's side grasp for the cube poses of the rollouts' start state."""
    return planner.plan(*start_cube_poses(traj, env))


def pick_cost(traj: Trajectory, env: EnvState, w: CostWeights) -> Array:
    """C_pick, (K, T): close the gripper while the grasp point stays, at rest, at the
    reach target."""
    dist = row_norm(traj.s(SENSOR_EE_POS) - _reach_target(traj, w))
    return np.asarray(
        w.gripper * gripper_opening(traj, w) + w.pick_reach * dist + w.pick_still * ee_speed(traj)
    )


def preplace_cost(traj: Trajectory, env: EnvState, w: CostWeights) -> Array:
    """C_preplace = C_dist + C_ori (+ keep-closed term), (K, T)."""
    target = traj.s(SENSOR_CUBE_B_POS) + np.array([0.0, 0.0, w.preplace_height])
    dist = row_norm(traj.s(SENSOR_CUBE_A_POS) - target)
    ori = symmetric_orientation_error(traj.s(SENSOR_CUBE_A_QUAT), traj.s(SENSOR_CUBE_B_QUAT))
    hold = gripper_opening(traj, w)
    a = traj.s(SENSOR_CUBE_A_POS)
    d_xy = row_norm(a[..., :2] - target[..., :2])
    away = d_xy / w.preplace_near
    if w.preplace_ori_near > 0:
        away = np.maximum(away, ori / w.preplace_ori_near)
    away = np.clip(away, 0, 1)
    low = np.maximum(target[..., 2] + w.preplace_hover - a[..., 2], 0.0)
    return np.asarray(
        w.preplace_dist * dist
        + w.preplace_ori * ori
        + w.preplace_hold * hold
        + w.preplace_lift * away * low
    )


def place_cost(traj: Trajectory, env: EnvState, w: CostWeights) -> Array:
    """C_place, (K, T): open the gripper while cube A stays on cube B's top."""
    target = traj.s(SENSOR_CUBE_B_POS) + np.array([0.0, 0.0, w.cube_edge])
    dist = row_norm(traj.s(SENSOR_CUBE_A_POS) - target)
    return np.asarray(w.gripper * (1.0 - gripper_opening(traj, w)) + w.place * dist)


def stick_prediction(traj: Trajectory, env: EnvState) -> tuple[Array, Array] | None:
    """The stick centre after each step at constant velocity, (T, 3), and its velocity (3,)
    (m/s); None if unknown."""
    if ENV_STICK_POS not in env.values:
        return None
    pos = np.asarray(env.values[ENV_STICK_POS], float).reshape(3)
    vel = np.asarray(env.values.get(ENV_STICK_VEL, np.zeros(3)), float).reshape(3)
    steps = np.arange(1, traj.sensor.shape[1] + 1, dtype=float)[:, None]
    return np.asarray(pos + vel * steps * traj.dt), vel


def robot_capsules(traj: Trajectory, w: CostWeights) -> tuple[Array, Array, Array]:
    """The robot from the elbow to the fingertips as capsules: ends (K, T, S, 3) twice, radii (S,).

    Elbow -> wrist -> flange -> grasp point (radius ``arm_radius``), the
    hand's crosswise capsule (``hand_half_width`` either side along the
    hand's y axis, ``hand_back`` behind the grasp point, ``hand_radius``)
    and the two fingertips as points.
    """
    elbow, wrist, flange = (traj.s(n) for n in SENSOR_ARM_POINTS)
    ee = traj.s(SENSOR_EE_POS)
    tips = (traj.s(SENSOR_FINGER_LEFT_POS), traj.s(SENSOR_FINGER_RIGHT_POS))
    rot = quat_to_mat(traj.s(SENSOR_EE_QUAT))
    centre = ee - w.hand_back * rot[..., :, 2]
    across = w.hand_half_width * rot[..., :, 1]
    starts = np.stack([elbow, wrist, flange, centre - across, *tips], axis=-2)
    ends = np.stack([wrist, flange, ee, centre + across, *tips], axis=-2)
    radii = np.array([w.arm_radius] * 3 + [w.hand_radius, 0.0, 0.0])
    return starts, ends, radii


def stick_gap(
    starts: Array, ends: Array, a: Array, b: Array, vel: Array, shadow: float
) -> tuple[Array, Array]:
    """Axis-to-axis gap between robot capsules [starts, ends] (K, T, S, 3) and the stick
    [a, b] (T, 3) in metres, and the weight of each gap (K, T, S) in [0, 1].

    Without ``shadow`` (s) or with the stick at rest: the 3-D segment
    distance, weight 1. With it, a capsule ahead of the stick along its
    motion u is in the stick's *shadow*: its gap is measured in the plane
    normal to u (what it has to clear before the stick arrives) with weight
    exp(-ahead / (|v| shadow)), ahead the distance along u; behind the stick
    the 3-D distance counts. Running ahead of the stick then lowers the cost
    only slowly, leaving the band sideways (over or under the stick) at once.
    """
    a_, b_ = a[None, :, None, :], b[None, :, None, :]
    dist3 = segment_segment_distance(starts, ends, a_, b_)
    speed = float(norm(vel))
    if shadow <= 0 or speed < 1e-9:
        return dist3, np.ones_like(dist3)
    u = vel / speed

    def flat(x: Array) -> Array:
        return np.asarray(x - np.sum(x * u, axis=-1, keepdims=True) * u)

    s, t = segment_segment_closest(flat(starts), flat(ends), flat(a_), flat(b_))
    near = starts + s[..., None] * (ends - starts)
    ahead = np.sum((near - 0.5 * (a_ + b_)) * u, axis=-1)
    gap_flat = row_norm(flat(near) - flat(a_ + t[..., None] * (b_ - a_)))
    in_shadow = ahead > 0
    gap = np.where(in_shadow, gap_flat, dist3)
    weight = np.where(in_shadow, exp(-np.maximum(ahead, 0.0) / (speed * shadow)), 1.0)
    return np.asarray(gap), np.asarray(weight)


def collision_cost(
    traj: Trajectory, env: EnvState, w: CostWeights, obstacles: tuple[Box, ...] = ()
) -> Array:
    """Moving-stick avoidance for the arm, hand and fingertips, table avoidance for the
    fingertips, clearance to the shelf's ``obstacles`` for the arm and hand, the joint
    limits and speeds, (K, T): the action-independent term, the same for every action."""
    tips = (traj.s(SENSOR_FINGER_LEFT_POS), traj.s(SENSOR_FINGER_RIGHT_POS))
    cost = np.zeros(tips[0].shape[:2])
    stick = stick_prediction(traj, env)
    if stick is not None and w.stick > 0:
        centre, vel = stick
        axis = stick_half_axis(w)
        starts, ends, radii = robot_capsules(traj, w)
        gap, weight = stick_gap(starts, ends, centre - axis, centre + axis, vel, w.stick_shadow)
        clear = np.maximum(gap - radii - w.stick_radius, 0.0)
        cost += w.stick * (weight * exp(-clear / w.stick_scale)).sum(axis=-1)
    if w.table > 0:
        left, right = (exp(-np.maximum(p[..., 2] - w.table_top, 0.0) / w.table_scale) for p in tips)
        cost += w.table * (left + right)
    if obstacles and w.obstacle > 0:
        cost += obstacle_cost(traj, w, obstacles)
    if w.limits > 0:
        cost += w.limits * joint_limit_margin(traj.qpos, w)
    if w.joint_speed > 0:
        cost += w.joint_speed * joint_speed_squared(traj.qvel, w)
    return cost


def stick_half_axis(w: CostWeights) -> Array:
    """The stick's half axis (3,) m: ``stick_axis`` scaled to ``stick_half_length``."""
    axis = np.asarray(w.stick_axis, float)
    return np.asarray(axis / max(float(norm(axis)), 1e-9) * w.stick_half_length)


def joint_speed_squared(qvel: Array, w: CostWeights) -> Array:
    """sum_j qdot_j^2 over the arm joints, (K, T) in rad^2/s^2 from qvel (K, T, nv) whose
    first len(joint_limits) entries are the arm's."""
    n = len(w.joint_limits)
    if qvel.shape[-1] < n:
        raise ValueError(f"qvel has {qvel.shape[-1]} entries, the arm needs {n}")
    return np.asarray((qvel[..., :n] ** 2).sum(axis=-1))


def joint_limit_margin(qpos: Array, w: CostWeights) -> Array:
    """sum_j relu(margin - min(q_j - lo_j, hi_j - q_j)) / margin over the arm joints,
    (K, T) from qpos (K, T, nq) whose first len(joint_limits) entries are the arm's."""
    lim = np.asarray(w.joint_limits, float)
    if qpos.shape[-1] < len(lim):
        raise ValueError(f"qpos has {qpos.shape[-1]} entries, the arm needs {len(lim)}")
    q = qpos[..., : len(lim)]
    room = np.minimum(q - lim[:, 0], lim[:, 1] - q)
    return np.asarray(np.maximum(w.limit_margin - room, 0.0).sum(axis=-1) / w.limit_margin)


def _zeros(traj: Trajectory) -> Array:
    return np.zeros(traj.sensor.shape[:2])


@dataclass(frozen=True)
class TaskCost:
    """An action's own term, a CostFn: ``reach`` (the grasp ``grasp`` with its ``psi``;
    with ``side_planner``, a side reach through its planned approach, or with the
    ``side_blocked`` cost-to-go when no side grasp is found, and a top reach with the
    blocked column's cost-to-go), ``pick``, ``prePlace`` or ``place``.

    Computed by the compiled kernels (kernels.py); :meth:`reference` is the same term by
    this module's numpy functions."""

    action: str
    weights: CostWeights
    psi: float = 1.0
    grasp: str = "top"
    side_planner: SideGraspPlanner | None = None

    @cached_property
    def _w(self) -> kernels.Weights:
        return kernels.weights_of(self.weights)

    def add(self, traj: Trajectory, env: EnvState, out: Array) -> None:
        """Add the term of ``traj`` to ``out`` (K, T)."""
        s, ix, w, dt = traj.sensor, kernels.sensors_of(traj.layout), self._w, traj.dt
        if self.action == "reach":
            planner = self.side_planner
            side = None
            if planner is not None and self.grasp == "side":
                side = side_plan_for(traj, env, planner)
            if side is None:
                kernels.reach_top(s, ix, self.psi, dt, w, out)
                if planner is not None and self.grasp == "side":
                    out += self.weights.side_blocked
            else:
                q_grasp, q_pre = np.asarray(side.q_grasp, float), np.asarray(side.q_pre, float)
                kernels.reach_side(
                    s, traj.qpos, ix, self.psi, dt, w, np.asarray(side.approach, float),
                    float(side.standoff), q_grasp, q_pre, out,
                )  # fmt: skip
            if planner is not None and self.grasp == "top":
                out += top_clearance_value(traj, env, self.weights, planner)
        elif self.action == "pick":
            kernels.pick(s, ix, dt, w, out)
        elif self.action == "prePlace":
            kernels.preplace(s, ix, w, out)
        else:
            kernels.place(s, ix, w, out)

    def __call__(self, traj: Trajectory, env: EnvState) -> Array:
        """(K, T) step costs of ``traj``."""
        out = _zeros(traj)
        self.add(traj, env, out)
        return out

    def reference(self, traj: Trajectory, env: EnvState) -> Array:
        """The term by the numpy formulas (reach_cost, pick_cost, ...): (K, T)."""
        w, planner = self.weights, self.side_planner
        if self.action == "reach":
            if planner is None:
                return reach_cost(traj, env, self.psi, w)
            if self.grasp == "top":
                return reach_cost(traj, env, self.psi, w) + top_clearance_cost(
                    traj, env, w, planner
                )
            side = side_plan_for(traj, env, planner)
            blocked = w.side_blocked if side is None else 0.0
            return reach_cost(traj, env, self.psi, w, side) + blocked
        if self.action == "pick":
            return pick_cost(traj, env, w)
        if self.action == "prePlace":
            return preplace_cost(traj, env, w)
        return place_cost(traj, env, w)


@dataclass(frozen=True)
class CollisionCost:
    """The action-independent term (:func:`collision_cost`), a CostFn: the same for every
    action with the same weights and obstacles, so an evaluator computes it once for
    all the samples of those actions. Compiled; :meth:`reference` is the numpy one."""

    weights: CostWeights
    obstacles: tuple[Box, ...] = ()

    @cached_property
    def _args(self) -> tuple[kernels.Weights, Array, Array, Array, Array]:
        w = self.weights
        boxes = np.array([(*b.centre, *b.half) for b in self.obstacles], float).reshape(-1, 6)
        half = stick_half_axis(w)
        return (
            kernels.weights_of(w),
            half,
            boxes,
            np.asarray(POINT_RADII, float),
            np.asarray(w.joint_limits, float),
        )

    def add(self, traj: Trajectory, env: EnvState, out: Array) -> None:
        """Add the term of ``traj`` to ``out`` (K, T)."""
        w, half, boxes, radii, limits = self._args
        if limits.shape[0] > traj.qpos.shape[-1] or limits.shape[0] > traj.qvel.shape[-1]:
            raise ValueError(f"qpos / qvel have fewer entries than the arm's {len(limits)}")
        stick = np.zeros(10)
        known = stick_prediction(traj, env)
        if known is not None:
            stick[0] = 1.0
            stick[1:4] = np.asarray(env.values[ENV_STICK_POS], float).reshape(3)
            stick[4:7] = known[1]
            stick[7:10] = half
        kernels.collision(
            traj.sensor, traj.qpos, traj.qvel, kernels.sensors_of(traj.layout), traj.dt, w,
            stick, boxes, radii, limits, out,
        )  # fmt: skip

    def __call__(self, traj: Trajectory, env: EnvState) -> Array:
        """(K, T) step costs of ``traj``."""
        out = _zeros(traj)
        self.add(traj, env, out)
        return out

    def reference(self, traj: Trajectory, env: EnvState) -> Array:
        """The term by the numpy formulas (:func:`collision_cost`): (K, T)."""
        return collision_cost(traj, env, self.weights, self.obstacles)


@dataclass(frozen=True)
class PickPlaceCost:
    """A CostFn: the action's ``task`` term plus the avoidance term ``shared`` (None when
    the action's params say ``collision=False``); ``params``: the spec's."""

    task: TaskCost
    shared: CollisionCost | None
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def action(self) -> str:
        return self.task.action

    def __call__(self, traj: Trajectory, env: EnvState) -> Array:
        """(K, T) step costs of ``traj``; finite for finite states."""
        out = self.task(traj, env)
        if self.shared is not None:
            self.shared.add(traj, env, out)
        return out

    def reference(self, traj: Trajectory, env: EnvState) -> Array:
        """The same by the numpy formulas."""
        out = self.task.reference(traj, env)
        return out if self.shared is None else out + self.shared.reference(traj, env)

    def terms(self, traj: Trajectory, env: EnvState) -> dict[str, Array]:
        """``{<action>: its task term, "collision": the avoidance term}``, each (K, T);
        they add up to :meth:`__call__`."""
        out = {self.action: self.task(traj, env)}
        if self.shared is not None:
            out["collision"] = self.shared(traj, env)
        return out


def _grasp(params: Mapping[str, Any], w: CostWeights) -> tuple[str, float]:
    """The grasp name and its psi: ``top`` 1, ``side`` ``w.side_psi``, or a float ``psi``
    (named ``top`` at 1, else ``side``)."""
    if "psi" in params:
        psi = float(params["psi"])
        return ("top" if psi >= 1.0 else "side"), psi
    grasp = params.get("grasp", "top")
    if grasp not in GRASPS:
        raise ValueError(f"unknown grasp {grasp!r}; known: {', '.join(GRASPS)}")
    return grasp, (1.0 if grasp == "top" else w.side_psi)


_PARAMS: dict[str, frozenset[str]] = {
    "reach": frozenset({"grasp", "psi", "collision", "obj", "noise", "samples"}),
    "pick": frozenset({"collision", "obj", "noise", "samples"}),
    "prePlace": frozenset({"collision", "obj", "noise", "samples"}),
    "place": frozenset({"collision", "obj", "noise", "samples"}),
}


def build_cost(
    spec: CostSpec,
    weights: CostWeights | None = None,
    obstacles: tuple[Box, ...] = (),
    side_planner: SideGraspPlanner | None = None,
) -> PickPlaceCost:
    """The CostFn for a symbolic action: ``reach`` / ``pick`` / ``prePlace`` / ``place``.

    Params: ``reach`` takes ``grasp="top" | "side"`` (psi 1 / ``side_psi``)
    or a float ``psi``; every action takes ``collision: bool`` (default
    True), an ignored ``obj`` name (the scene has one cube to move) and
    ``noise`` and ``samples``, the alternative's sampling scale and count, which
    the scenario's binding reads and the cost ignores (``PickPlaceScenario.sampled``).
    ``obstacles``: the shelf's boxes (the clearance term); ``side_planner``:
    where a side reach aims (its approach funnel and joint guide; with no grasp
    found, the ``side_blocked`` cost-to-go) and whether a top grasp is blocked
    (the top reach's cost-to-go); without it a side reach is the tilt term with
    the top's hover gate scaled by psi. Raises ``KeyError`` for unknown actions
    and ``ValueError`` for unknown params, both naming the
    valid ones.
    """
    w = weights or CostWeights()
    if spec.action not in _PARAMS:
        raise KeyError(f"unknown pick-place action {spec.action!r}; known: {', '.join(ACTIONS)}")
    params = dict(spec.params)
    extra = set(params) - _PARAMS[spec.action]
    if extra:
        known = ", ".join(sorted(_PARAMS[spec.action]))
        raise ValueError(f"unknown params {sorted(extra)} for {spec.action!r}; known: {known}")
    collision = bool(params.get("collision", True))
    grasp, psi = _grasp(params, w) if spec.action == "reach" else ("top", 1.0)
    task = TaskCost(spec.action, w, psi, grasp, side_planner)
    return PickPlaceCost(task, CollisionCost(w, obstacles) if collision else None, params)
