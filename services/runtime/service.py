"""Base class of a service node: logging, liveliness, health and shutdown.

A service subclasses :class:`Service`, declares its subscriptions, publishers
and queryables in :meth:`Service.setup` and releases its own resources in
:meth:`Service.teardown`. :meth:`Service.run_forever` starts it, publishes
:class:`~m3p2i_aip.schemas.messages.Health` every ``health_period`` seconds on
``m3p2i/<robot>/health/<service>/<id>``, holds the liveliness token
``@m3p2i/<robot>/<service>/<id>`` and returns after SIGINT/SIGTERM or
:meth:`Service.stop`.
"""

from __future__ import annotations

import logging
import re
import signal
import threading
import time
from collections.abc import MutableMapping
from types import FrameType
from typing import Any, Literal, Self

from ...schemas.keys import RobotKeys, validate_name
from ...schemas.messages import Health
from .bus import Bus, Publisher, Token
from .config import BusSettings
from .connect import open_bus
from .dispatch import LogLimit

__all__ = ["Service", "ServiceConflictError", "ServiceLogger", "configure_logging"]

Status = Literal["starting", "ok", "degraded", "stopping"]
#: Distinct causes of refusal a service keeps apart (see :meth:`Service.reject`).
MAX_CAUSES = 256


def configure_logging(level: int | str = logging.INFO) -> None:
    """Log to stderr with time, level and logger name (call once in a service's main)."""
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


class ServiceLogger(logging.LoggerAdapter[logging.Logger]):
    """Prefixes every record with ``[<service>/<id>]``."""

    def process(
        self, msg: Any, kwargs: MutableMapping[str, Any]
    ) -> tuple[Any, MutableMapping[str, Any]]:
        """Add the service prefix."""
        extra = self.extra or {}
        return f"[{extra.get('service')}/{extra.get('id')}] {msg}", kwargs


class ServiceConflictError(RuntimeError):
    """A service of the same name and id is live already."""


class Service:
    """A service on a bus, with liveliness, health and clean shutdown.

    Args:
        bus: the bus to use.
        name: service name, e.g. ``bridge`` (one key chunk).
        robot: robot namespace.
        service_id: instance id.
        health_period: seconds between Health messages (``<= 0`` disables them).
        owns_bus: close the bus when the service stops.
    """

    #: How long to look for a live twin of this service at start, s.
    conflict_wait = 0.5

    def __init__(
        self,
        bus: Bus,
        name: str,
        *,
        robot: str,
        service_id: str = "0",
        health_period: float = 1.0,
        owns_bus: bool = False,
    ) -> None:
        self.bus = bus
        self.name = validate_name(name, "service")
        self.service_id = validate_name(service_id, "service id")
        self.keys = RobotKeys(robot)
        self.health_period = health_period
        self.owns_bus = owns_bus
        self.log = ServiceLogger(
            logging.getLogger(f"m3p2i.{self.name}"), {"service": self.name, "id": self.service_id}
        )
        self.status: Status = "starting"
        self.stop_event = threading.Event()
        self._started_at = time.monotonic()
        self._token: Token | None = None
        self._health_pub: Publisher[Health] | None = None
        self._health_thread: threading.Thread | None = None
        self._started = False
        self._stopped = False
        self._refusals: dict[tuple[str, str], int] = {}
        self.log_limit = LogLimit()  # how often a repeated warning is logged, per cause
        self._refusals_lock = threading.Lock()

    @classmethod
    def from_settings(cls, settings: BusSettings, **kwargs: Any) -> Self:
        """Open the bus of ``settings`` and build the service on it (owning the bus).

        ``kwargs`` go to the subclass constructor, which must accept ``bus``,
        ``robot`` and ``service_id`` keywords.
        """
        bus = open_bus(settings)
        kwargs.setdefault("robot", settings.robot)
        kwargs.setdefault("service_id", settings.service_id)
        kwargs.setdefault("owns_bus", True)
        try:
            return cls(bus=bus, **kwargs)
        except Exception:
            bus.close()
            raise

    # -- hooks ----------------------------------------------------------------------
    def setup(self) -> None:
        """Declare subscriptions, publishers and queryables (override)."""

    def teardown(self) -> None:
        """Release the service's own resources (override); bus handles close anyway."""

    # -- refused input ---------------------------------------------------------------
    def reject(self, key: str, reason: str, *, counter: str = "rejected") -> int:
        """Count a refused message on ``key`` (the ``counter`` of Health's counters) and
        log why: the first time a cause appears, then at most once a minute with the
        count since the line before, however fast a broken sender repeats it
        (:class:`~.dispatch.LogLimit`) (a cause is the reason with its numbers left out;
        past :data:`MAX_CAUSES` of them, as a sender's made-up names would make, the new
        ones count and log as one, ``(other causes)``). Returns the cause's count."""
        self.bus.stats.add(key, counter)
        cause = re.sub(r"[-+]?\d[\d.e+-]*", "#", reason)[:120]
        with self._refusals_lock:
            if (key, cause) not in self._refusals and len(self._refusals) >= MAX_CAUSES:
                cause = "(other causes)"
            n = self._refusals.get((key, cause), 0) + 1
            self._refusals[(key, cause)] = n
        due = self.log_limit.due((key, cause), n)
        if due is not None and n == 1:
            self.log.warning("refused a message on %s (1 of this kind): %s", key, reason)
        elif due is not None:
            self.log.warning(
                "refused a message on %s (%d of this kind, %d in the last %.0f s): %s",
                key, n, due[0], due[1], reason,
            )  # fmt: skip
        return n

    def refusals(self) -> dict[str, int]:
        """``{"<key>: <cause>": count}`` of everything :meth:`reject` counted."""
        with self._refusals_lock:
            return {f"{k}: {c}": n for (k, c), n in self._refusals.items()}

    # -- lifecycle ------------------------------------------------------------------
    @property
    def liveliness_key(self) -> str:
        """``@m3p2i/<robot>/<service>/<id>``."""
        return self.keys.liveliness(self.name, self.service_id)

    @property
    def health_key(self) -> str:
        """``m3p2i/<robot>/health/<service>/<id>``."""
        return self.keys.health(self.name, self.service_id)

    def start(self) -> None:
        """Run :meth:`setup`, declare the liveliness token, start health publishing.

        Raises :class:`ServiceConflictError` before any of it when a service of this
        name and id is live already on the robot (two would answer every message).
        """
        if self._started:
            return
        if self.bus.liveliness(self.liveliness_key, timeout=self.conflict_wait):
            raise ServiceConflictError(
                f"another {self.name} with id {self.service_id!r} is live for robot "
                f"{self.keys.robot!r} ({self.liveliness_key}); give this one another --id"
            )
        self._started = True
        self._started_at = time.monotonic()
        self.setup()
        self._health_pub = self.bus.publisher(self.health_key, Health)
        self._token = self.bus.declare_token(self.liveliness_key)
        self.status = "ok"
        self.publish_health()
        if self.health_period > 0:
            self._health_thread = threading.Thread(
                target=self._health_loop, name=f"{self.name}:health", daemon=True
            )
            self._health_thread.start()
        self.log.info("started on %s bus (robot %s)", self.bus.transport, self.keys.robot)

    def health(self) -> Health:
        """Current Health: status, uptime and per-key counters of the bus."""
        snapshot = self.bus.stats.snapshot()
        published = {k: s.published for k, s in snapshot.items() if s.published}
        # a key this service only publishes on has no receive counters
        inputs = {
            k: s
            for k, s in snapshot.items()
            if k not in published or s.received or s.rejected or s.dropped
        }
        return Health(
            seq=self._health_pub.next_seq() if self._health_pub else 0,
            service=self.name,
            id=self.service_id,
            status=self.status,
            uptime_s=time.monotonic() - self._started_at,
            received={k: s.received for k, s in inputs.items()},
            rejected={k: s.rejected for k, s in inputs.items()},
            dropped={k: s.dropped for k, s in inputs.items()},
            published=published,
        )

    def publish_health(self) -> None:
        """Publish one Health message now."""
        if self._health_pub is not None and not self.bus.closed:
            self._health_pub.put(self.health())

    def _health_loop(self) -> None:
        while not self.stop_event.wait(self.health_period):
            try:
                self.publish_health()
            except Exception:
                self.log.exception("health publishing failed")

    def stop(self) -> None:
        """Ask :meth:`run_forever` to return (thread- and signal-safe)."""
        self.stop_event.set()

    def shutdown(self) -> None:
        """Publish a final ``stopping`` Health, run :meth:`teardown`, withdraw the token."""
        if self._stopped:
            return
        self._stopped = True
        self.stop_event.set()
        self.status = "stopping"
        try:
            self.publish_health()
        except Exception:
            self.log.exception("final health publishing failed")
        try:
            self.teardown()
        finally:
            if self._health_thread is not None:
                self._health_thread.join(timeout=2.0)
            if self._token is not None:
                self._token.close()
            if self._health_pub is not None:
                self._health_pub.close()
            if self.owns_bus:
                self.bus.close()
            self.log.info("stopped")

    def run_forever(self, *, handle_signals: bool = True) -> int:
        """Start, wait for SIGINT/SIGTERM or :meth:`stop`, shut down; return exit code 0.

        Signal handlers are installed only from the main thread and restored after.
        """
        previous: dict[int, Any] = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, self._on_signal)
        try:
            self.start()
            while not self.stop_event.wait(0.5):
                pass
        finally:
            self.shutdown()
            for restored, handler in previous.items():
                signal.signal(restored, handler)
        return 0

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.log.info("received %s, stopping", signal.Signals(signum).name)
        self.stop_event.set()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
