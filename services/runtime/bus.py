"""The bus interface every service talks through, independent of the transport.

:class:`Bus` holds the typed API (publish, subscribe, query, liveliness) and all
the shared machinery: the codec, payload rejection and counting, and the hand-off
of handlers to worker threads. A transport (:class:`~.zenoh_bus.ZenohBus`,
:class:`~.memory.MemoryBus`) implements only the raw byte primitives (the
``_``-prefixed abstract methods), so both behave the same by construction.

Handlers run off the transport's thread: each subscription and queryable
owns a worker thread fed by a mailbox (latest-only for state streams, a
bounded drop-oldest queue otherwise). A subscription may opt out with
``on_transport_thread=True`` for a handler that only stores the message and
wakes a thread of its own (the controller's State and Plan): it then decodes
and runs on the transport's thread, one wake-up less per message.

A payload that fails to decode is counted as rejected, logged (rate-limited),
and -- for a query -- answered with an error reply; the subscription keeps
working.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, Self, TypeVar

from pydantic import BaseModel

from ...schemas.codec import DEFAULT_MAX_PAYLOAD, DecodeError, decode, encode
from ...schemas.jsonform import JSON, MSGPACK, decode_json, encode_json, is_json_encoding
from ...schemas.keys import validate_key_expr
from .dispatch import BusStats, EndpointStats, Mailbox, Worker
from .json_reply import parse_parameters, request_of, wants_json

__all__ = [
    "Bus",
    "BusClosedError",
    "Closer",
    "NoReplyError",
    "RequestRefusedError",
    "PendingReplies",
    "Publisher",
    "RawQuery",
    "RawReply",
    "Reply",
    "Subscription",
    "Token",
]

M = TypeVar("M", bound=BaseModel)
Req = TypeVar("Req", bound=BaseModel)
Rep = TypeVar("Rep", bound=BaseModel)
T = TypeVar("T")

#: Undeclares a transport resource.
Closer = Callable[[], None]


class _Handle(Protocol):
    def close(self) -> None: ...


H = TypeVar("H", bound=_Handle)

_log = logging.getLogger("m3p2i.bus")
#: Extra wait beyond a query's timeout for the transport's completion signal, s.
_GET_GRACE_S = 0.25


class BusClosedError(RuntimeError):
    """The bus was used after :meth:`Bus.close`."""


class NoReplyError(TimeoutError):
    """A query got no valid reply before its timeout."""


class RequestRefusedError(ValueError):
    """Raised by a queryable's handler for a request it refuses (too late, invalid): the
    query fails with the message, the request is counted as rejected and the cause
    logged as a warning (1st, 10th, 100th, ... time), without a traceback."""


@dataclass(frozen=True)
class RawReply:
    """A reply as a transport delivers it: payload bytes or an error text, and the
    payload's encoding (``application/msgpack``, ``application/json``; "" unknown)."""

    key: str
    payload: bytes | None
    error: str | None = None
    encoding: str = ""


class TokenBucket:
    """``rate`` events per second on average, bursts of up to ``rate`` (thread-safe)."""

    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.rate = float(rate)
        self.tokens = float(rate)
        self.stamp = time.monotonic()
        self._lock = threading.Lock()

    def take(self) -> bool:
        """Take one token if there is one."""
        with self._lock:
            now = time.monotonic()
            self.tokens = min(self.rate, self.tokens + (now - self.stamp) * self.rate)
            self.stamp = now
            if self.tokens >= 1.0:
                self.tokens -= 1.0
                return True
            return False


class RawQuery:
    """A query as a transport delivers it, with callbacks to answer it once.

    Args:
        key_expr: the query's key expression.
        payload: request bytes (``None`` if the query carried none).
        reply: sends reply bytes with their encoding.
        reply_err: sends an error text (the transport names it ``text/plain``).
        finish: ends the query (no more replies from this queryable).
        parameters: the selector's parameters (``format=json;detail=true``).
        encoding: the payload's encoding ("" if none was given).
    """

    def __init__(
        self,
        key_expr: str,
        payload: bytes | None,
        reply: Callable[[bytes, str], None],
        reply_err: Callable[[str], None],
        finish: Callable[[], None],
        *,
        parameters: str = "",
        encoding: str = "",
    ) -> None:
        self.key_expr = key_expr
        self.payload = payload
        self.parameters = parse_parameters(parameters)
        self.encoding = encoding
        self._reply = reply
        self._reply_err = reply_err
        self._finish = finish
        self._done = False

    def respond(self, payload: bytes, encoding: str = MSGPACK) -> None:
        """Reply with ``payload`` (of ``encoding``) and finish."""
        self._end(lambda: self._reply(payload, encoding))

    def fail(self, error: str) -> None:
        """Reply with an error text and finish."""
        self._end(lambda: self._reply_err(error))

    def _end(self, send: Callable[[], None]) -> None:
        if self._done:
            return
        self._done = True
        try:
            send()
        finally:
            self._finish()


@dataclass(frozen=True)
class Reply(Generic[Rep]):
    """One decoded reply to a query: ``value`` or ``error``, from ``key``."""

    key: str
    value: Rep | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """Whether the reply holds a valid value."""
        return self.value is not None


class Publisher(Generic[M]):
    """A typed publisher on one key; :meth:`put` encodes and sends a message."""

    def __init__(
        self, key: str, model: type[M], send: Callable[[bytes], None], close: Closer
    ) -> None:
        self.key = key
        self.model = model
        self._send = send
        self._close = close
        self._seq = itertools.count(1)
        self._closed = False

    def next_seq(self) -> int:
        """Next sequence number for this publisher's messages (1, 2, ...)."""
        return next(self._seq)

    def put(self, msg: M) -> None:
        """Encode ``msg`` (must be a ``model`` instance) and publish it."""
        if self._closed:
            raise BusClosedError(f"publisher on {self.key} is closed")
        if not isinstance(msg, self.model):
            raise TypeError(
                f"publisher on {self.key} sends {self.model.__name__}, got {type(msg).__name__}"
            )
        self._send(encode(msg))

    def close(self) -> None:
        """Undeclare the publisher."""
        if not self._closed:
            self._closed = True
            self._close()


class Subscription:
    """Handle of a subscription, queryable or liveliness subscription.

    ``worker`` runs the handler; ``None`` for a subscription whose handler runs
    on the transport's thread, where ``in_handler`` is held while it runs.
    """

    def __init__(
        self,
        key_expr: str,
        stats: BusStats,
        worker: Worker[T] | None,
        closer: Closer,
        on_leftover: Callable[[T], None] | None = None,
        on_closed: Callable[[Subscription], None] | None = None,
        in_handler: threading.RLock | None = None,
    ) -> None:
        self.key_expr = key_expr
        self._stats = stats
        self._worker: Worker[object] | None = worker  # type: ignore[assignment]
        self._closer = closer
        self._on_leftover: Callable[[object], None] | None = on_leftover  # type: ignore[assignment]
        self._on_closed = on_closed
        self._in_handler = in_handler
        self._closed = False

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    @property
    def stats(self) -> EndpointStats:
        """Counters of this key expression."""
        return self._stats.get(self.key_expr)

    def wait_idle(self, timeout: float = 1.0) -> bool:
        """Wait until every delivered item was processed; ``False`` on timeout."""
        if self._worker is not None:
            return self._worker.wait_idle(timeout)
        assert self._in_handler is not None
        if not self._in_handler.acquire(timeout=timeout):
            return False
        self._in_handler.release()
        return True

    def close(self, drain_s: float = 0.0) -> None:
        """Undeclare from the transport, then stop the worker thread; with ``drain_s``,
        the worker first handles what was delivered before (at most that long: nothing
        new comes once undeclared), as a recorder must.

        Without a worker, wait for a handler call in progress on the
        transport's thread to return (unless called from that handler).
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._closer()
        finally:
            if self._worker is not None:
                if drain_s > 0:
                    self._worker.wait_idle(drain_s)
                for item in self._worker.stop():
                    if self._on_leftover is not None:
                        self._on_leftover(item)
            elif self._in_handler is not None:
                with self._in_handler:
                    pass
            if self._on_closed is not None:
                self._on_closed(self)


class Token:
    """A declared liveliness token; :meth:`close` withdraws it."""

    def __init__(self, key: str, closer: Closer) -> None:
        self.key = key
        self._closer = closer
        self._closed = False

    def close(self) -> None:
        """Undeclare the token."""
        if not self._closed:
            self._closed = True
            self._closer()


class PendingReplies(Generic[Rep]):
    """Replies of an in-flight query (see :meth:`Bus.get_async`).

    The transport calls ``on_reply`` per reply and ``on_done`` at the end;
    payloads are decoded on the thread that reads :meth:`replies`.
    """

    def __init__(
        self, key_expr: str, model: type[Rep], timeout: float, stats: BusStats, max_payload: int
    ) -> None:
        self.key_expr = key_expr
        self.model = model
        self.timeout = timeout
        self._deadline = time.monotonic() + timeout + _GET_GRACE_S
        self._stats = stats
        self._max_payload = max_payload
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._raw: list[RawReply] = []
        self._decoded: list[Reply[Rep]] = []

    def on_reply(self, raw: RawReply) -> None:
        """Transport callback: one reply arrived."""
        with self._lock:
            self._raw.append(raw)

    def on_done(self) -> None:
        """Transport callback: no more replies will come."""
        self._done.set()

    def done(self) -> bool:
        """Whether the transport signalled completion."""
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for completion, at most until the query's deadline; ``True`` if complete."""
        remaining = max(0.0, self._deadline - time.monotonic())
        if timeout is not None:
            remaining = min(remaining, timeout)
        return self._done.wait(remaining)

    def replies(self, timeout: float | None = None) -> list[Reply[Rep]]:
        """Wait (see :meth:`wait`) and return every reply so far, decoded."""
        self.wait(timeout)
        with self._lock:
            new = self._raw[len(self._decoded) :]
            for raw in new:
                self._decoded.append(self._decode(raw))
            return list(self._decoded)

    def result(self, timeout: float | None = None) -> list[Rep]:
        """Wait and return the valid reply values (errors are logged and counted)."""
        return [r.value for r in self.replies(timeout) if r.value is not None]

    def _decode(self, raw: RawReply) -> Reply[Rep]:
        if raw.payload is None:
            _log.warning("query %s: error reply from %s: %s", self.key_expr, raw.key, raw.error)
            return Reply(key=raw.key, error=raw.error or "error reply")
        try:
            if is_json_encoding(raw.encoding):
                value = decode_json(raw.payload, self.model, max_payload=self._max_payload)
            else:
                value = decode(raw.payload, self.model, max_payload=self._max_payload)
        except DecodeError as exc:
            n = self._stats.add(self.key_expr, "rejected")
            if self._stats.should_log(self.key_expr, "rejected", n):
                _log.warning(
                    "query %s: rejected reply from %s (%d so far): %s",
                    self.key_expr,
                    raw.key,
                    n,
                    exc,
                )
            return Reply(key=raw.key, error=str(exc))
        self._stats.add(self.key_expr, "received")
        return Reply(key=raw.key, value=value)


def _oversize(model: type[BaseModel], payload: bytes, limit: int) -> DecodeError:
    """The codec's refusal of a payload over ``limit`` bytes, made before it is queued."""
    size = len(payload)
    return DecodeError(f"{model.__name__}: payload of {size} bytes exceeds the limit of {limit}")


class Bus(ABC):
    """Typed publish/subscribe, query/reply and liveliness over one transport.

    Args:
        name: label used in logs and thread names.
        max_payload: largest payload decoded, bytes; bigger ones are rejected.
    """

    #: Transport name, e.g. ``"zenoh"`` or ``"memory"``.
    transport: str = "abstract"

    def __init__(self, *, name: str = "bus", max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        self.name = name
        self.max_payload = max_payload
        self.stats = BusStats()
        self._handles: list[_Handle] = []
        self._handles_lock = threading.Lock()
        self._closed = False

    # -- typed API ----------------------------------------------------------------
    def publisher(self, key: str, model: type[M], *, control: bool = False) -> Publisher[M]:
        """Declare a typed publisher on ``key`` (a concrete key expression).

        ``control``: the control loop's own stream (the bridge's States, the
        controller's Commands). A transport with priorities sends it ahead of
        other traffic on every link and hop (Zenoh: priority ``REAL_TIME``), so
        that a burst of large payloads on the same links (a recording, a flood of
        junk) does not queue or drop it.
        """
        self._check_open()
        validate_key_expr(key)
        send, closer = self._declare_publisher(key, control=control)
        stats = self.stats

        def counted(payload: bytes) -> None:
            send(payload)
            stats.add(key, "published")

        pub = Publisher(key, model, counted, lambda: self._untrack_then(pub, closer))
        self._track(pub)
        return pub

    def publish(self, key: str, msg: BaseModel) -> None:
        """Encode and publish one message on ``key`` without declaring a publisher."""
        self._check_open()
        self._put(validate_key_expr(key), encode(msg))

    def put_bytes(self, key: str, payload: bytes, *, block: bool = False) -> None:
        """Publish pre-encoded bytes on ``key`` (interop, fault-injection tests, replay).

        ``block``: wait for room in the transport's queues instead of dropping the
        message when they are full (a replay must not lose what it sends).
        """
        self._check_open()
        self._put(validate_key_expr(key), bytes(payload), block=block)

    def subscribe(
        self,
        key_expr: str,
        model: type[M],
        handler: Callable[[M], object],
        *,
        latest_only: bool = False,
        queue_size: int = 64,
        on_transport_thread: bool = False,
    ) -> Subscription:
        """Subscribe to ``key_expr`` (``*`` and ``**`` allowed) with a typed handler.

        Args:
            key_expr: key expression to match.
            model: message class payloads are decoded into.
            handler: called with each valid message on the subscription's worker
                thread; exceptions are logged and counted.
            latest_only: keep only the newest undelivered message (state streams).
            queue_size: mailbox capacity otherwise (oldest dropped when full).
            on_transport_thread: decode and call ``handler`` on the transport's
                thread instead, saving the wake-up of a worker thread (tens of
                microseconds, more on a busy machine). Only for a handler that
                returns within microseconds and never blocks (e.g. one that
                stores the message and wakes a thread of its own): while it
                runs, the transport delivers nothing else on that link. Calls
                are still one at a time; nothing is queued, so ``latest_only``
                and ``queue_size`` do not apply.
        """
        self._check_open()
        validate_key_expr(key_expr)

        def process(item: tuple[str, bytes]) -> None:
            key, payload = item
            try:
                msg = decode(payload, model, max_payload=self.max_payload)
            except DecodeError as exc:
                self._reject(key_expr, key, exc)
                return
            self.stats.add(key_expr, "received")
            try:
                handler(msg)
            except Exception:
                n = self.stats.add(key_expr, "handler_errors")
                if self.stats.should_log(key_expr, "handler_errors", n):
                    _log.exception("%s: handler of %s failed (%d so far)", self.name, key, n)

        if on_transport_thread:
            in_handler = threading.RLock()
            sub: Subscription | None = None

            def on_sample_inline(key: str, payload: bytes) -> None:
                with in_handler:
                    if sub is None or not sub.closed:
                        process((key, payload))

            closer = self._subscribe(key_expr, on_sample_inline)
            sub = Subscription(
                key_expr, self.stats, None, closer, on_closed=self._untrack, in_handler=in_handler
            )
            return self._track(sub)

        mailbox: Mailbox[tuple[str, bytes]] = Mailbox(1 if latest_only else queue_size)

        def on_sample(key: str, payload: bytes) -> None:
            if len(payload) > self.max_payload:  # refused before it waits: a full mailbox
                self._reject(key_expr, key, _oversize(model, payload, self.max_payload))
                return  # of them would hold queue_size times the limit
            if mailbox.put((key, payload)) is not None:
                self.stats.add(key_expr, "dropped")

        worker = Worker(f"{self.name}:sub:{key_expr}", mailbox, process)
        closer = self._subscribe(key_expr, on_sample)
        return self._track(
            Subscription(key_expr, self.stats, worker, closer, on_closed=self._untrack)
        )

    def subscribe_raw(
        self,
        key_expr: str,
        handler: Callable[[str, bytes], object],
        *,
        queue_size: int = 4096,
    ) -> Subscription:
        """Subscribe to ``key_expr`` with an undecoded handler ``handler(key, payload)``.

        For tools that keep the bytes as they travelled (the recorder) or decode by
        key (``m3p2i echo``). The handler runs on the subscription's worker thread;
        samples beyond ``queue_size`` waiting are dropped oldest first and counted.
        """
        self._check_open()
        validate_key_expr(key_expr)
        return self._pair_subscription(
            "raw", key_expr, handler, queue_size, lambda put: self._subscribe(key_expr, put)
        )

    def _pair_subscription(
        self,
        kind: str,
        key_expr: str,
        handler: Callable[[str, Any], object],
        queue_size: int,
        declare: Callable[[Callable[[str, Any], None]], Callable[[], None]],
    ) -> Subscription:
        """A subscription whose transport callback hands ``(key, value)`` pairs to
        ``handler`` on a worker thread through a drop-oldest mailbox of ``queue_size``
        (drops, receipts and handler errors counted on ``key_expr``); ``declare(put)``
        declares the transport side and returns its closer."""
        mailbox: Mailbox[tuple[str, Any]] = Mailbox(queue_size)

        def put(key: str, value: Any) -> None:
            if mailbox.put((key, value)) is not None:
                self.stats.add(key_expr, "dropped")

        def process(item: tuple[str, Any]) -> None:
            self.stats.add(key_expr, "received")
            try:
                handler(*item)
            except Exception:
                n = self.stats.add(key_expr, "handler_errors")
                if self.stats.should_log(key_expr, "handler_errors", n):
                    _log.exception("%s: %s handler of %s failed (%d)", self.name, kind,
                                   item[0], n)  # fmt: skip

        worker = Worker(f"{self.name}:{kind}:{key_expr}", mailbox, process)
        closer = declare(put)
        return self._track(
            Subscription(key_expr, self.stats, worker, closer, on_closed=self._untrack)
        )

    def queryable(
        self,
        key: str,
        request_model: type[Req],
        reply_model: type[Rep],
        handler: Callable[[Req], Rep],
        *,
        queue_size: int = 16,
        max_rate: float | None = None,
    ) -> Subscription:
        """Answer queries on ``key``: decode the request, reply with ``handler(request)``.

        A request that fails to decode, a handler exception or a reply of the
        wrong type are answered with an error reply and counted. With
        ``max_rate`` (queries per second, a burst of a second's worth allowed)
        the valid requests beyond it are answered "busy" and counted as
        dropped: a flood of queries cannot take the service's CPU. Junk is
        refused before the limit is asked (its decode is cheap and bounded by
        the codec's limits), so a flood of junk cannot use up the budget of
        the valid requests either. (The transport does not say who sent a
        query, so the limit is the queryable's, for every client together.)

        The reply is msgpack, or JSON when the query asks for it (a selector
        parameter ``format=json`` or a JSON payload), and names its encoding; a
        query without payload gets the request built from the selector's other
        parameters and the model's defaults (:mod:`.json_reply`), so independent
        clients (zenoh-cli, a shell script) read state without our codec.
        """
        self._check_open()
        validate_key_expr(key)
        mailbox: Mailbox[RawQuery] = Mailbox(queue_size)
        bucket = TokenBucket(max_rate) if max_rate is not None else None

        def on_query(query: RawQuery) -> None:
            if query.payload is not None and len(query.payload) > self.max_payload:
                exc = _oversize(request_model, query.payload, self.max_payload)
                self._reject(key, query.key_expr, exc)
                query.fail(str(exc))
                return
            evicted = mailbox.put(query)
            if evicted is not None:
                self.stats.add(key, "dropped")
                evicted.fail(f"queryable {key}: queue full")

        def process(query: RawQuery) -> None:
            as_json = wants_json(query.parameters, query.encoding)
            try:
                request = request_of(
                    request_model, query.payload, query.parameters, query.encoding,
                    self.max_payload,
                )  # fmt: skip
            except DecodeError as exc:
                self._reject(key, query.key_expr, exc)
                query.fail(str(exc))
                return
            if bucket is not None and not bucket.take():
                self.stats.add(key, "dropped")
                query.fail(f"queryable {key}: busy (more than {max_rate:g} queries/s)")
                return
            self.stats.add(key, "received")
            try:
                reply = handler(request)
                if not isinstance(reply, reply_model):
                    raise TypeError(
                        f"handler returned {type(reply).__name__}, expected {reply_model.__name__}"
                    )
                payload = encode_json(reply) if as_json else encode(reply)
            except RequestRefusedError as exc:
                n = self.stats.add(key, "rejected")
                if self.stats.should_log(key, "rejected", n):
                    _log.warning("%s: refused a request on %s (%d so far): %s", self.name, key,
                                 n, exc)  # fmt: skip
                query.fail(str(exc))
                return
            except Exception as exc:
                n = self.stats.add(key, "handler_errors")
                if self.stats.should_log(key, "handler_errors", n):
                    _log.exception("%s: queryable %s failed (%d so far)", self.name, key, n)
                query.fail(f"queryable {key}: {type(exc).__name__}: {exc}")
                return
            query.respond(payload, JSON if as_json else MSGPACK)

        worker = Worker(f"{self.name}:qbl:{key}", mailbox, process)
        closer = self._queryable(key, on_query)
        return self._track(
            Subscription(
                key,
                self.stats,
                worker,
                closer,
                on_leftover=lambda q: q.fail(f"queryable {key}: closing"),
                on_closed=self._untrack,
            )
        )

    def get_async(
        self,
        key_expr: str,
        request: BaseModel,
        reply_model: type[Rep],
        *,
        timeout: float = 1.0,
        parameters: str = "",
    ) -> PendingReplies[Rep]:
        """Send a query to every queryable matching ``key_expr``; return at once.

        Args:
            key_expr: key expression of the queryables (wildcards fan out).
            request: request message (sent as msgpack).
            reply_model: expected reply class (a JSON reply is read as JSON).
            timeout: how long replies are awaited, s.
            parameters: the selector's parameters, e.g. ``format=json``.
        """
        self._check_open()
        validate_key_expr(key_expr)
        pending = PendingReplies(key_expr, reply_model, timeout, self.stats, self.max_payload)
        self._get(
            key_expr, encode(request), timeout, pending.on_reply, pending.on_done,
            parameters=parameters,
        )  # fmt: skip
        return pending

    def get(
        self,
        key_expr: str,
        request: BaseModel,
        reply_model: type[Rep],
        *,
        timeout: float = 1.0,
        parameters: str = "",
    ) -> list[Rep]:
        """Query and wait: the valid replies (error replies are logged, not returned)."""
        return self.get_async(
            key_expr, request, reply_model, timeout=timeout, parameters=parameters
        ).result()

    def get_one(
        self,
        key_expr: str,
        request: BaseModel,
        reply_model: type[Rep],
        *,
        timeout: float = 1.0,
        parameters: str = "",
    ) -> Rep:
        """Query and return the first valid reply; raise :class:`NoReplyError` if none."""
        replies = self.get_async(
            key_expr, request, reply_model, timeout=timeout, parameters=parameters
        ).replies()
        for reply in replies:
            if reply.value is not None:
                return reply.value
        errors = "; ".join(f"{r.key}: {r.error}" for r in replies) or "no reply"
        raise NoReplyError(f"query {key_expr} within {timeout} s: {errors}")

    def declare_token(self, key: str) -> Token:
        """Declare a liveliness token (e.g. ``RobotKeys.liveliness(service, id)``)."""
        self._check_open()
        validate_key_expr(key)
        closer = self._declare_token(key)
        token = Token(key, lambda: self._untrack_then(token, closer))
        self._track(token)
        return token

    def liveliness(self, key_expr: str, *, timeout: float = 1.0) -> list[str]:
        """Keys of the live tokens matching ``key_expr``, sorted and unique."""
        self._check_open()
        return sorted(set(self._liveliness_get(validate_key_expr(key_expr), timeout)))

    def subscribe_liveliness(
        self,
        key_expr: str,
        handler: Callable[[str, bool], object],
        *,
        history: bool = True,
        queue_size: int = 1024,
    ) -> Subscription:
        """Call ``handler(key, alive)`` when a matching token appears or goes.

        Args:
            key_expr: token key expression, e.g. ``@m3p2i/r1/**``.
            handler: run on the subscription's worker thread.
            history: also report the tokens alive at declaration.
            queue_size: mailbox capacity.
        """
        self._check_open()
        validate_key_expr(key_expr)
        return self._pair_subscription(
            "live", key_expr, handler, queue_size,
            lambda put: self._liveliness_subscribe(key_expr, put, history),
        )  # fmt: skip

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def close(self) -> None:
        """Undeclare everything (newest first), stop the workers, close the transport."""
        if self._closed:
            return
        self._closed = True
        with self._handles_lock:
            handles = list(reversed(self._handles))
        for handle in handles:
            try:
                handle.close()
            except Exception:
                _log.exception("%s: error while closing %r", self.name, handle)
        self._close_transport()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- helpers ------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BusClosedError(f"bus {self.name} is closed")

    def _reject(self, stat_key: str, key: str, exc: DecodeError) -> None:
        n = self.stats.add(stat_key, "rejected")
        if self.stats.should_log(stat_key, "rejected", n):
            _log.warning("%s: rejected payload on %s (%d so far): %s", self.name, key, n, exc)

    def _track(self, handle: H) -> H:
        with self._handles_lock:
            self._handles.append(handle)
        return handle

    def _untrack(self, handle: _Handle) -> None:
        with self._handles_lock:
            if handle in self._handles:
                self._handles.remove(handle)

    def _untrack_then(self, handle: _Handle, closer: Closer) -> None:
        self._untrack(handle)
        closer()

    # -- transport primitives -------------------------------------------------------
    @abstractmethod
    def _put(self, key: str, payload: bytes, *, block: bool = False) -> None:
        """Send ``payload`` on ``key`` once (``block``: never dropped for congestion)."""

    @abstractmethod
    def _declare_publisher(
        self, key: str, *, control: bool = False
    ) -> tuple[Callable[[bytes], None], Closer]:
        """Declare a publisher (``control``: see :meth:`publisher`); return its send
        function and its closer."""

    @abstractmethod
    def _subscribe(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> Closer:
        """Call ``on_sample(key, payload)`` (quickly, never blocking) per sample."""

    @abstractmethod
    def _queryable(self, key: str, on_query: Callable[[RawQuery], None]) -> Closer:
        """Call ``on_query`` per query; the query is answered later via its callbacks."""

    @abstractmethod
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
        """Send a query (``payload`` msgpack, the selector's ``parameters``); call
        ``on_reply`` per reply and ``on_done`` once at the end."""

    @abstractmethod
    def _declare_token(self, key: str) -> Closer:
        """Declare a liveliness token."""

    @abstractmethod
    def _liveliness_get(self, key_expr: str, timeout: float) -> list[str]:
        """Keys of the live tokens matching ``key_expr``."""

    @abstractmethod
    def _liveliness_subscribe(
        self, key_expr: str, on_change: Callable[[str, bool], None], history: bool
    ) -> Closer:
        """Call ``on_change(key, alive)`` per token change."""

    @abstractmethod
    def _close_transport(self) -> None:
        """Release the transport (session) after every handle was closed."""
