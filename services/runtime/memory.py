"""In-memory transport for fast tests: the real codec and Zenoh's key matching.

A :class:`MemoryNetwork` plays the Zenoh network; each :class:`MemoryBus` on it
plays one session. Puts are delivered on the publisher's thread to the
subscribers' mailboxes (handlers still run on their worker threads; those of
``on_transport_thread`` subscriptions on the publisher's thread), queries
reach every matching queryable and end when all of them finished or at the
timeout, liveliness tokens vanish when their bus closes.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from typing import TypeVar

from ...schemas.codec import DEFAULT_MAX_PAYLOAD
from ...schemas.jsonform import MSGPACK
from .bus import Bus, Closer, RawQuery, RawReply
from .keyexpr import intersects

__all__ = ["MemoryBus", "MemoryNetwork"]

C = TypeVar("C")


class MemoryNetwork:
    """An in-process network shared by the :class:`MemoryBus` instances on it."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._ids = itertools.count()
        self._subscribers: dict[int, tuple[str, Callable[[str, bytes], None]]] = {}
        self._queryables: dict[int, tuple[str, Callable[[RawQuery], None]]] = {}
        self._tokens: dict[int, str] = {}
        self._live_subscribers: dict[int, tuple[str, Callable[[str, bool], None]]] = {}

    def bus(self, name: str = "memory", *, max_payload: int = DEFAULT_MAX_PAYLOAD) -> MemoryBus:
        """Open a new bus (a "session") on this network."""
        return MemoryBus(self, name=name, max_payload=max_payload)

    def _register(self, table: dict[int, C], entry: C) -> tuple[int, Closer]:
        with self._lock:
            handle = next(self._ids)
            table[handle] = entry

        def close() -> None:
            with self._lock:
                table.pop(handle, None)

        return handle, close

    def put(self, key: str, payload: bytes) -> None:
        """Deliver ``payload`` to every subscriber whose key expression intersects ``key``."""
        with self._lock:
            targets = [cb for expr, cb in self._subscribers.values() if intersects(expr, key)]
        for callback in targets:
            callback(key, payload)

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> Closer:
        """Register a subscriber; return its closer."""
        return self._register(self._subscribers, (key_expr, callback))[1]

    def declare_queryable(self, key: str, callback: Callable[[RawQuery], None]) -> Closer:
        """Register a queryable; return its closer."""
        return self._register(self._queryables, (key, callback))[1]

    def query(
        self,
        key_expr: str,
        payload: bytes,
        timeout: float,
        on_reply: Callable[[RawReply], None],
        on_done: Callable[[], None],
        *,
        parameters: str = "",
        encoding: str = "",
    ) -> None:
        """Send a query (with the selector's ``parameters`` and the payload's
        ``encoding``) to every matching queryable; replies after ``timeout`` are dropped."""
        with self._lock:
            targets = [(k, cb) for k, cb in self._queryables.values() if intersects(k, key_expr)]
        state = {"remaining": len(targets), "open": True}
        lock = threading.Lock()

        def close_query() -> None:
            with lock:
                was_open, state["open"] = state["open"], False
            if was_open:
                timer.cancel()
                on_done()

        def finish_one() -> None:
            with lock:
                state["remaining"] -= 1
                last = state["remaining"] == 0
            if last:
                close_query()

        def replier(key: str) -> tuple[Callable[[bytes, str], None], Callable[[str], None]]:
            def send(raw: RawReply) -> None:
                with lock:
                    if state["open"]:
                        on_reply(raw)

            def ok(data: bytes, data_encoding: str) -> None:
                send(RawReply(key, data, encoding=data_encoding))

            def err(error: str) -> None:
                send(RawReply(key, None, error, encoding="text/plain"))

            return ok, err

        timer = threading.Timer(timeout, close_query)
        timer.daemon = True
        if not targets:
            on_done()
            return
        timer.start()
        for key, callback in targets:
            ok, err = replier(key)
            callback(
                RawQuery(
                    key_expr, payload, reply=ok, reply_err=err, finish=finish_one,
                    parameters=parameters, encoding=encoding,
                )
            )  # fmt: skip

    def declare_token(self, key: str) -> Closer:
        """Declare a liveliness token and announce it; return its closer."""
        _, remove = self._register(self._tokens, key)
        self._announce(key, True)

        def close() -> None:
            remove()
            self._announce(key, False)

        return close

    def tokens(self, key_expr: str) -> list[str]:
        """Keys of the tokens matching ``key_expr``."""
        with self._lock:
            return [k for k in self._tokens.values() if intersects(k, key_expr)]

    def subscribe_liveliness(
        self, key_expr: str, callback: Callable[[str, bool], None], history: bool
    ) -> Closer:
        """Register a liveliness subscriber (optionally told the current tokens)."""
        with self._lock:
            _, close = self._register(self._live_subscribers, (key_expr, callback))
            current = self.tokens(key_expr) if history else []
        for key in current:
            callback(key, True)
        return close

    def _announce(self, key: str, alive: bool) -> None:
        with self._lock:
            targets = [cb for e, cb in self._live_subscribers.values() if intersects(e, key)]
        for callback in targets:
            callback(key, alive)


class MemoryBus(Bus):
    """A :class:`~.bus.Bus` on a :class:`MemoryNetwork` (a private one if not given)."""

    transport = "memory"

    def __init__(
        self,
        network: MemoryNetwork | None = None,
        *,
        name: str = "memory",
        max_payload: int = DEFAULT_MAX_PAYLOAD,
    ) -> None:
        super().__init__(name=name, max_payload=max_payload)
        self.network = network if network is not None else MemoryNetwork()

    def _put(self, key: str, payload: bytes, *, block: bool = False) -> None:
        self.network.put(key, payload)  # delivered at once: nothing to block on

    def _declare_publisher(
        self, key: str, *, control: bool = False
    ) -> tuple[Callable[[bytes], None], Closer]:
        network = self.network  # one process, no queues: every stream is delivered at once
        return (lambda payload: network.put(key, payload)), (lambda: None)

    def _subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Closer:
        return self.network.subscribe(key_expr, on_sample)

    def _queryable(self, key: str, on_query: Callable[[RawQuery], None]) -> Closer:
        return self.network.declare_queryable(key, on_query)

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
        self.network.query(
            key_expr, payload, timeout, on_reply, on_done, parameters=parameters,
            encoding=MSGPACK,
        )  # fmt: skip

    def _declare_token(self, key: str) -> Closer:
        return self.network.declare_token(key)

    def _liveliness_get(self, key_expr: str, timeout: float) -> list[str]:
        return self.network.tokens(key_expr)

    def _liveliness_subscribe(
        self, key_expr: str, on_change: Callable[[str, bool], None], history: bool
    ) -> Closer:
        return self.network.subscribe_liveliness(key_expr, on_change, history)

    def _close_transport(self) -> None:
        """Nothing to release: every registration was closed with its handle."""
