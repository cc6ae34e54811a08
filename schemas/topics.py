"""Which message travels on which published key: what a recorder, ``echo`` or a bridge
in another language needs to decode a key it did not declare itself.

Under ``m3p2i/<robot>/`` (see :mod:`.keys`)::

    state -> State        cmd -> Command          observation -> Observation
    plan -> Plan          disturbance -> Disturbance
    health/<service>/<id> -> Health

The queryables' request and reply types are in :data:`QUERYABLES`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from .keys import LIVELINESS_ROOT, ROOT, validate_key_expr
from .messages import (
    Command,
    ConfigReply,
    ConfigRequest,
    ControllerState,
    Disturbance,
    Health,
    InfoRequest,
    Message,
    Observation,
    Plan,
    PlannerState,
    State,
)

__all__ = ["QUERYABLES", "TOPICS", "key_exprs", "message_type", "queryable_types"]

#: Published key (relative to ``m3p2i/<robot>/``) -> its message type.
TOPICS: Final[dict[str, type[Message]]] = {
    "state": State,
    "state/paced": State,
    "cmd": Command,
    "observation": Observation,
    "plan": Plan,
    "disturbance": Disturbance,
}

#: Queryable key (relative to ``m3p2i/<robot>/``) -> (request type, reply type), for the
#: queryables a client reads state from (the bridge's and the injector's take commands).
QUERYABLES: Final[dict[str, tuple[type[Message], type[Message]]]] = {
    "planner/state": (InfoRequest, PlannerState),
    "controller/state": (InfoRequest, ControllerState),
    "controller/config": (ConfigRequest, ConfigReply),
}


def _relative(key: str) -> str | None:
    """``m3p2i/<robot>/<rest>`` -> ``<rest>`` (None for other keys and the pool's)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or parts[1] == "pool" or key.startswith(LIVELINESS_ROOT):
        return None
    return "/".join(parts[2:])


def message_type(key: str) -> type[Message] | None:
    """The message type published on the concrete key ``key`` (e.g.
    ``m3p2i/robot0/state`` -> State, ``m3p2i/robot0/health/bridge/0`` -> Health), or
    None for a key that is not one of a robot's topics."""
    rest = _relative(key)
    if rest is None:
        return None
    if rest in TOPICS:
        return TOPICS[rest]
    parts = rest.split("/")
    if len(parts) == 3 and parts[0] == "health":
        return Health
    return None


def queryable_types(key: str) -> tuple[type[Message], type[Message]] | None:
    """(request type, reply type) of the queryable at ``key``, or None if unknown."""
    rest = _relative(key)
    return QUERYABLES.get(rest) if rest is not None else None


def key_exprs(names: Sequence[str], robot: str | None) -> list[str]:
    """Key expressions from names a user gives (``--keys``, ``echo KEY``): a name without
    ``/`` is a key of the robot (``state`` -> ``m3p2i/<robot>/state``; of every robot when
    ``robot`` is None), ``health/**`` too; anything else a key expression as it is.
    ValueError for an invalid one."""
    out = []
    for name in names:
        relative = "/" not in name or name.split("/", 1)[0] in ("health", "planner", "controller")
        expr = f"{ROOT}/{robot or '*'}/{name}" if relative else name
        out.append(validate_key_expr(expr))
    return out
