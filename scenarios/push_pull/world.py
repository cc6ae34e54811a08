"""The push-pull world: the faithful MuJoCo model stepped at its fine timestep.

It owns the dynamic obstacle and maps its state to the rollout model's
(:func:`world_to_rollout`). ``qpos (9,)``: robot x, y; box x, y, z, quaternion w x y z;
``qvel (8,)``; ``ctrl (3,)``: robot vx, vy (m/s), suction in [0, 1]. The extras of a
reading, the disturbances and the obstacle's bounce: docs/scenarios.md, "Push-pull world".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ...core.brake import VelocityBrake
from ...core.numerics import dot, norm
from ...core.scenario import FieldError, Reading
from ...core.types import Array, EnvState
from ...schemas.messages import Disturbance
from ..rotations import yaw_of, yaw_quat
from .cases import Start, StartError, circle_box_gap, corners, validate_start
from .config import ArenaConfig
from .model import build_spec
from .observer import GoalErrors, goal_errors


def world_to_rollout(qpos: Array, qvel: Array) -> tuple[Array, Array]:
    """World qpos (9,) / qvel (8,) -> rollout qpos (5,) [rx, ry, bx, by, yaw] and qvel (5,).

    World layout: robot x, y; box free joint (x y z, quat w x y z) and its
    velocity (linear world frame, angular body frame). Works on any source of
    a world state (the local world, or a State message from a bridge).
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.asarray(qvel, dtype=np.float64)
    if qpos.shape != (9,) or qvel.shape != (8,):
        raise ValueError(
            f"push-pull world state must be qpos (9,), qvel (8,); got {qpos.shape}, {qvel.shape}"
        )
    w, x, y, z = qpos[5:9]
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    rq = np.array([qpos[0], qpos[1], qpos[2], qpos[3], yaw])
    rv = np.array([qvel[0], qvel[1], qvel[2], qvel[3], qvel[7]])
    return rq, rv


@dataclass
class ContactCounter:
    """Steps and episodes of contact between named geoms."""

    steps: int = 0
    touched: bool = False
    pairs: set[tuple[str, str]] = field(default_factory=set)


class PushPullWorld:
    """The simulated world of one episode."""

    def __init__(self, cfg: ArenaConfig, start: Start) -> None:
        self.cfg = cfg
        self.model = build_spec(cfg, "world", goal=start.goal).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._robot_geom = m.geom("robot").id
        self._box_geom = m.geom("box").id
        self._dyn_geom = m.geom("dyn_obstacle").id
        self._dyn_mocap = m.body_mocapid[m.body("dyn_obstacle").id]
        self._box_qadr = m.jnt_qposadr[m.joint("box").id]
        self._box_vadr = m.jnt_dofadr[m.joint("box").id]
        self.obstacle_contacts = ContactCounter()
        self._brake: VelocityBrake | None = None
        self.reset(start)

    def reset(self, start: Start) -> None:
        """Put robot, box and obstacle at the start; time 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.start = start
        self.goal = np.asarray(start.goal, dtype=np.float64)
        d = self.data
        d.qpos[0:2] = start.robot
        q = self._box_qadr
        d.qpos[q : q + 3] = (*start.box, self.cfg.box_size[2] / 2)
        d.qpos[q + 3 : q + 7] = yaw_quat(start.box_yaw)
        d.mocap_pos[self._dyn_mocap, :2] = start.dyn_pos
        self.dyn_vel = start.dyn_speed * np.array(
            [np.cos(start.dyn_heading), np.sin(start.dyn_heading)]
        )
        self.obstacle_contacts = ContactCounter()
        mujoco.mj_forward(self.model, d)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def robot_pos(self) -> Array:
        return np.array(self.data.qpos[0:2])

    def box_pos(self) -> Array:
        q = self._box_qadr
        return np.array(self.data.qpos[q : q + 3])

    def box_quat(self) -> Array:
        q = self._box_qadr
        return np.array(self.data.qpos[q + 3 : q + 7])

    def box_yaw(self) -> float:
        w, x, y, z = self.box_quat()
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    def dyn_pos(self) -> Array:
        return np.array(self.data.mocap_pos[self._dyn_mocap, :2])

    def errors(self) -> GoalErrors:
        return goal_errors(self.box_pos(), self.box_quat(), self.goal)

    def _move_obstacle(self, dt: float) -> None:
        p = self.data.mocap_pos[self._dyn_mocap]
        half = self.cfg.dyn_obstacle_size[0] / 2
        lim = self.cfg.wall_inner - half
        p[:2] += self.dyn_vel * dt
        for axis in range(2):
            if abs(p[axis]) > lim:
                p[axis] = np.sign(p[axis]) * lim
                self.dyn_vel[axis] = -self.dyn_vel[axis]

    def _scan_obstacle_contacts(self) -> None:
        """One pass over the contacts after a step: count robot-obstacle contacts, and
        reverse the obstacle's velocity along any contact pushing harder than the limit."""
        d, m = self.data, self.model
        force = np.zeros(6)
        hit = False
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._dyn_geom not in (g1, g2):
                continue
            if c.dist <= 0 and self._robot_geom in (g1, g2):
                hit = True
            mujoco.mj_contactForce(m, d, i, force)
            if force[0] <= self.cfg.dyn_obstacle_max_force:
                continue
            normal = np.array(c.frame[:2])  # from geom1 to geom2
            if g2 == self._dyn_geom:
                normal = -normal  # now from the obstacle towards the other geom
            n = float(norm(normal))
            if n < 1e-9:
                continue
            normal /= n
            into = float(dot(self.dyn_vel, normal))
            if into > 0:
                self.dyn_vel -= 2 * into * normal
        if hit:
            self.obstacle_contacts.steps += 1
            self.obstacle_contacts.touched = True

    def step(self, ctrl: Array, duration: float) -> None:
        """Hold ``ctrl`` [vx, vy, suction] for ``duration`` seconds of sim time."""
        self._advance(ctrl, duration, None)

    def brake(self, hold: Array, duration: float) -> None:
        """``hold`` for ``duration`` s, the robot's two drives braking at their force
        limit (200 N on 10 kg by default) until it stands."""
        if self._brake is None:
            self._brake = VelocityBrake(self.model)
        self._advance(hold, duration, self._brake)

    def _advance(self, ctrl: Array, duration: float, brake: VelocityBrake | None) -> None:
        self.data.ctrl[:] = ctrl
        n = max(1, int(round(duration / self.model.opt.timestep)))
        for _ in range(n):
            if brake is not None:
                self.data.ctrl[:] = brake.ctrl(self.data, ctrl)
            self._move_obstacle(self.model.opt.timestep)
            mujoco.mj_step(self.model, self.data)
            self._scan_obstacle_contacts()

    def env(self) -> EnvState:
        """Goal and dynamic obstacle for the costs."""
        return EnvState(
            time=self.time,
            values={
                "goal": self.goal.copy(),
                "dyn_pos": self.dyn_pos(),
                "dyn_vel": self.dyn_vel.copy(),
            },
        )

    def rollout_qpos_qvel(self) -> tuple[Array, Array]:
        """The rollout model's qpos [rx, ry, bx, by, yaw] and qvel [vrx, vry, vbx, vby, wz]."""
        return world_to_rollout(self.data.qpos, self.data.qvel)

    # -- the World contract -------------------------------------------------------
    def read(self) -> Reading:
        """``qpos (9,)``, ``qvel (8,)``, the extras of the module table, sim time s."""
        d = self.data
        extras: dict[str, Array] = {
            "goal": self.goal[:2].astype(np.float64).copy(),
            "box_pose": np.concatenate([self.box_pos(), self.box_quat()]),
            "robot_pos": self.robot_pos(),
            "dyn_pos": self.dyn_pos(),
            "dyn_vel": np.asarray(self.dyn_vel[:2], dtype=np.float64).copy(),
            "contacts": np.array([float(self.obstacle_contacts.steps)]),
        }
        return np.array(d.qpos), np.array(d.qvel), extras, self.time

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """See the module docstring; :class:`FieldError` names ``target`` or ``pose``."""
        kind, target = disturbance.kind, disturbance.target
        if kind in ("move_object", "steal"):
            if target != "box":
                raise FieldError("target", f"{kind} applies to 'box', not {target!r}")
            self._move_box(disturbance)
        elif target != "dyn_obstacle":
            raise FieldError("target", f"{kind} applies to 'dyn_obstacle', not {target!r}")
        elif kind == "start_obstacle":
            if disturbance.velocity is None:
                raise FieldError("velocity", "start_obstacle needs a velocity")
            if disturbance.pose is not None:
                self._place_obstacle(disturbance.pose)
            self.dyn_vel = np.asarray(disturbance.velocity[:2], dtype=np.float64).copy()
        else:
            self.dyn_vel = np.zeros(2)
        mujoco.mj_forward(self.model, self.data)

    def _move_box(self, disturbance: Disturbance) -> None:
        robot = (float(self.robot_pos()[0]), float(self.robot_pos()[1]))
        goal = (float(self.goal[0]), float(self.goal[1]))
        yaw = self.box_yaw()
        if disturbance.pose is not None:
            box = (float(disturbance.pose[0]), float(disturbance.pose[1]))
            if disturbance.pose.shape == (7,):
                yaw = yaw_of(disturbance.pose[3:7], "pose")
        else:
            free = [c for c in corners(self.cfg) if np.hypot(c[0] - goal[0], c[1] - goal[1]) > 1.0]
            box = max(free, key=lambda c: float(np.hypot(c[0] - robot[0], c[1] - robot[1])))
        try:
            validate_start(self.cfg, Start(robot=robot, box=box, goal=goal))
        except StartError as exc:
            raise FieldError("pose", exc.reason) from None
        dyn_half = np.asarray(self.cfg.dyn_obstacle_size[:2]) / 2
        if np.all(np.abs(self.dyn_pos() - np.asarray(box)) < dyn_half + self.cfg.box_half):
            raise FieldError("pose", "the box would be on the moving obstacle")
        q, v = self._box_qadr, self._box_vadr
        self.data.qpos[q : q + 3] = (box[0], box[1], self.cfg.box_size[2] / 2)
        self.data.qpos[q + 3 : q + 7] = yaw_quat(yaw)
        self.data.qvel[v : v + 6] = 0.0

    def _place_obstacle(self, pose: Array) -> None:
        """Put the moving obstacle at ``pose``'s x, y; clear of the walls, the robot, the
        box and the fixed obstacle (:class:`FieldError` naming ``pose`` otherwise)."""
        cfg = self.cfg
        half = np.asarray(cfg.dyn_obstacle_size[:2]) / 2
        lim = cfg.wall_inner - half[0]
        xy = np.asarray(pose[:2], dtype=np.float64)
        if not np.isfinite(xy).all() or np.any(np.abs(xy) > lim):
            raise FieldError("pose", f"obstacle position must satisfy |x|, |y| <= {lim:.3f} m")
        if circle_box_gap(self.robot_pos(), xy, half) < cfg.robot_radius:
            raise FieldError("pose", "the obstacle would be on the robot")
        if np.all(np.abs(self.box_pos()[:2] - xy) < half + cfg.box_half):
            raise FieldError("pose", "the obstacle would be on the box")
        fixed = np.asarray(cfg.fixed_obstacle_size[:2]) / 2
        if np.all(np.abs(np.asarray(cfg.fixed_obstacle_pos) - xy) < half + fixed):
            raise FieldError("pose", "the obstacle would be in the fixed obstacle")
        self.data.mocap_pos[self._dyn_mocap, :2] = xy

    def inside_arena(self) -> bool:
        """True while robot and box are within the walls (nothing tunnelled out)."""
        lim = self.cfg.wall_inner + 0.05
        return bool(
            np.all(np.abs(self.robot_pos()) < lim) and np.all(np.abs(self.box_pos()[:2]) < lim)
        )
