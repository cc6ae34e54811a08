"""The world-export add-on: one episode's world for a bridge written without this
package (``m3p2i export world``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from ...core.scenario import FieldError, Scenario
from ...core.types import Array
from ...schemas.messages import ResetRequest

__all__ = ["WorldExport", "WorldFile", "export_world_of"]


@dataclass(frozen=True)
class WorldFile:
    """One episode's world as a MuJoCo model a bridge steps, the start, and how its
    States are made.

    mjcf: the world model (MJCF text), stepped at its own timestep with ``data.ctrl``
    the command; qpos (nq,), qvel (nv,), mocap_pos (nmocap, 3), mocap_quat
    (nmocap, 4): the start; ctrl_hold (nu,): the command that holds the robot
    still; constants: State extras that stay as they are for the episode (name ->
    array); qpos_extras: State extras that are a slice of qpos (name -> (start,
    stop)); notes: what the file's world leaves out of the scenario's (e.g. a
    moving obstacle parked).
    """

    mjcf: str
    qpos: Array
    qvel: Array
    mocap_pos: Array
    mocap_quat: Array
    ctrl_hold: Array
    constants: Mapping[str, Array] = field(default_factory=dict)
    qpos_extras: Mapping[str, tuple[int, int]] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


@runtime_checkable
class WorldExport(Protocol):
    """A scenario whose world is a MuJoCo model and a start."""

    def export_world(self, request: ResetRequest) -> WorldFile:
        """The world of ``request``'s episode; :class:`FieldError` for a bad request, or
        (field ``scenario``) when this episode's world is more than a model can say."""
        ...


def export_world_of(scenario: Scenario, request: ResetRequest) -> WorldFile:
    """``scenario``'s world of ``request``; a scenario without the add-on refuses on field
    ``scenario`` (after the request itself is checked)."""
    if isinstance(scenario, WorldExport):
        return scenario.export_world(request)
    scenario.check_request(request)
    raise FieldError("scenario", f"{scenario.name} cannot export its world (it has no "
                     "export_world, see scenarios/addons)")  # fmt: skip
