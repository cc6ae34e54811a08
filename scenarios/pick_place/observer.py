"""The paper's symbolic observers for pick and place (Section V-B), as pure numpy.

``reach``, ``hold``, ``preplace`` and ``placed``, each 0 when the state holds and 1
otherwise (the paper's convention). Their conditions, what is added to the paper's and
the thresholds: docs/scenarios.md, "Pick-place observers".
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ...core.numerics import norm
from ...core.scenario import StateObservationError
from ...core.types import Array, SensorLayout
from ...schemas.messages import State
from .geometry import symmetric_orientation_error
from .scene import (
    SENSOR_CUBE_A_POS,
    SENSOR_CUBE_A_QUAT,
    SENSOR_CUBE_B_POS,
    SENSOR_CUBE_B_QUAT,
    SENSOR_EE_POS,
    SENSOR_FINGER_LEFT_POS,
    SENSOR_FINGER_RIGHT_POS,
)

OBSERVATION_KEYS: tuple[str, ...] = ("reach", "hold", "preplace", "placed")
#: The sensors :func:`observe` reads, with their shapes (m; quaternions w x y z).
OBSERVED_SENSORS: dict[str, tuple[int, ...]] = {
    SENSOR_EE_POS: (3,),
    SENSOR_FINGER_LEFT_POS: (3,),
    SENSOR_FINGER_RIGHT_POS: (3,),
    SENSOR_CUBE_A_POS: (3,),
    SENSOR_CUBE_A_QUAT: (4,),
    SENSOR_CUBE_B_POS: (3,),
    SENSOR_CUBE_B_QUAT: (4,),
}


class ObserverConfig(BaseModel):
    """Thresholds of the pick-place observers (m, and the unitless phi metric)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cube_edge: float = Field(default=0.05, gt=0, description="cube edge, m")
    reach_threshold: float = Field(
        default=0.02, gt=0, description="reach: grasp point within this of cube A's centre, m"
    )
    hold_delta: float = Field(
        default=0.006, gt=0, description="hold: lower end of the band below cube_edge, m"
    )
    hold_open_margin: float = Field(
        default=0.002,
        gt=0,
        description="upper end of the hold band above cube_edge, m (fingers in contact)",
    )
    preplace_height: float = Field(default=0.055, description="pre-place point above cube B, m")
    preplace_dist_threshold: float = Field(
        default=0.015, gt=0, description="preplace: cube A within this of the pre-place point, m"
    )
    placed_dist_threshold: float = Field(
        default=0.01, gt=0, description="placed: cube A within this of its place on B, m"
    )
    ori_threshold: float = Field(
        default=0.03, gt=0, le=2.0, description="preplace and placed: phi(A, B) below this"
    )
    placed_requires_release: bool = Field(
        default=True, description="placed also needs the gripper open (ours)"
    )
    rest_margin: float = Field(
        default=0.002,
        ge=0,
        description="cube A less than this above cube B's top rests on B, m (preplace)",
    )
    hold_cube_distance: float | None = Field(
        default=0.03,
        gt=0,
        description="hold also needs cube A within this of the grasp point, m (None: gap only)",
    )


def finger_gap(left: Array, right: Array) -> Array:
    """Fingertip positions (..., 3) -> the gap between them (...,) (m)."""
    return np.asarray(np.linalg.norm(np.asarray(left) - np.asarray(right), axis=-1))


def observe_reach(ee_pos: Array, cube_pos: Array, cfg: ObserverConfig | None = None) -> int:
    """0 if the grasp point is within ``reach_threshold`` of the cube centre, else 1."""
    cfg = cfg or ObserverConfig()
    return 0 if float(norm(ee_pos - cube_pos)) < cfg.reach_threshold else 1


def observe_hold(
    left: Array,
    right: Array,
    cfg: ObserverConfig | None = None,
    ee_pos: Array | None = None,
    cube_pos: Array | None = None,
) -> int:
    """0 if the fingertip gap is in ``(cube_edge - hold_delta, cube_edge + hold_open_margin)``
    and, when ``cfg.hold_cube_distance`` is set and both positions are given, the cube
    centre ``cube_pos`` is within it of the grasp point ``ee_pos`` (both (3,), m).

    The paper's band is symmetric (``+- delta``); its upper end is tightened
    here so that "hold" starts when the pads touch the cube, not a few
    millimetres before (carrying off then made the pads slide up the cube).
    """
    cfg = cfg or ObserverConfig()
    gap = float(finger_gap(left, right))
    ok = cfg.cube_edge - cfg.hold_delta < gap < cfg.cube_edge + cfg.hold_open_margin
    if ok and cfg.hold_cube_distance is not None and ee_pos is not None and cube_pos is not None:
        d = float(norm(np.asarray(ee_pos, float) - np.asarray(cube_pos, float)))
        ok = d < cfg.hold_cube_distance
    return 0 if ok else 1


def _at(
    cube_a_pos: Array,
    cube_a_quat: Array,
    cube_b_pos: Array,
    cube_b_quat: Array,
    height: float,
    dist_threshold: float,
    ori_threshold: float,
) -> bool:
    target = np.asarray(cube_b_pos, float) + np.array([0.0, 0.0, height])
    dist = float(norm(np.asarray(cube_a_pos, float) - target))
    ori = float(symmetric_orientation_error(cube_a_quat, cube_b_quat))
    return dist < dist_threshold and ori < ori_threshold


def observe_preplace(
    cube_a_pos: Array,
    cube_a_quat: Array,
    cube_b_pos: Array,
    cube_b_quat: Array,
    cfg: ObserverConfig | None = None,
) -> int:
    """0 if cube A is at the pre-place point above cube B (distance and phi) and not
    resting on B off its place (docs/scenarios.md, "Pick-place observers"), else 1."""
    cfg = cfg or ObserverConfig()
    ok = _at(
        cube_a_pos,
        cube_a_quat,
        cube_b_pos,
        cube_b_quat,
        cfg.preplace_height,
        cfg.preplace_dist_threshold,
        cfg.ori_threshold,
    )
    a = np.asarray(cube_a_pos, float)
    b = np.asarray(cube_b_pos, float)
    if ok and a[2] - b[2] < cfg.cube_edge + cfg.rest_margin:
        place = b + np.array([0.0, 0.0, cfg.cube_edge])
        ok = float(norm(a - place)) < cfg.placed_dist_threshold
    return 0 if ok else 1


def observe_placed(
    cube_a_pos: Array,
    cube_a_quat: Array,
    cube_b_pos: Array,
    cube_b_quat: Array,
    left: Array,
    right: Array,
    cfg: ObserverConfig | None = None,
) -> int:
    """0 if cube A rests on cube B (distance, phi and, if configured, released), else 1."""
    cfg = cfg or ObserverConfig()
    ok = _at(
        cube_a_pos,
        cube_a_quat,
        cube_b_pos,
        cube_b_quat,
        cfg.cube_edge,
        cfg.placed_dist_threshold,
        cfg.ori_threshold,
    )
    if cfg.placed_requires_release:
        ok = ok and float(finger_gap(left, right)) >= cfg.cube_edge + cfg.hold_delta
    return 0 if ok else 1


def observe(sensors: Mapping[str, Array], cfg: ObserverConfig | None = None) -> dict[str, int]:
    """All four observations from one state's named sensor values.

    ``sensors`` maps the scene's sensor names (``ee_pos``,
    ``fingertip_left_pos``, ``fingertip_right_pos``, ``cube_a_pos``,
    ``cube_a_quat``, ``cube_b_pos``, ``cube_b_quat``) to (3,) / (4,) arrays.
    Returns ``{"reach", "hold", "preplace", "placed"} -> 0 | 1``.
    """
    cfg = cfg or ObserverConfig()
    ee = np.asarray(sensors[SENSOR_EE_POS], float)
    left = np.asarray(sensors[SENSOR_FINGER_LEFT_POS], float)
    right = np.asarray(sensors[SENSOR_FINGER_RIGHT_POS], float)
    a_pos = np.asarray(sensors[SENSOR_CUBE_A_POS], float)
    a_quat = np.asarray(sensors[SENSOR_CUBE_A_QUAT], float)
    b_pos = np.asarray(sensors[SENSOR_CUBE_B_POS], float)
    b_quat = np.asarray(sensors[SENSOR_CUBE_B_QUAT], float)
    return {
        "reach": observe_reach(ee, a_pos, cfg),
        "hold": observe_hold(left, right, cfg, ee, a_pos),
        "preplace": observe_preplace(a_pos, a_quat, b_pos, b_quat, cfg),
        "placed": observe_placed(a_pos, a_quat, b_pos, b_quat, left, right, cfg),
    }


def observe_sensordata(
    sensordata: Array, layout: SensorLayout, cfg: ObserverConfig | None = None
) -> dict[str, int]:
    """``observe`` on one sensordata vector (nsensor,) read through ``layout``."""
    return observe({n: layout.get(sensordata, n) for n in OBSERVED_SENSORS}, cfg)


_QUATS = (SENSOR_CUBE_A_QUAT, SENSOR_CUBE_B_QUAT)


class PickPlaceStateObserver:
    """``{"reach", "hold", "preplace", "placed"}`` (0 = holds) of a pick-place State, from
    the world's sensors that the State carries as extras under their names."""

    def __init__(self, thresholds: ObserverConfig) -> None:
        self.thresholds = thresholds

    def __call__(self, state: State) -> dict[str, int]:
        """The observation of ``state``; :class:`StateObservationError` names a bad extra."""
        sensors: dict[str, Array] = {}
        for name, shape in OBSERVED_SENSORS.items():
            value = state.extras.get(name)
            if value is None:
                raise StateObservationError(f"pick-place state lacks extras[{name!r}]")
            if value.shape != shape:
                raise StateObservationError(
                    f"extras[{name!r}] must have shape {shape}, got {value.shape}"
                )
            if not np.isfinite(value).all():
                raise StateObservationError(f"extras[{name!r}] must be finite")
            if name in _QUATS and not float(norm(value)) > 1e-9:
                raise StateObservationError(f"extras[{name!r}] is a zero quaternion")
            sensors[name] = value
        return observe(sensors, self.thresholds)

    def planner_extras(self, state: State) -> dict[str, Array]:
        """None: the pick-place actions take no parameters from the State."""
        return {}
