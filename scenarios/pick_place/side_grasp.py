"""Where the side grasp takes cube A from (approach, grasp and pre-grasp joints, by IK),
and whether a top grasp of it is clear of the shelf.

A plan depends on the cube poses only (rounded), so every process evaluating the cost
picks the same grasp. Units: metres, radians. How candidates are made and chosen:
docs/scenarios.md, "Pick-place side-grasp planner".
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from ...core.numerics import dot
from ...core.types import Array
from .arm import ARM_JOINTS, FINGER_JOINTS, FINGER_RANGE, JOINT_LIMITS
from .geometry import quat_to_mat
from .ik import ArmIK
from .scene import robot_geoms


@dataclass(frozen=True)
class SideGrasp:
    """One planned side grasp.

    approach: (3,) unit gripper axis (site z) at the grasp, pointing into the cube;
    closing: (3,) the fingers' closing line; target: (3,) the grasp point (m);
    q_grasp / q_pre / q_place: (7,) joints (rad) at the grasp, at the pre-grasp
    ``standoff`` m back along the approach, and holding cube A over B;
    travel: joint travel home -> pre-grasp plus grasp -> pre-place (rad, L1).
    """

    approach: Array
    closing: Array
    target: Array
    q_grasp: Array
    q_pre: Array
    q_place: Array
    standoff: float
    travel: float


@dataclass
class _TopEntry:
    """The top grasp of one cache key: cube A's rounded place (3,) and yaw, the vertical
    hand's clearance (m) and reached (closing axis, joints), the leaning one's (None
    until asked)."""

    a_pos: Array
    a_yaw: float
    vertical: float
    reached: list[tuple[Array, Array]]
    leaning: float | None = None


@dataclass(frozen=True)
class SidePlannerConfig:
    """psi: |cos| of the gripper axis to the vertical; standoff (m); reach_offset: grasp
    point above cube A's centre (m); place_height: cube A's centre above B's at the
    pre-place point (m); room: joint-limit room the poses keep (rad); path_samples:
    checks along home -> pre-grasp; distmax: the geom distances looked at (m);
    key_pos (m), key_yaw (rad): the cache's rounding; top_leans (rad): the tilts of
    the hand from the vertical a top grasp may take (``top_clearance(lean=True)``) when
    the vertical one comes within ``lean_below`` m of an obstacle (the top reach's tilt
    term charges 3 (1 - cos): 0.4 at 30 degrees); finger_opening: each finger's opening
    (m) in the checked poses (the reach opens the gripper fully); max_carry: the most
    joint travel grasp -> pre-place (rad, L1) a kept candidate asks of the carry (the
    front approach beside the stand, pointing +x, asks 6.2 to 6.5 and its carry stalls
    with joint 5 at its limit; the plans kept on the shelf and the table ask 5.3 at
    most)."""

    psi: float = 0.5
    standoff: float = 0.16
    reach_offset: float = -0.005
    place_height: float = 0.055
    room: float = 0.1
    path_samples: int = 8
    distmax: float = 0.2
    key_pos: float = 0.005
    key_yaw: float = 0.02
    top_leans: tuple[float, ...] = (math.radians(10), math.radians(20), math.radians(30))
    lean_below: float = 0.02
    finger_opening: float = FINGER_RANGE[1]
    max_carry: float = 6.0


def _yaw(quat: Array) -> float:
    rot = quat_to_mat(np.asarray(quat, float))
    return math.atan2(float(rot[1, 0]), float(rot[0, 0]))


def _wrap_quarter(angle: float) -> float:
    """An angle (rad) wrapped into (-pi/4, pi/4]: the cube's yaw symmetry."""
    q = math.pi / 2
    return angle - q * round(angle / q)


class SideGraspPlanner:
    """Plans side grasps for cube poses, cached; thread-safe.

    model: a model with the arm (the rollout model); home: (7,) the arm's home
    joints (rad); obstacle_geoms: names of the geoms the robot must clear (the
    shelf's plate and post; absent names are skipped).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        home: Array,
        obstacle_geoms: tuple[str, ...],
        cfg: SidePlannerConfig | None = None,
        limits: tuple[tuple[float, float], ...] = JOINT_LIMITS,
    ) -> None:
        self.cfg = cfg or SidePlannerConfig()
        if not 0.0 <= self.cfg.psi < 1.0:
            raise ValueError(f"side psi must be in [0, 1), got {self.cfg.psi}")
        self.home = np.asarray(home, float).reshape(len(ARM_JOINTS))
        self.obstacle_geoms = obstacle_geoms
        self.ik = ArmIK(model, limits)
        lim = np.asarray(limits, float)
        self._lo, self._hi = lim[:, 0] + self.cfg.room, lim[:, 1] - self.cfg.room
        self._robot_geoms = robot_geoms(model)
        names = {model.geom(i).name for i in range(model.ngeom)}
        self._obstacle_geoms = [model.geom(n).id for n in obstacle_geoms if n in names]
        # the poses are checked with the fingers open, as the reach holds them, on a data of
        # their own: the IK's keeps the model's finger joints, on which its answers depend
        # in the last bits (the Jacobian's centres of mass)
        self._check = mujoco.MjData(model)
        self._check_qadr = np.array([int(model.joint(n).qposadr[0]) for n in ARM_JOINTS])
        for name in FINGER_JOINTS:
            self._check.qpos[model.joint(name).qposadr[0]] = self.cfg.finger_opening
        self._lock = threading.Lock()
        self._cache: dict[tuple[int, ...], SideGrasp | None] = {}
        self._top_cache: dict[tuple[int, ...], _TopEntry] = {}

    def _key(self, positions: tuple[Array, ...], yaws: tuple[float, ...]) -> tuple[int, ...]:
        """Cache key: positions (3,) over ``key_pos``, yaws wrapped to the cube's quarter
        turn over ``key_yaw``."""
        c = self.cfg
        pos = [round(float(x) / c.key_pos) for p in positions for x in p]
        return (*pos, *(round(_wrap_quarter(y) / c.key_yaw) for y in yaws))

    def _poses(self, key: tuple[int, ...], n: int) -> tuple[list[Array], list[float]]:
        """The rounded poses of a key of ``n`` cubes: positions (3,) and yaws (rad)."""
        c = self.cfg
        pos = [np.array(key[3 * i : 3 * i + 3], float) * c.key_pos for i in range(n)]
        return pos, [k * c.key_yaw for k in key[3 * n :]]

    def plan(self, a_pos: Array, a_quat: Array, b_pos: Array, b_quat: Array) -> SideGrasp | None:
        """The side grasp for cube A at (a_pos (3,), a_quat (4,)) to be placed on B at
        (b_pos (3,), b_quat (4,)); None if no candidate is feasible."""
        key = self._key((a_pos, b_pos), (_yaw(a_quat), _yaw(b_quat)))
        with self._lock:
            if key not in self._cache:
                if len(self._cache) > 256:
                    self._cache.clear()
                # from the key's rounded poses: a plan is a function of its key alone, so
                # it does not depend on which pose first reached the key (nor on the process)
                (a, b), (a_yaw, b_yaw) = self._poses(key, 2)
                self._cache[key] = self._plan(a, a_yaw, b, b_yaw)
            return self._cache[key]

    def top_clearance(self, a_pos: Array, a_quat: Array, lean: bool = False) -> float:
        """The clearance (m) of the top grasp of cube A at (a_pos (3,), a_quat (4,)) to the
        obstacles: the gripper axis down, the fingers along either horizontal face normal,
        the robot's geoms at the IK joints; the larger of the two faces, -inf if neither
        pose is reached within the joint limits. With ``lean``, if that comes within
        ``lean_below`` of an obstacle, hands leaning by ``top_leans`` towards a face normal
        count too (the largest clearance of all). Cached like ``plan``."""
        key = self._key((a_pos,), (_yaw(a_quat),))
        with self._lock:
            entry = self._top_cache.get(key)
            if entry is None:
                if len(self._top_cache) > 256:
                    self._top_cache.clear()
                (a,), (a_yaw,) = self._poses(key, 1)
                entry = self._top_cache[key] = _TopEntry(a, a_yaw, *self._top(a, a_yaw))
            if not lean or entry.vertical >= self.cfg.lean_below:
                return entry.vertical
            if entry.leaning is None:
                entry.leaning = self._leaning(entry.a_pos, entry.a_yaw, entry.reached)
            return max(entry.vertical, entry.leaning)

    def _top(self, a_pos: Array, a_yaw: float) -> tuple[float, list[tuple[Array, Array]]]:
        """The vertical top grasp's clearance (m) and the (closing axis (3,), joints (7,))
        of each pose reached."""
        target = a_pos + np.array([0.0, 0.0, self.cfg.reach_offset])
        down = np.array([0.0, 0.0, -1.0])
        best = -np.inf
        reached: list[tuple[Array, Array]] = []
        for k in range(2):
            az = a_yaw + k * math.pi / 2
            y = np.array([math.cos(az), math.sin(az), 0.0])
            for sign in (1.0, -1.0):
                seed = self.home.copy()
                if sign < 0:
                    seed[6] -= math.pi if seed[6] > 0 else -math.pi
                r = self.ik.solve(target, down, sign * y, seed)
                if r.ok() and self._in_limits(r.q):
                    best = max(best, self._clearance(r.q))
                    reached.append((sign * y, r.q))
        return float(best), reached

    def _leaning(self, a_pos: Array, a_yaw: float, reached: list[tuple[Array, Array]]) -> float:
        """The best clearance (m) of a top grasp of cube A at ``a_pos`` leaning towards one
        of its four horizontal face normals by ``top_leans`` (each lean's IK seeded with
        the last one reached, from the vertical grasp's joints ``reached``); -inf if none
        is reached. The hand's top moves away from the lean: beside the stand, the vertical
        hand's wrist is in the plate and one leaning 20 to 30 degrees towards the stand
        clears it."""
        target = a_pos + np.array([0.0, 0.0, self.cfg.reach_offset])
        best = -np.inf
        up = np.array([0.0, 0.0, 1.0])
        for k in range(4):
            az = a_yaw + k * math.pi / 2
            lean = np.array([math.cos(az), math.sin(az), 0.0])
            for closing, q in reached:
                seed = q
                for tilt in self.cfg.top_leans:
                    z = math.sin(tilt) * lean - math.cos(tilt) * up
                    y = closing - float(dot(closing, z)) * z
                    r = self.ik.solve(target, z, y, seed)
                    if r.ok() and self._in_limits(r.q):
                        best = max(best, self._clearance(r.q))
                        seed = r.q
        return float(best)

    def _clearance(self, q: Array) -> float:
        """The least signed distance (m) between the robot's geoms at joints q, fingers
        ``finger_opening`` open, and the obstacle geoms (``mj_geomDistance`` on the
        model's own shapes, whatever their contact bits), at most ``distmax``; +inf
        without obstacle geoms."""
        if not self._obstacle_geoms:
            return math.inf
        m, d = self.ik.model, self._check
        d.qpos[self._check_qadr] = q
        mujoco.mj_kinematics(m, d)
        best = self.cfg.distmax
        for g in self._robot_geoms:
            for o in self._obstacle_geoms:
                best = min(best, mujoco.mj_geomDistance(m, d, g, o, self.cfg.distmax, None))
        return float(best)

    def _clear(self, q: Array) -> bool:
        return self._clearance(q) > 0.0

    def _in_limits(self, q: Array) -> bool:
        """Whether q keeps ``room`` inside every joint limit."""
        return bool(np.all(q >= self._lo) and np.all(q <= self._hi))

    def _feasible(self, q: Array) -> bool:
        return self._in_limits(q) and self._clear(q)

    def _solve(
        self, pos: Array, z: Array, y: Array, seeds: list[Array], signs: tuple[float, ...]
    ) -> Array | None:
        """The feasible IK solution nearest ``seeds[0]`` over seeds and closing-axis signs."""
        best: tuple[float, Array] | None = None
        for seed in seeds:
            for sign in signs:
                r = self.ik.solve(pos, z, sign * y, seed)
                if r.ok() and self._feasible(r.q):
                    travel = float(np.abs(r.q - seeds[0]).sum())
                    if best is None or travel < best[0]:
                        best = (travel, r.q)
        return None if best is None else best[1]

    def _plan(self, a_pos: Array, a_yaw: float, b_pos: Array, b_yaw: float) -> SideGrasp | None:
        c = self.cfg
        tilt = math.acos(c.psi)
        up = np.array([0.0, 0.0, 1.0])
        target = a_pos + c.reach_offset * up
        place = b_pos + (c.place_height + c.reach_offset) * up
        turn = _wrap_quarter(b_yaw - a_yaw)
        best: SideGrasp | None = None
        for k in range(4):
            az = a_yaw + k * math.pi / 2
            inward = np.array([math.cos(az), math.sin(az), 0.0])
            z = math.sin(tilt) * inward - math.cos(tilt) * up
            y = np.cross(up, inward)
            wrist_turns = [self.home + np.eye(7)[4] * s for s in (0.0, 1.5, -1.5)]
            q_grasp = self._solve(target, z, y, wrist_turns, (1.0, -1.0))
            if q_grasp is None:
                continue
            _, rot = self.ik.forward(q_grasp)
            sign = 1.0 if float(dot(rot[:, 1], y)) >= 0 else -1.0
            q_pre = self._solve(target - c.standoff * z, z, sign * y, [q_grasp], (1.0,))
            if q_pre is None or not self._path_clear(self.home, q_pre):
                continue
            az_p = az + turn
            inward_p = np.array([math.cos(az_p), math.sin(az_p), 0.0])
            z_p = math.sin(tilt) * inward_p - math.cos(tilt) * up
            y_p = sign * np.cross(up, inward_p)
            q_place = self._solve(place, z_p, y_p, [q_grasp], (1.0, -1.0))
            if q_place is None:
                continue
            carry = float(np.abs(q_place - q_grasp).sum())
            if carry > c.max_carry:
                continue
            travel = float(np.abs(q_pre - self.home).sum() + carry)
            if best is None or travel < best.travel:
                best = SideGrasp(z, y, target, q_grasp, q_pre, q_place, c.standoff, travel)
        return best

    def _path_clear(self, q0: Array, q1: Array) -> bool:
        n = self.cfg.path_samples
        return all(self._clear(q0 + (q1 - q0) * (i / n)) for i in range(1, n))
