"""Stopping a robot's velocity-servoed joints as fast as their actuators allow.

A velocity actuator (MuJoCo's ``<velocity kv=...>``: force ``kv (ctrl - v)``,
clamped to its ``forcerange``) commanded to zero stops its joint along an
exponential once the force falls below the limit: with ``kv = 400 N s/m`` on
10 kg, the last 0.5 m/s take about 100 ms to fall below 0.01 m/s. Braking
instead asks, at every world step, for the command that stops the joint within
that step, clamped so that the force stays within the limit: the full force
until the joint is nearly still, then the step that ends it. From speed ``v``
the joint stands after about ``v m / F`` (112 ms from 2.24 m/s at 200 N on
10 kg) instead of about 185 ms.

The step-ending command assumes ``implicitfast`` or ``implicit`` integration
(the servo's damping integrated implicitly), as the worlds here use; with another
integrator it still brakes, more softly. Other actuators are left as given.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .types import Array

__all__ = ["VelocityBrake"]

_ONE_DOF = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


class VelocityBrake:
    """The braking command for the velocity actuators of ``model``.

    A velocity actuator here acts on one hinge or slide joint with a fixed gain
    ``kv`` and an affine bias ``-kv v`` (MuJoCo's ``<velocity>`` shortcut).
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        acts: list[int] = []
        for a in range(model.nu):
            joint = int(model.actuator_trnid[a, 0])
            kv = float(model.actuator_gainprm[a, 0])
            if (
                int(model.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                and int(model.jnt_type[joint]) in _ONE_DOF
                and int(model.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
                and int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
                and kv > 0
                and model.actuator_biasprm[a, 1] == 0.0
                and np.isclose(model.actuator_biasprm[a, 2], -kv)
                and float(model.actuator_gear[a, 0]) == 1.0
            ):
                acts.append(a)
        self.actuators = np.array(acts, dtype=np.int64)  # (k,) actuator ids
        joints = model.actuator_trnid[self.actuators, 0]
        self._dofs = model.jnt_dofadr[joints]  # (k,) their joints' dofs
        self._full = np.zeros((model.nv, model.nv))  # the inertia matrix, dense
        self._kv = model.actuator_gainprm[self.actuators, 0].copy()  # (k,) N s/m or N m s/rad
        limited = model.actuator_forcelimited[self.actuators].astype(bool)
        self._fmax = np.where(limited, model.actuator_forcerange[self.actuators, 1], np.inf)
        self._fmin = np.where(limited, model.actuator_forcerange[self.actuators, 0], -np.inf)
        climited = model.actuator_ctrllimited[self.actuators].astype(bool)
        self._cmin = np.where(climited, model.actuator_ctrlrange[self.actuators, 0], -np.inf)
        self._cmax = np.where(climited, model.actuator_ctrlrange[self.actuators, 1], np.inf)
        self._dt = float(model.opt.timestep)
        self._model = model

    def ctrl(self, data: mujoco.MjData, hold: Array) -> Array:
        """``hold`` (nu,) with each velocity actuator that it commands to 0 replaced by the
        command that stops its joint within one step of ``data``'s model, its force within
        the limit (``data`` as after ``mj_step``: its inertia is the current state's)."""
        out = np.array(hold, dtype=np.float64, copy=True)
        if not len(self.actuators):
            return out
        v = data.qvel[self._dofs]
        mujoco.mj_fullM(self._model, data, self._full)
        mass = self._full[self._dofs, self._dofs]  # the joints' own inertia, kg or kg m^2
        # implicit damping: v' (m + dt kv) = m v + dt kv c, so v' = 0 at c = -m v / (dt kv)
        stop = -mass * v / (self._dt * self._kv)
        c = np.clip(np.clip(stop, v + self._fmin / self._kv, v + self._fmax / self._kv),
                    self._cmin, self._cmax)  # fmt: skip
        still = out[self.actuators] == 0.0  # a tool the hold keeps squeezing keeps its command
        out[self.actuators] = np.where(still, c, out[self.actuators])
        return out
