"""Inverse kinematics of the grasp point from an arm model's own kinematics (MuJoCo).

``ArmIK`` solves for the seven arm joints that put the ``ee`` site at a
position with the gripper axis (site z) along a direction and the fingers'
closing axis (site y) along another (the two fingers are symmetric, so a
caller wanting either sign tries both: a sign picked from the seed flips
the wrist by pi onto a joint-7 limit when the seed is near 90 degrees
off). Damped least squares on the site Jacobian (``mj_jacSite``), a
null-space pull towards the seed, joints clipped inside their limits. It
works for any arm model with the names of ``arm.py`` (the built-in Panda or
an MJCF loaded by path), because it reads the kinematics from the model.

Units: metres, radians. Not thread-safe on its own: one ``MjData``; callers
serialise (``SideGraspPlanner`` holds a lock).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ...core.numerics import dot, norm
from ...core.types import Array
from .arm import ARM_JOINTS, EE_SITE


@dataclass(frozen=True)
class IkResult:
    """q (7,) rad; pos_error (m) and axis_error (1 - cos of the worse of the two axes)."""

    q: Array
    pos_error: float
    axis_error: float

    def ok(self, pos_tol: float = 0.003, axis_tol: float = 0.005) -> bool:
        """Whether the pose was reached within ``pos_tol`` m and ``axis_tol``."""
        return self.pos_error <= pos_tol and self.axis_error <= axis_tol


def _cross(a: list[float], b: list[float]) -> list[float]:
    """a x b of two 3-vectors as lists: ``np.cross``'s arithmetic without its overhead
    (the same products and differences, so the same floats)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


class ArmIK:
    """Grasp-point IK on a private ``MjData`` of ``model``.

    limits: (7, 2) joint limits (rad); solutions stay ``margin`` rad inside them.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        limits: Sequence[tuple[float, float]],
        margin: float = 0.05,
        site: str = EE_SITE,
        joints: Sequence[str] = ARM_JOINTS,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self._qadr = np.array([int(model.joint(n).qposadr[0]) for n in joints])
        self._dadr = np.array([int(model.joint(n).dofadr[0]) for n in joints])
        self._site = int(model.site(site).id)
        lim = np.asarray(limits, float)
        if lim.shape != (len(joints), 2):
            raise ValueError(f"limits must be ({len(joints)}, 2), got {lim.shape}")
        self.lo, self.hi = lim[:, 0] + margin, lim[:, 1] - margin
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._eye6 = np.eye(6)

    def forward(self, q: Array) -> tuple[Array, Array]:
        """The grasp point (3,) and site rotation matrix (3, 3) at joints ``q`` (7,)."""
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return (
            np.array(self.data.site_xpos[self._site]),
            np.array(self.data.site_xmat[self._site]).reshape(3, 3),
        )

    def solve(
        self,
        pos: Array,
        z_axis: Array,
        closing: Array,
        seed: Array,
        iterations: int = 60,
        damping: float = 0.02,
        null_gain: float = 0.05,
        tol: float = 3e-4,
    ) -> IkResult:
        """Joints putting the grasp point at ``pos`` (3,) with site z along ``z_axis`` (3,)
        and site y along ``closing`` (3,), starting from ``seed`` (7,); stops once the
        position error (m) and the axes' error (rad) are below ``tol``."""
        z_des = np.asarray(z_axis, float) / norm(z_axis)
        y_des = np.asarray(closing, float) / norm(closing)
        seed = np.clip(np.asarray(seed, float), self.lo, self.hi)
        q = seed.copy()
        eye = self._eye6
        zd, yd = z_des.tolist(), y_des.tolist()
        pos = np.asarray(pos, float)
        err = np.empty(6)
        jac = np.empty((6, len(q)))
        jjt = np.empty((6, 6))
        y = np.empty(6)
        for _ in range(iterations):
            p, rot = self.forward(q)
            err[:3] = pos - p
            err[3:] = _cross(rot[:, 2].tolist(), zd)
            err[3:] += _cross(rot[:, 1].tolist(), yd)
            if norm(err[:3]) < tol and norm(err[3:]) < tol:
                break
            mujoco.mj_comPos(self.model, self.data)  # cdof, which the Jacobian needs
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
            jac[:3] = self._jacp[:, self._dadr]
            jac[3:] = self._jacr[:, self._dadr]
            # dq = J+ err + (I - J+ J) pull with J+ = J^T (J J^T + d^2 I)^-1, as
            # pull + J^T (J J^T + d^2 I)^-1 (err - J pull): one solve, by MuJoCo's
            # Cholesky and fixed-order sums (LAPACK's kernels differ between hosts)
            pull = null_gain * (seed - q)
            np.copyto(jjt, dot(jac[:, None], jac[None]))
            jjt += damping**2 * eye
            mujoco.mju_cholFactor(jjt, 0.0)
            mujoco.mju_cholSolve(y, jjt, err - dot(jac, pull))
            dq = pull + dot(jac.T, y)
            step = float(np.abs(dq).max())
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, self.lo, self.hi)
        p, rot = self.forward(q)
        axis_err = max(1.0 - float(dot(rot[:, 2], z_des)), 1.0 - float(dot(rot[:, 1], y_des)))
        return IkResult(q, float(norm(pos - p)), axis_err)
