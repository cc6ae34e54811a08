"""The pick-place world: the faithful model of one episode, stepped at its fine timestep.

``qpos (23,)``: 7 arm joints (rad), 2 finger joints (m), cube A and cube B free joints
(position m, quaternion w x y z); ``qvel (21,)``; ``ctrl (9,)``: 7 arm joint velocities
(rad/s), 2 finger commands. The extras of a reading and the disturbances it applies:
docs/scenarios.md, "Pick-place world".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from ...core.m3p2i.rollout import sensor_layout
from ...core.numerics import norm
from ...core.scenario import FieldError, Reading
from ...core.types import Array, EnvState
from ...schemas.messages import Disturbance
from ..rotations import unit_quat, yaw_of, yaw_quat
from .arm import ARM_JOINTS, FINGER_JOINTS, ArmConfig
from .cases import StartConfig, apply_start, stick_state
from .costs import CUBE_POSE_SENSORS, ENV_STICK_POS, ENV_STICK_VEL
from .geometry import symmetric_orientation_error
from .observer import OBSERVED_SENSORS, finger_gap
from .scene import (
    CUBE_A,
    CUBE_B,
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
    SENSOR_EE_POS,
    SENSOR_EE_ZAXIS,
    SENSOR_FINGER_LEFT_POS,
    SENSOR_FINGER_RIGHT_POS,
    STICK,
    SceneConfig,
    build_world_model,
    robot_geoms,
)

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
MOVE_KINDS = ("move_object", "steal")
#: Highest cube centre a disturbance may put a cube at, above the table top, m.
MAX_DROP_HEIGHT = 0.5


@dataclass
class StickContacts:
    """Contacts between the robot and the moving stick.

    steps: world steps with a contact; hits: separate contact episodes
    (a contact after at least one contact-free step counts as a new hit).
    """

    steps: int = 0
    hits: int = 0
    _touching: bool = field(default=False, repr=False)

    def record(self, touching: bool) -> None:
        """Account for one world step (``touching``: any robot-stick contact)."""
        if touching:
            self.steps += 1
            if not self._touching:
                self.hits += 1
        self._touching = touching


def flat_quat(quat: Array, field_name: str) -> Array:
    """A quaternion w x y z turned about z only: ``quat`` itself when it already is
    one of unit norm, else the one of its yaw (the tilt dropped)."""
    q, n = unit_quat(quat, field_name)
    if q[1] == 0.0 and q[2] == 0.0 and abs(n - 1.0) < 1e-12:
        return q
    return yaw_quat(yaw_of(q, field_name))


class PickPlaceWorld:
    """The simulated world of one episode (docs/scenarios.md, "Pick-place world").

    The stick (a mocap body) is moved every world step by ``stick_state`` when
    the start says it moves; robot-stick contacts are counted in
    ``stick_contacts``; cube moves by disturbances in ``cube_moves``.
    """

    def __init__(self, scene: SceneConfig, arm: ArmConfig, start: StartConfig) -> None:
        self.scene = scene
        self.model = build_world_model(scene, arm)
        self.data = mujoco.MjData(self.model)
        self.layout = sensor_layout(self.model)
        m = self.model
        self._stick_geom = m.geom("stick_geom").id
        self._stick_mocap = int(m.body(STICK).mocapid[0])
        self._robot_geoms = frozenset(robot_geoms(m))
        self._cube_adr = {c: int(m.joint(f"{c}_joint").qposadr[0]) for c in CUBES}
        self._cube_vadr = {c: int(m.joint(f"{c}_joint").dofadr[0]) for c in CUBES}
        for cube, sl in ((CUBE_A, QPOS_CUBE_A), (CUBE_B, QPOS_CUBE_B)):
            if self._cube_adr[cube] != sl.start:
                raise RuntimeError(f"{cube}'s free joint is not at qpos[{sl.start}:{sl.stop}]")
        self._arm_vadr = [int(m.joint(n).dofadr[0]) for n in (*ARM_JOINTS, *FINGER_JOINTS)]
        self.start = start
        self.stick_contacts = StickContacts()
        self.cube_moves = 0
        self.reset(start)

    def reset(self, start: StartConfig) -> None:
        """Write ``start`` into the world; time 0, contact and move counters cleared."""
        self.start = start
        self.stick_contacts = StickContacts()
        self.cube_moves = 0
        apply_start(self.model, self.data, start, self.scene)

    @property
    def time(self) -> float:
        """Sim time (s)."""
        return float(self.data.time)

    def sensor(self, name: str) -> Array:
        """The current value of sensor ``name`` ((3,) or (4,))."""
        return np.array(self.layout.get(self.data.sensordata, name))

    def stick(self) -> tuple[Array, Array]:
        """The stick's position (3,) (m) and velocity (3,) (m/s) now."""
        return stick_state(self.time, self.scene, self.start.stick_moving)

    def _touching_stick(self) -> bool:
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist > 0:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 == self._stick_geom and g2 in self._robot_geoms) or (
                g2 == self._stick_geom and g1 in self._robot_geoms
            ):
                return True
        return False

    def step(self, ctrl: Array, duration: float) -> None:
        """Hold ``ctrl`` (nu,) = 7 joint velocities (rad/s) + 2 finger commands for
        ``duration`` seconds of sim time, moving the stick every world step."""
        self.data.ctrl[:] = ctrl
        n = max(1, int(round(duration / self.model.opt.timestep)))
        for _ in range(n):
            pos, _ = stick_state(self.time, self.scene, self.start.stick_moving)
            self.data.mocap_pos[self._stick_mocap] = pos
            mujoco.mj_step(self.model, self.data)
            self.stick_contacts.record(self._touching_stick())

    def cube_pose(self, name: str) -> Array:
        """Free-joint qpos (7,) of ``cube_a`` / ``cube_b``: position (3,), quat (4,)."""
        a = self._cube_adr[name]
        return np.array(self.data.qpos[a : a + 7])

    def place_cube(self, name: str, pos: Array, quat: Array) -> None:
        """Put a cube at ``pos`` (3,) m with orientation ``quat`` (4,), at rest."""
        a, v = self._cube_adr[name], self._cube_vadr[name]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = quat
        self.data.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def finger_gap(self) -> float:
        """The fingertip gap (m)."""
        return float(
            finger_gap(self.sensor(SENSOR_FINGER_LEFT_POS), self.sensor(SENSOR_FINGER_RIGHT_POS))
        )

    def place_error(self) -> float:
        """|p_A - (p_B + cube_edge z)| (m): cube A against the on-top-of-B position."""
        target = self.sensor(SENSOR_CUBE_B_POS) + np.array([0.0, 0.0, self.scene.cube_edge])
        return float(norm(self.sensor(SENSOR_CUBE_A_POS) - target))

    def place_ori_error(self) -> float:
        """The symmetric orientation error phi(A, B) (unitless, 0..2)."""
        return float(
            symmetric_orientation_error(
                self.sensor(SENSOR_CUBE_A_QUAT), self.sensor(SENSOR_CUBE_B_QUAT)
            )
        )

    def ee_pos(self) -> Array:
        """The grasp point (3,) (m)."""
        return self.sensor(SENSOR_EE_POS)

    def ee_zaxis(self) -> Array:
        """The gripper's approach axis in the world (3,)."""
        return self.sensor(SENSOR_EE_ZAXIS)

    def env(self) -> EnvState:
        """The stick's position and velocity for the collision cost, and the cubes' poses
        now (under their sensor names) for the side-grasp planner."""
        pos, vel = self.stick()
        values = {ENV_STICK_POS: pos, ENV_STICK_VEL: vel}
        values.update({n: self.sensor(n) for n in CUBE_POSE_SENSORS})
        return EnvState(time=self.time, values=values)

    # -- the World contract -------------------------------------------------------
    def read(self) -> Reading:
        """``qpos (23,)``, ``qvel (21,)``, the extras of the module table, sim time s."""
        extras: dict[str, Array] = {name: self.sensor(name) for name in SENSOR_EXTRAS}
        extras.update(
            {k: np.asarray(v, dtype=np.float64).copy() for k, v in self.env().values.items()}
        )
        extras[EXTRA_PLACE_ERROR] = np.array([self.place_error()])
        extras[EXTRA_PLACE_ORI_ERROR] = np.array([self.place_ori_error()])
        extras[EXTRA_STICK_HITS] = np.array([float(self.stick_contacts.hits)])
        extras[EXTRA_CUBE_MOVES] = np.array([float(self.cube_moves)])
        extras[EXTRA_SEED] = np.array([float(self.start.seed)])
        extras[EXTRA_REACTIVE] = np.array([1.0 if self.start.case == "reactive" else 0.0])
        return np.array(self.data.qpos), np.array(self.data.qvel), extras, self.time

    def apply_disturbance(self, disturbance: Disturbance) -> None:
        """Move a cube (docs/scenarios.md, "Pick-place world"); :class:`FieldError` names
        the field."""
        kind, target = disturbance.kind, disturbance.target
        if kind not in MOVE_KINDS:
            raise FieldError("kind", f"pick-place supports {', '.join(MOVE_KINDS)}, not {kind!r}")
        if target not in CUBES:
            raise FieldError("target", f"{kind} applies to {' or '.join(CUBES)}, not {target!r}")
        if disturbance.pose is None:
            raise FieldError("pose", f"pick-place {kind} needs the pose to put {target} at")
        pose = np.asarray(disturbance.pose, dtype=np.float64)
        if not np.isfinite(pose).all():
            raise FieldError("pose", "must be finite")
        self._check_place(target, pose[:3])
        quat = flat_quat(pose[3:7] if pose.shape == (7,) else self.cube_pose(target)[3:7], "pose")
        before = (self.data.qpos.copy(), self.data.qvel.copy())
        self.place_cube(target, pose[:3], quat)
        if self._in_the_robot(target):
            self.data.qpos[:], self.data.qvel[:] = before
            mujoco.mj_forward(self.model, self.data)
            raise FieldError("pose", f"{target} would be inside the robot")
        self.cube_moves += 1

    def _in_the_robot(self, cube: str, depth: float = 1e-3) -> bool:
        """Whether ``cube`` (just placed, forward run) penetrates a robot geom by more
        than ``depth`` m (a hand that puts a cube into the fingers' way is fine)."""
        g = int(self.model.geom(f"{cube}_geom").id)
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if g in pair and (pair - {g}) & self._robot_geoms and c.dist < -depth:
                return True
        return False

    def _check_place(self, target: str, pos: Array) -> None:
        """:class:`FieldError` naming ``pose`` unless a cube fits at ``pos`` (3,) m."""
        scene = self.scene
        half = scene.cube_half
        lim_x, lim_y = scene.table_size[0] / 2 - half, scene.table_size[1] / 2 - half
        if abs(pos[0]) > lim_x or abs(pos[1]) > lim_y:
            raise FieldError(
                "pose", f"({pos[0]:.3f}, {pos[1]:.3f}) is off the table (|x| <= {lim_x:.3f}, "
                f"|y| <= {lim_y:.3f} m)",
            )  # fmt: skip
        lo_z, hi_z = scene.table_cube_z - 1e-3, scene.table_top + MAX_DROP_HEIGHT
        if not lo_z <= pos[2] <= hi_z:
            raise FieldError(
                "pose", f"z {pos[2]:.3f} m is outside [{lo_z:.3f}, {hi_z:.3f}] m (from resting "
                f"on the table to {MAX_DROP_HEIGHT} m above it)",
            )  # fmt: skip
        other = CUBE_B if target == CUBE_A else CUBE_A
        if float(norm(self.cube_pose(other)[:3] - pos)) < scene.cube_edge:
            raise FieldError("pose", f"{target} would overlap {other}")
