"""Key-expression builders: the one place that spells the key layout.

Everything of one robot lives under ``m3p2i/<robot>/``::

    m3p2i/<robot>/state | state/paced | cmd | observation | plan | disturbance  (pub/sub)
    m3p2i/<robot>/planner/state | controller/state | controller/config (queryables)
    m3p2i/<robot>/bridge/reset | bridge/disturbance | bridge/estop    (queryables)
    m3p2i/<robot>/bridge/status                                      (queryable)
    m3p2i/<robot>/disturbance/inject                                 (queryable)
    m3p2i/<robot>/health/<service>/<id>                              (pub/sub)
    m3p2i/pool/<pool>/worker/<id>                                    (rollout queryable)
    @m3p2i/<robot>/<service>/<id>                                    (liveliness)
    @m3p2i/pool/<pool>/worker/<id>                                   (liveliness)

Names (robot, service, pool, id) are validated by :func:`validate_name`: one
non-empty chunk of letters, digits, ``_``, ``-`` or ``.``, so no name can add a
level or a wildcard (``/ * $ # ?`` are refused). The robot name ``pool`` is
reserved. Liveliness keys start with the verbatim chunk ``@m3p2i``, which
wildcards never match: list them with :func:`liveliness_all` or
:meth:`RobotKeys.liveliness_all`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

__all__ = [
    "LIVELINESS_ROOT",
    "NAME_PATTERN",
    "ROOT",
    "RobotKeys",
    "liveliness_all",
    "pool_liveliness",
    "pool_workers",
    "validate_key_expr",
    "validate_name",
    "worker_key",
    "worker_liveliness",
]

ROOT: Final[str] = "m3p2i"
LIVELINESS_ROOT: Final[str] = "@m3p2i"
#: Accepted names: one key chunk, at most 64 characters.
NAME_PATTERN: Final[str] = r"^[A-Za-z0-9_.\-]{1,64}$"
_NAME_RE: Final[re.Pattern[str]] = re.compile(NAME_PATTERN)
_FORBIDDEN: Final[str] = "/*$#?"
_RESERVED_ROBOTS: Final[frozenset[str]] = frozenset({"pool"})


def validate_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is a valid single key chunk, else raise ``ValueError``.

    Args:
        name: the robot, service, pool or id name.
        what: what the name is, for the error message.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} must be a non-empty string, got {name!r}")
    bad = sorted({c for c in name if c in _FORBIDDEN})
    if bad:
        raise ValueError(f"{what} {name!r} contains forbidden characters {bad}")
    if not _NAME_RE.match(name):
        raise ValueError(f"{what} {name!r} must match {NAME_PATTERN}")
    return name


def validate_key_expr(key_expr: str) -> str:
    """Check a key expression: ``/``-separated non-empty chunks, each either ``*``,
    ``**`` or free of ``* $ # ?``; no ``**/**``. Returns it unchanged."""
    if not isinstance(key_expr, str) or not key_expr:
        raise ValueError(f"key expression must be a non-empty string, got {key_expr!r}")
    chunks = key_expr.split("/")
    for i, chunk in enumerate(chunks):
        if not chunk:
            raise ValueError(f"key expression {key_expr!r} has an empty chunk")
        if chunk in ("*", "**"):
            if chunk == "**" and i > 0 and chunks[i - 1] == "**":
                raise ValueError(f"key expression {key_expr!r} repeats '**'")
            continue
        if any(c in chunk for c in "*$#?"):
            raise ValueError(
                f"key expression {key_expr!r}: chunk {chunk!r} has '*', '$', '#' or '?'"
            )
    return key_expr


@dataclass(frozen=True)
class RobotKeys:
    """Keys of one robot namespace ``m3p2i/<robot>/``.

    >>> RobotKeys("r1").state
    'm3p2i/r1/state'
    """

    robot: str

    def __post_init__(self) -> None:
        validate_name(self.robot, "robot")
        if self.robot in _RESERVED_ROBOTS:
            raise ValueError(f"robot name {self.robot!r} is reserved")

    @property
    def prefix(self) -> str:
        """``m3p2i/<robot>``."""
        return f"{ROOT}/{self.robot}"

    @property
    def all(self) -> str:
        """``m3p2i/<robot>/**``: every key of this robot."""
        return f"{self.prefix}/**"

    @property
    def state(self) -> str:
        """Bridge -> all: :class:`~m3p2i_aip.schemas.messages.State`."""
        return f"{self.prefix}/state"

    @property
    def state_paced(self) -> str:
        """Bridge -> all: the :class:`~m3p2i_aip.schemas.messages.State` stream at the
        control period (in realtime the first State of every control period of sim time,
        in lock-step every State): for the services that work at the control rate (the
        observer, the injector, a follower), so that they do not receive every State."""
        return f"{self.prefix}/state/paced"

    @property
    def cmd(self) -> str:
        """Controller -> bridge: :class:`~m3p2i_aip.schemas.messages.Command`."""
        return f"{self.prefix}/cmd"

    @property
    def observation(self) -> str:
        """Observer -> planner: :class:`~m3p2i_aip.schemas.messages.Observation`."""
        return f"{self.prefix}/observation"

    @property
    def plan(self) -> str:
        """Planner -> controller: :class:`~m3p2i_aip.schemas.messages.Plan`."""
        return f"{self.prefix}/plan"

    @property
    def disturbance(self) -> str:
        """Bridge -> all: every :class:`~m3p2i_aip.schemas.messages.Disturbance` the bridge
        applied (what happened; to ask for one, query :attr:`bridge_disturbance`)."""
        return f"{self.prefix}/disturbance"

    @property
    def planner_state(self) -> str:
        """Queryable of the planner: ``InfoRequest -> PlannerState``."""
        return f"{self.prefix}/planner/state"

    @property
    def controller_state(self) -> str:
        """Queryable of the controller: ``InfoRequest -> ControllerState``."""
        return f"{self.prefix}/controller/state"

    @property
    def controller_config(self) -> str:
        """Queryable of the controller: ``ConfigRequest -> ConfigReply`` (read or change
        its scenario config at run time: sampling, sample counts, cost weights)."""
        return f"{self.prefix}/controller/config"

    @property
    def bridge_reset(self) -> str:
        """Queryable of the bridge: ``ResetRequest -> ResetReply``."""
        return f"{self.prefix}/bridge/reset"

    @property
    def bridge_disturbance(self) -> str:
        """Queryable of the bridge: ``Disturbance -> Ack`` (applied, or why not)."""
        return f"{self.prefix}/bridge/disturbance"

    @property
    def bridge_estop(self) -> str:
        """Queryable of the bridge: ``Estop -> Ack`` (the emergency stop, on or cleared)."""
        return f"{self.prefix}/bridge/estop"

    @property
    def bridge_status(self) -> str:
        """Queryable of the bridge: ``InfoRequest -> BridgeStatus`` (driving, or held and why)."""
        return f"{self.prefix}/bridge/status"

    @property
    def disturbance_inject(self) -> str:
        """Queryable of the injector: ``Disturbance -> Ack``."""
        return f"{self.prefix}/disturbance/inject"

    def health(self, service: str, service_id: str) -> str:
        """``m3p2i/<robot>/health/<service>/<id>``: periodic Health of one service."""
        return (
            f"{self.prefix}/health/{validate_name(service, 'service')}/"
            f"{validate_name(service_id, 'service id')}"
        )

    @property
    def health_all(self) -> str:
        """``m3p2i/<robot>/health/**``."""
        return f"{self.prefix}/health/**"

    def liveliness(self, service: str, service_id: str) -> str:
        """``@m3p2i/<robot>/<service>/<id>``: liveliness token of one service."""
        return (
            f"{LIVELINESS_ROOT}/{self.robot}/{validate_name(service, 'service')}/"
            f"{validate_name(service_id, 'service id')}"
        )

    def liveliness_service(self, service: str) -> str:
        """``@m3p2i/<robot>/<service>/*``: the tokens of every instance of ``service``."""
        return f"{LIVELINESS_ROOT}/{self.robot}/{validate_name(service, 'service')}/*"

    @property
    def liveliness_all(self) -> str:
        """``@m3p2i/<robot>/**``: every liveliness token of this robot."""
        return f"{LIVELINESS_ROOT}/{self.robot}/**"


def worker_key(pool: str, worker_id: str) -> str:
    """``m3p2i/pool/<pool>/worker/<id>``: rollout queryable ``RolloutRequest -> RolloutResult``."""
    return (
        f"{ROOT}/pool/{validate_name(pool, 'pool')}/worker/{validate_name(worker_id, 'worker id')}"
    )


def pool_workers(pool: str) -> str:
    """``m3p2i/pool/<pool>/worker/*``: every worker of a pool (a query fans out to all)."""
    return f"{ROOT}/pool/{validate_name(pool, 'pool')}/worker/*"


def worker_liveliness(pool: str, worker_id: str) -> str:
    """``@m3p2i/pool/<pool>/worker/<id>``: liveliness token of one rollout worker."""
    return (
        f"{LIVELINESS_ROOT}/pool/{validate_name(pool, 'pool')}/worker/"
        f"{validate_name(worker_id, 'worker id')}"
    )


def pool_liveliness(pool: str) -> str:
    """``@m3p2i/pool/<pool>/worker/*``: liveliness of every worker of a pool."""
    return f"{LIVELINESS_ROOT}/pool/{validate_name(pool, 'pool')}/worker/*"


def liveliness_all() -> str:
    """``@m3p2i/**``: every liveliness token of the system."""
    return f"{LIVELINESS_ROOT}/**"
