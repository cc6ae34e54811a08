"""Zenoh transport of the :class:`~.bus.Bus` (eclipse-zenoh 1.x).

Zenoh callbacks only copy the payload bytes into the subscription's mailbox;
decoding and handlers run on the bus's worker threads. Queries go to every
matching queryable (``QueryTarget.ALL``) without consolidation, so a fan-out to
``m3p2i/pool/<pool>/worker/*`` returns one reply per worker; a queryable
replies on its own key, which names the worker.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import zenoh

from ...schemas.codec import DEFAULT_MAX_PAYLOAD
from ...schemas.jsonform import MSGPACK, TEXT
from .bus import Bus, Closer, RawQuery, RawReply
from .config import BusSettings, to_zenoh_config

__all__ = ["ZenohBus"]

_log = logging.getLogger("m3p2i.bus.zenoh")


def _undeclarer(entity: Any) -> Closer:
    def close() -> None:
        try:
            entity.undeclare()
        except zenoh.ZError as exc:  # already gone with the session
            _log.debug("undeclare: %s", exc)

    return close


class ZenohBus(Bus):
    """A :class:`~.bus.Bus` on one Zenoh session.

    Args:
        config: the session's ``zenoh.Config`` (see
            :func:`~.config.to_zenoh_config`); ignored when ``session`` is given.
        session: an already open session to use (closed with the bus).
        name: label for logs and threads.
        max_payload: largest payload decoded, bytes.
    """

    transport = "zenoh"

    def __init__(
        self,
        config: zenoh.Config | None = None,
        *,
        session: zenoh.Session | None = None,
        name: str = "zenoh",
        max_payload: int = DEFAULT_MAX_PAYLOAD,
    ) -> None:
        super().__init__(name=name, max_payload=max_payload)
        self.session = session if session is not None else zenoh.open(config or zenoh.Config())

    @classmethod
    def from_settings(cls, settings: BusSettings, *, name: str | None = None) -> ZenohBus:
        """Open a session configured by ``settings``."""
        return cls(to_zenoh_config(settings), name=name or f"zenoh:{settings.service_id}")

    @property
    def zid(self) -> str:
        """The session's Zenoh id."""
        return str(self.session.zid())

    def _put(self, key: str, payload: bytes, *, block: bool = False) -> None:
        if block:
            self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            self.session.put(key, payload)

    def _declare_publisher(
        self, key: str, *, control: bool = False
    ) -> tuple[Callable[[bytes], None], Closer]:
        if control:
            # not express: an express message takes a batch of its own, and the
            # priority's queue holds few batches (a soak lost 15 States that way)
            publisher = self.session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME)
        else:
            publisher = self.session.declare_publisher(key)
        return publisher.put, _undeclarer(publisher)

    def _subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Closer:
        def callback(sample: zenoh.Sample) -> None:
            on_sample(str(sample.key_expr), sample.payload.to_bytes())

        return _undeclarer(self.session.declare_subscriber(key_expr, callback))

    def _queryable(self, key: str, on_query: Callable[[RawQuery], None]) -> Closer:
        def callback(query: zenoh.Query) -> None:
            holder: list[zenoh.Query] = [query]
            payload = query.payload.to_bytes() if query.payload is not None else None
            encoding = str(query.encoding) if query.encoding is not None else ""

            def finish() -> None:
                holder.clear()  # dropping the last reference finalises the query

            on_query(
                RawQuery(
                    str(query.key_expr),
                    payload,
                    reply=lambda data, enc: holder[0].reply(key, data, encoding=enc),
                    reply_err=lambda error: holder[0].reply_err(
                        error.encode("utf-8"), encoding=TEXT
                    ),
                    finish=finish,
                    parameters=str(query.parameters),
                    encoding=encoding,
                )
            )

        return _undeclarer(self.session.declare_queryable(key, callback))

    def _get(
        self,
        key_expr: str,
        payload: bytes,
        timeout: float,
        on_reply: Callable[[RawReply], None],
        on_done: Callable[[], None],
        *,
        parameters: str = "",
    ) -> None:
        def callback(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                sample = reply.ok
                on_reply(
                    RawReply(
                        str(sample.key_expr), sample.payload.to_bytes(),
                        encoding=str(sample.encoding),
                    )
                )  # fmt: skip
            elif reply.err is not None:
                error = reply.err.payload.to_bytes().decode("utf-8", errors="replace")
                on_reply(RawReply(key_expr, None, error))

        self.session.get(
            zenoh.Selector(key_expr, parameters) if parameters else key_expr,
            zenoh.handlers.Callback(callback, on_done),
            payload=payload,
            encoding=MSGPACK,
            timeout=timeout,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )

    def _declare_token(self, key: str) -> Closer:
        return _undeclarer(self.session.liveliness().declare_token(key))

    def _liveliness_get(self, key_expr: str, timeout: float) -> list[str]:
        return [
            str(reply.ok.key_expr)
            for reply in self.session.liveliness().get(key_expr, timeout=timeout)
            if reply.ok is not None
        ]

    def _liveliness_subscribe(
        self, key_expr: str, on_change: Callable[[str, bool], None], history: bool
    ) -> Closer:
        def callback(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        subscriber = self.session.liveliness().declare_subscriber(
            key_expr, callback, history=history
        )
        return _undeclarer(subscriber)

    def _close_transport(self) -> None:
        self.session.close()
