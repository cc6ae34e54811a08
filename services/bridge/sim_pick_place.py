"""The simulated pick-place robot: :class:`PickPlaceSimBridge` wraps a :class:`PickPlaceWorld`.

World state layout (the faithful model's joints, shared with the rollout
model): ``qpos (23,)`` = 7 arm joints (rad), 2 finger joints (m), cube A and
cube B free joints (position m, quaternion w x y z); ``qvel (21,)``.
``ctrl (9,)`` = 7 arm joint velocities (rad/s) and 2 finger velocity
commands (ctrl units of ``ArmConfig.finger_speed_scale``).

Extras published with every State:

=======================  =======  =================================================
name                     shape    meaning
=======================  =======  =================================================
``ee_pos``               (3,)     grasp point between the finger pads, m
``ee_zaxis``             (3,)     the gripper's approach axis in the world
``fingertip_left_pos``   (3,)     left fingertip, m
``fingertip_right_pos``  (3,)     right fingertip, m
``cube_a_pos``           (3,)     cube A centre, m
``cube_a_quat``          (4,)     cube A orientation, w x y z
``cube_b_pos``           (3,)     cube B centre, m
``cube_b_quat``          (4,)     cube B orientation, w x y z
``stick_pos``            (3,)     the stick's centre now, m (collision cost)
``stick_vel``            (3,)     the stick's velocity now, m/s (collision cost)
``place_error``          (1,)     |p_A - (p_B + cube edge z)|, m
``place_ori_error``      (1,)     symmetric orientation error phi(A, B), 0..2
``stick_hits``           (1,)     separate robot-stick contact episodes so far
``cube_moves``           (1,)     cube moves applied by disturbances this episode
``episode_seed``         (1,)     the reset's seed (the reactive hand draws from it)
``reactive``             (1,)     1 in the ``reactive`` case (cubes are moved at
                                  run time by the disturbance node), else 0
=======================  =======  =================================================

The sensor extras carry the scene's sensor names, so the observer reads them
as ``PickPlaceScenario.observe`` reads the world's sensordata; ``stick_pos``
and ``stick_vel`` are ``PickPlaceWorld.env()``'s values, which the controller
node turns back into the costs' EnvState.
"""

from __future__ import annotations

import logging

import numpy as np

from ...scenarios.pick_place.arm import ARM_JOINTS
from ...scenarios.pick_place.cases import StartConfig
from ...scenarios.pick_place.observer import OBSERVED_SENSORS
from ...scenarios.pick_place.scenario import (
    NAME,
    PickPlaceConfig,
    PickPlaceScenario,
    PickPlaceWorld,
)
from ...scenarios.pick_place.scene import (
    CUBE_A,
    CUBE_B,
    SENSOR_EE_ZAXIS,
)
from ...schemas.messages import Disturbance, ResetRequest
from .base import Array, BridgeError, RobotReading
from .stepped import SteppedWorldBridge

__all__ = [
    "EXTRA_CUBE_MOVES",
    "EXTRA_PLACE_ERROR",
    "EXTRA_PLACE_ORI_ERROR",
    "EXTRA_REACTIVE",
    "EXTRA_SEED",
    "EXTRA_STICK_HITS",
    "QPOS_CUBE_A",
    "QPOS_CUBE_B",
    "SENSOR_EXTRAS",
    "PickPlaceSimBridge",
]

_log = logging.getLogger("m3p2i.bridge.sim_pick_place")

#: World sensors published as extras under their sensor names.
SENSOR_EXTRAS: tuple[str, ...] = (*OBSERVED_SENSORS, SENSOR_EE_ZAXIS)
#: Where the cubes' free joints sit in ``qpos`` (position (3,) then quaternion (4,)).
QPOS_CUBE_A = slice(9, 16)
QPOS_CUBE_B = slice(16, 23)
EXTRA_PLACE_ERROR = "place_error"
EXTRA_PLACE_ORI_ERROR = "place_ori_error"
EXTRA_STICK_HITS = "stick_hits"
EXTRA_CUBE_MOVES = "cube_moves"
EXTRA_SEED = "episode_seed"
EXTRA_REACTIVE = "reactive"

#: The cubes a disturbance may move, and the kinds that move them.
CUBES = (CUBE_A, CUBE_B)
_MOVE_KINDS = ("move_object", "steal")
#: Highest cube centre a disturbance may put a cube at, above the table top, m.
MAX_DROP_HEIGHT = 0.5


def _yaw_of(quat: Array, field: str) -> float:
    """Yaw (rad) of a quaternion w x y z; the tilt is dropped (the cube is put down flat)."""
    q = np.asarray(quat, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not n > 1e-9:
        raise BridgeError(field, "quaternion must not be zero")
    w, x, y, z = q / n
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class PickPlaceSimBridge(SteppedWorldBridge[PickPlaceWorld]):
    """A pick-place world stepped on demand.

    Args:
        cfg: the pick-place configuration (scene, arm, ...); the world is
            built as ``PickPlaceScenario(cfg).world(start)``, as in-process.
        stick_moving: every episode moves the stick across the table once
            (``m3p2i run pick-place --stick``); else it stays parked.

    Reset takes the case and seed of the request (``vanilla``, ``reactive``,
    ``shelf``, ``table``; see ``PickPlaceScenario.start``); the push-pull pose
    overrides (``robot_pose``, ``box_pose``, ``goal_pose``) are refused.
    Disturbances: ``move_object`` / ``steal`` of ``cube_a`` or ``cube_b`` to
    ``pose`` (x, y, z and, given a quaternion, its yaw; without one the cube
    keeps its yaw), put down flat and at rest.

    ``hold`` (commands older than the bridge's timeout) stops the arm and keeps
    the fingers' last command: with the finger channels at zero as well the
    velocity servos stop squeezing and a held cube falls out within 0.2 s. A
    controller stalled over the timeout (a new side-grasp plan, then 0.13-0.15 s,
    plus its iteration, in ``--clock realtime``) dropped cube A that way, onto B.
    """

    scenario = NAME
    nu = 9
    simulated = True

    def __init__(self, cfg: PickPlaceConfig | None = None, stick_moving: bool = False) -> None:
        super().__init__()
        self.bundle = PickPlaceScenario(cfg)
        self.cfg = self.bundle.cfg
        self.stick_moving = stick_moving

        self.seed = 0
        self.moves = 0

    # -- RobotBridge ------------------------------------------------------------------
    def hold(self) -> None:
        """Zero arm joint velocities; the two finger channels keep their last command."""
        ctrl = np.zeros(self.nu)
        ctrl[len(ARM_JOINTS) :] = self._ctrl[len(ARM_JOINTS) :]
        self._ctrl = ctrl

    def read_state(self) -> RobotReading:
        """``qpos (23,)``, ``qvel (21,)``, extras (module table), sim time s."""
        world = self._require_world()
        extras: dict[str, Array] = {name: world.sensor(name) for name in SENSOR_EXTRAS}
        env = world.env()
        extras.update({k: np.asarray(v, dtype=np.float64).copy() for k, v in env.values.items()})
        extras[EXTRA_PLACE_ERROR] = np.array([world.place_error()])
        extras[EXTRA_PLACE_ORI_ERROR] = np.array([world.place_ori_error()])
        extras[EXTRA_STICK_HITS] = np.array([float(world.stick_contacts.hits)])
        extras[EXTRA_CUBE_MOVES] = np.array([float(self.moves)])
        extras[EXTRA_SEED] = np.array([float(self.seed)])
        extras[EXTRA_REACTIVE] = np.array([1.0 if world.start.case == "reactive" else 0.0])
        return np.array(world.data.qpos), np.array(world.data.qvel), extras, world.time

    def check_reset(self, request: ResetRequest) -> None:
        """Check the scenario, the overrides and the case (raises :class:`BridgeError`)."""
        self._start_for(request)

    def reset(self, request: ResetRequest) -> int:
        """Build the case's start and a new world; return the new episode id."""
        start = self._start_for(request)
        world = self.bundle.world(start)
        for cube, sl in ((CUBE_A, QPOS_CUBE_A), (CUBE_B, QPOS_CUBE_B)):
            if int(world.model.joint(f"{cube}_joint").qposadr[0]) != sl.start:
                raise RuntimeError(f"{cube}'s free joint is not at qpos[{sl.start}:{sl.stop}]")
        self.world = world
        self.seed = request.seed
        self.moves = 0
        self._ctrl = np.zeros(self.nu)  # a new episode starts still, the fingers idle
        self.episode += 1
        _log.info(
            "episode %d: case %s seed %d, cube A %s cube B %s",
            self.episode,
            request.case,
            request.seed,
            np.round(start.cube_a[:3], 4).tolist(),
            np.round(start.cube_b[:3], 4).tolist(),
        )
        return self.episode

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """``move_object`` / ``steal`` a cube to ``pose`` (see the class docstring)."""
        world = self._require_world()
        kind, target = disturbance.kind, disturbance.target
        if kind not in _MOVE_KINDS:
            raise BridgeError("kind", f"pick-place supports {', '.join(_MOVE_KINDS)}, not {kind!r}")
        if target not in CUBES:
            raise BridgeError("target", f"{kind} applies to {' or '.join(CUBES)}, not {target!r}")
        if disturbance.pose is None:
            raise BridgeError("pose", f"pick-place {kind} needs the pose to put {target} at")
        pose = np.asarray(disturbance.pose, dtype=np.float64)
        if not np.isfinite(pose).all():
            raise BridgeError("pose", "must be finite")
        self._check_place(world, target, pose[:3])
        yaw = (
            _yaw_of(pose[3:7], "pose")
            if pose.shape == (7,)
            else _yaw_of(world.cube_pose(target)[3:7], "pose")
        )
        world.place_cube(target, (float(pose[0]), float(pose[1])), float(pose[2]), yaw)
        self.moves += 1
        _log.info(
            "%s: %s put at (%.3f, %.3f, %.3f), yaw %.3f rad",
            kind, target, pose[0], pose[1], pose[2], yaw,
        )  # fmt: skip

    # -- helpers --------------------------------------------------------------------
    def _start_for(self, request: ResetRequest) -> StartConfig:
        self.check_scenario(request)
        for name in ("robot_pose", "box_pose", "goal_pose"):
            if getattr(request, name) is not None:
                raise BridgeError(name, "pick-place starts come from the case and seed only")
        try:
            return self.bundle.start(request.case, request.seed, stick_moving=self.stick_moving)
        except ValueError as exc:
            raise BridgeError("case", str(exc)) from None

    def _check_place(self, world: PickPlaceWorld, target: str, pos: Array) -> None:
        """:class:`BridgeError` naming ``pose`` unless a cube fits at ``pos`` (3,) m."""
        scene = self.cfg.scene
        half = scene.cube_half
        lim_x, lim_y = scene.table_size[0] / 2 - half, scene.table_size[1] / 2 - half
        if abs(pos[0]) > lim_x or abs(pos[1]) > lim_y:
            raise BridgeError(
                "pose", f"({pos[0]:.3f}, {pos[1]:.3f}) is off the table (|x| <= {lim_x:.3f}, "
                f"|y| <= {lim_y:.3f} m)",
            )  # fmt: skip
        lo_z, hi_z = scene.table_cube_z - 1e-3, scene.table_top + MAX_DROP_HEIGHT
        if not lo_z <= pos[2] <= hi_z:
            raise BridgeError(
                "pose", f"z {pos[2]:.3f} m is outside [{lo_z:.3f}, {hi_z:.3f}] m (from resting "
                f"on the table to {MAX_DROP_HEIGHT} m above it)",
            )  # fmt: skip
        other = CUBE_B if target == CUBE_A else CUBE_A
        if float(np.linalg.norm(world.cube_pose(other)[:3] - pos)) < scene.cube_edge:
            raise BridgeError("pose", f"{target} would overlap {other}")
