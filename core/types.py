"""Interfaces every scenario bundle implements.

A scenario bundle (push-pull, pick-place) owns its MJCF builders (world and
rollout model), its cost functions, its symbolic observer, its action
templates and its benchmark cases. The controller core only sees
``Trajectory`` views and cost callables, never MuJoCo or transport objects.

Shapes: K samples, T horizon steps, nq / nv / nu / nsensor model sizes.
Units: metres, radians, seconds, SI everywhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SensorLayout:
    """Where each named sensor sits in a model's sensordata vector.

    ``slices[name]`` is the slice of sensordata holding that sensor
    (3 values for framepos, 4 for framequat, ...).
    """

    slices: Mapping[str, slice]

    def get(self, sensordata: Array, name: str) -> Array:
        """``sensordata`` (..., nsensor) -> (..., dim of sensor ``name``)."""
        try:
            sl = self.slices[name]
        except KeyError:
            known = ", ".join(sorted(self.slices))
            raise KeyError(f"unknown sensor {name!r}; known: {known}") from None
        return sensordata[..., sl]


@dataclass
class Trajectory:
    """A batch of rolled-out trajectories, as cost functions see them.

    qpos: (K, T, nq) positions after each step; qvel: (K, T, nv);
    ctrl: (K, T, nu) the controls applied at each step;
    sensor: (K, T, nsensor) sensordata after each step, read by name through
    ``layout``; dt: seconds per step (the rollout model's control step).
    """

    qpos: Array
    qvel: Array
    ctrl: Array
    sensor: Array
    layout: SensorLayout
    dt: float

    def s(self, name: str) -> Array:
        """Sensor ``name`` over the batch: (K, T, dim)."""
        return self.layout.get(self.sensor, name)


@dataclass
class EnvState:
    """What the costs need that the rollout state does not carry.

    time: sim time of the first rollout step (s); values: named arrays, for
    instance the dynamic obstacle's position and velocity (m, m/s) or the
    goal; they are part of the rollout request sent to remote workers. A
    value ``<name>_pos`` with a ``<name>_vel`` of its shape is a point moving
    at constant velocity (``ahead`` extrapolates it).
    """

    time: float = 0.0
    values: dict[str, Array] = field(default_factory=dict)

    def ahead(self, duration: float) -> EnvState:
        """This environment ``duration`` s later: the time advanced and every
        ``<name>_pos`` moved by its ``<name>_vel`` x duration; other values as they are."""
        values = dict(self.values)
        for key, pos in self.values.items():
            if key.endswith("_pos"):
                vel = self.values.get(key[: -len("_pos")] + "_vel")
                if vel is not None and np.shape(vel) == np.shape(pos):
                    values[key] = np.asarray(pos, np.float64) + np.asarray(vel) * duration
        return EnvState(time=self.time + duration, values=values)


class CostFn(Protocol):
    """A running cost: (trajectories, environment) -> (K, T) step costs.

    The controller discounts and sums over T; a cost must be finite for
    finite states (the rollout backend sets diverged samples to +inf).
    """

    def __call__(self, traj: Trajectory, env: EnvState) -> Array: ...


@runtime_checkable
class SplitCost(CostFn, Protocol):
    """A CostFn in two parts, ``task + shared``: ``task`` is the alternative's own term,
    ``shared`` one that does not depend on the alternative (None: none). Alternatives
    whose shared terms are equal (``==``) share it, so an evaluator computes it once
    over all their samples instead of once per alternative."""

    @property
    def task(self) -> CostFn: ...

    @property
    def shared(self) -> CostFn | None: ...


@dataclass(frozen=True)
class CostSpec:
    """A serializable request for a cost: the action name and its parameters.

    The plan interface turns symbolic actions into CostSpecs; a scenario's
    cost registry turns a CostSpec into a CostFn (locally or on a worker).
    ``key`` identifies the alternative across iterations (its mean is kept
    by key).
    """

    action: str
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        if not self.params:
            return self.action
        inner = ",".join(f"{k}={self.params[k]}" for k in sorted(self.params))
        return f"{self.action}({inner})"
