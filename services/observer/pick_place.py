"""The pick-place state observer: reach / hold / preplace / placed from a State's extras.

The pick-place bridge publishes the world's sensors as extras under their
sensor names (``ee_pos``, ``fingertip_left_pos``, ``fingertip_right_pos``,
``cube_a_pos``, ``cube_a_quat``, ``cube_b_pos``, ``cube_b_quat``; m and
quaternions w x y z). This observer hands them to
:func:`~m3p2i_aip.scenarios.pick_place.observer.observe` with the scenario's
thresholds (``PickPlaceConfig().observer``), the function
``PickPlaceScenario.observe(world)`` applies to the world's sensordata.
"""

from __future__ import annotations

import numpy as np

from ...scenarios.pick_place.observer import OBSERVED_SENSORS, observe
from ...scenarios.pick_place.observer import ObserverConfig as Thresholds
from ...scenarios.pick_place.scene import SENSOR_CUBE_A_QUAT, SENSOR_CUBE_B_QUAT
from ...schemas.messages import State
from .core import ObserverConfig, StateObservationError

__all__ = ["OBSERVED_EXTRAS", "PickPlaceStateObserver"]

#: The extras the observation is computed from, with their shapes (the observer's sensors).
OBSERVED_EXTRAS: dict[str, tuple[int, ...]] = OBSERVED_SENSORS
_QUATS = (SENSOR_CUBE_A_QUAT, SENSOR_CUBE_B_QUAT)


class PickPlaceStateObserver:
    """``{"reach", "hold", "preplace", "placed"}`` (0 = holds) of a pick-place State.

    Args:
        config: the observer node's options (only ``scenario`` applies here).
        thresholds: the pick-place thresholds (default: ``PickPlaceConfig().observer``,
            what the in-process episode uses).
    """

    def __init__(self, config: ObserverConfig, thresholds: Thresholds | None = None) -> None:
        if thresholds is None:
            from ...scenarios.pick_place.scenario import PickPlaceConfig

            thresholds = PickPlaceConfig().observer
        self.config = config
        self.thresholds = thresholds

    def __call__(self, state: State) -> dict[str, int]:
        """The observation of ``state``; :class:`StateObservationError` names a bad extra."""
        sensors: dict[str, np.ndarray] = {}
        for name, shape in OBSERVED_EXTRAS.items():
            value = state.extras.get(name)
            if value is None:
                raise StateObservationError(f"pick-place state lacks extras[{name!r}]")
            if value.shape != shape:
                raise StateObservationError(
                    f"extras[{name!r}] must have shape {shape}, got {value.shape}"
                )
            if not np.isfinite(value).all():
                raise StateObservationError(f"extras[{name!r}] must be finite")
            if name in _QUATS and not float(np.linalg.norm(value)) > 1e-9:
                raise StateObservationError(f"extras[{name!r}] is a zero quaternion")
            sensors[name] = value
        return observe(sensors, self.thresholds)

    def planner_extras(self, state: State) -> dict[str, np.ndarray]:
        """None: the pick-place actions take no parameters from the State."""
        return {}
