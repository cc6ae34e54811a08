"""The simulated push-pull robot: :class:`SimBridge` wraps a :class:`PushPullWorld`.

World state layout (see :func:`~m3p2i_aip.scenarios.push_pull.world.world_to_rollout`):
``qpos (9,)`` = robot x, y; box x, y, z, quaternion w x y z; ``qvel (8,)`` =
robot vx, vy; box linear (world frame) and angular (body frame) velocity.
``ctrl (3,)`` = robot vx, vy (m/s) and suction in [0, 1].

Extras published with every State:

==================  =======  ==============================================
name                shape    meaning
==================  =======  ==============================================
``goal``            (2,)     goal position of the box, m
``box_pose``        (7,)     box position (m) and quaternion w x y z
``robot_pos``       (2,)     robot position, m
``dyn_pos``         (2,)     dynamic obstacle position, m
``dyn_vel``         (2,)     dynamic obstacle velocity, m/s
``contacts``        (1,)     world steps with robot-obstacle contact so far
==================  =======  ==============================================
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from ...scenarios.push_pull.cases import StartError, corners, make_start, validate_start
from ...scenarios.push_pull.scenario import NAME, PushPullConfig
from ...scenarios.push_pull.world import PushPullWorld, Start
from ...scenarios.rotations import yaw_quat
from ...schemas.messages import Disturbance, ResetRequest
from .base import Array, BridgeError, RobotReading
from .stepped import SteppedWorldBridge

__all__ = ["SimBridge"]

_log = logging.getLogger("m3p2i.bridge.sim")
_START_FIELDS = {"robot": "robot_pose", "box": "box_pose", "goal": "goal_pose", "case": "case"}


def _yaw_of(quat: Array, field: str) -> float:
    """Yaw (rad) of a quaternion w x y z; the tilt is dropped (the box stays on the floor)."""
    n = float(np.linalg.norm(quat))
    if not n > 1e-9:
        raise BridgeError(field, "quaternion must not be zero")
    w, x, y, z = np.asarray(quat, dtype=np.float64) / n
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _xy(pose: Array) -> tuple[float, float]:
    return float(pose[0]), float(pose[1])


def _start_error(exc: StartError, fields: dict[str, str] | None = None) -> BridgeError:
    """A StartError as a BridgeError naming the request field."""
    field = (fields or _START_FIELDS).get(exc.field, exc.field)
    message = str(exc).split(": ", 1)[-1]
    return BridgeError(field, message)


class SimBridge(SteppedWorldBridge[PushPullWorld]):
    """A push-pull world stepped on demand (first implementation of :class:`RobotBridge`).

    Args:
        cfg: the push-pull configuration (arena geometry, timestep, ...).

    Reset builds a :class:`Start` from the request's case and seed
    (:func:`~m3p2i_aip.scenarios.push_pull.cases.make_start`), then applies the
    pose overrides: ``robot_pose`` and ``goal_pose`` use x, y; ``box_pose``
    uses x, y and, given a quaternion, its yaw (z and tilt are ignored: the
    box rests on the floor). The result is validated before the world is
    touched; errors name the request field (``robot_pose: overlaps the box``).
    """

    scenario = NAME
    nu = 3
    simulated = True

    def __init__(self, cfg: PushPullConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or PushPullConfig()

    # -- RobotBridge ------------------------------------------------------------------
    def read_state(self) -> RobotReading:
        """``qpos (9,)``, ``qvel (8,)``, extras (module table), sim time s."""
        world = self._require_world()
        d = world.data
        extras: dict[str, Array] = {
            "goal": world.goal[:2].astype(np.float64).copy(),
            "box_pose": np.concatenate([world.box_pos(), world.box_quat()]),
            "robot_pos": world.robot_pos(),
            "dyn_pos": world.dyn_pos(),
            "dyn_vel": np.asarray(world.dyn_vel[:2], dtype=np.float64).copy(),
            "contacts": np.array([float(world.obstacle_contacts.steps)]),
        }
        return np.array(d.qpos), np.array(d.qvel), extras, world.time

    def reset(self, request: ResetRequest) -> int:
        """Build and validate the start, then rebuild the world; return the new episode id."""
        self.check_scenario(request)
        start = self.start_for(request)
        self.world = PushPullWorld(self.cfg.arena, start)
        self.hold()
        self.episode += 1
        _log.info(
            "episode %d: case %s seed %d, robot %s box %s goal %s",
            self.episode,
            request.case,
            request.seed,
            start.robot,
            start.box,
            start.goal,
        )
        return self.episode

    def check_reset(self, request: ResetRequest) -> None:
        """Check the scenario, build and validate the start (raises :class:`BridgeError`)."""
        self.check_scenario(request)
        self.start_for(request)

    def start_for(self, request: ResetRequest) -> Start:
        """The validated :class:`Start` of ``request`` (raises :class:`BridgeError`)."""
        try:
            start = make_start(self.cfg.arena, request.case, request.seed)
        except StartError as exc:
            raise _start_error(exc) from None
        robot, box, goal, yaw = start.robot, start.box, start.goal, start.box_yaw
        if request.robot_pose is not None:
            robot = _xy(request.robot_pose)
        if request.box_pose is not None:
            box = _xy(request.box_pose)
            if request.box_pose.shape == (7,):
                yaw = _yaw_of(request.box_pose[3:7], "box_pose")
        if request.goal_pose is not None:
            goal = _xy(request.goal_pose)
        start = Start(
            robot=robot,
            box=box,
            goal=goal,
            box_yaw=yaw,
            dyn_pos=start.dyn_pos,
            dyn_heading=start.dyn_heading,
            dyn_speed=start.dyn_speed,
        )
        try:
            validate_start(self.cfg.arena, start)
        except StartError as exc:
            raise _start_error(exc) from None
        return start

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """``move_object``/``steal`` the ``box``; ``start_obstacle``/``stop_obstacle``
        the ``dyn_obstacle``.

        ``move_object`` puts the box at ``pose`` (x, y and the quaternion's yaw;
        it rests on the floor, at rest). ``steal`` does the same, or without a
        pose moves the box to the free corner farthest from the robot.
        ``start_obstacle`` sets the obstacle's planar velocity (``velocity[:2]``
        m/s) and, with a pose, its position; ``stop_obstacle`` stops it.
        """
        world = self._require_world()
        kind, target = disturbance.kind, disturbance.target
        if kind in ("move_object", "steal"):
            if target != "box":
                raise BridgeError("target", f"{kind} applies to 'box', not {target!r}")
            self._move_box(world, disturbance)
        elif target != "dyn_obstacle":
            raise BridgeError("target", f"{kind} applies to 'dyn_obstacle', not {target!r}")
        elif kind == "start_obstacle":
            assert disturbance.velocity is not None  # checked by the message model
            if disturbance.pose is not None:
                self._place_obstacle(world, disturbance.pose)
            world.dyn_vel = np.asarray(disturbance.velocity[:2], dtype=np.float64).copy()
        else:
            world.dyn_vel = np.zeros(2)
        mujoco.mj_forward(world.model, world.data)

    # -- helpers --------------------------------------------------------------------
    def _move_box(self, world: PushPullWorld, disturbance: Disturbance) -> None:
        robot = _xy(world.robot_pos())
        goal = _xy(world.goal)
        yaw = world.box_yaw()
        if disturbance.pose is not None:
            box = _xy(disturbance.pose)
            if disturbance.pose.shape == (7,):
                yaw = _yaw_of(disturbance.pose[3:7], "pose")
        else:
            free = [
                c for c in corners(self.cfg.arena) if np.hypot(c[0] - goal[0], c[1] - goal[1]) > 1.0
            ]
            box = max(free, key=lambda c: float(np.hypot(c[0] - robot[0], c[1] - robot[1])))
        fields = {"box": "pose", "robot": "pose", "goal": "pose"}
        try:
            validate_start(self.cfg.arena, Start(robot=robot, box=box, goal=goal))
        except StartError as exc:
            raise _start_error(exc, fields) from None
        m, d = world.model, world.data
        qadr = int(m.jnt_qposadr[m.joint("box").id])
        vadr = int(m.jnt_dofadr[m.joint("box").id])
        d.qpos[qadr : qadr + 3] = (box[0], box[1], self.cfg.arena.box_size[2] / 2)
        d.qpos[qadr + 3 : qadr + 7] = yaw_quat(yaw)
        d.qvel[vadr : vadr + 6] = 0.0
        _log.info("box moved to (%.3f, %.3f), yaw %.3f rad", box[0], box[1], yaw)

    def _place_obstacle(self, world: PushPullWorld, pose: Array) -> None:
        lim = self.cfg.arena.wall_inner - self.cfg.arena.dyn_obstacle_size[0] / 2
        xy = np.asarray(pose[:2], dtype=np.float64)
        if np.any(np.abs(xy) > lim):
            raise BridgeError("pose", f"obstacle position must satisfy |x|, |y| <= {lim:.3f} m")
        m = world.model
        mocap = int(m.body_mocapid[m.body("dyn_obstacle").id])
        world.data.mocap_pos[mocap, :2] = xy
