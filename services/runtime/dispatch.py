"""Hand-off from the transport's thread to per-subscription worker threads.

A transport callback only appends the raw payload to a :class:`Mailbox` and
returns; a :class:`Worker` thread decodes and runs the handler (subscriptions
made with ``on_transport_thread=True`` skip this hand-off, see
:meth:`~.bus.Bus.subscribe`). A mailbox of
capacity 1 keeps only the newest item (ring semantics for state streams);
larger mailboxes drop their oldest item when full. Drops are counted in
:class:`BusStats` together with received, rejected and handler-error counts.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import asdict, dataclass
from typing import Generic, TypeVar

__all__ = ["BusStats", "EndpointStats", "LogLimit", "Mailbox", "Worker"]

T = TypeVar("T")
_log = logging.getLogger("m3p2i.bus")


class LogLimit:
    """Rate limit for a repeated warning, per cause: its first time, then at most one line
    every ``every_s`` seconds however fast it repeats (a broken sensor at 100 Hz, a
    flood of bad payloads); the counts go on in the stats and in Health."""

    def __init__(self, every_s: float = 60.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.every_s = every_s
        self._clock = clock  # seconds
        self._lock = threading.Lock()
        self._last: dict[Hashable, tuple[float, int]] = {}  # cause -> (logged at, count)

    def due(self, cause: Hashable, count: int) -> tuple[int, float] | None:
        """Whether to log ``cause`` at its ``count``-th time: None if not, else (how many
        came since the line before, the seconds since it); ``(count, inf)`` the first time."""
        now = self._clock()
        with self._lock:
            at, then = self._last.get(cause, (-math.inf, 0))
            if now - at < self.every_s:
                return None
            self._last[cause] = (now, count)
        return count - then, now - at


@dataclass
class EndpointStats:
    """Counters of one subscription, queryable or query key expression.

    Attributes:
        received: payloads decoded and handed to the handler.
        rejected: payloads the codec refused.
        dropped: payloads lost because the mailbox was full (or superseded).
        handler_errors: handler calls that raised.
        published: messages a publisher on the key sent.
    """

    received: int = 0
    rejected: int = 0
    dropped: int = 0
    handler_errors: int = 0
    published: int = 0


class BusStats:
    """Thread-safe counters per key expression."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stats: dict[str, EndpointStats] = {}
        self._log_limit = LogLimit()

    def should_log(self, key: str, field: str, count: int) -> bool:
        """Whether the ``count``-th event of ``field`` on ``key`` is to be logged
        (:class:`LogLimit`: the first, then at most one a minute)."""
        return self._log_limit.due((key, field), count) is not None

    def add(self, key: str, field: str, n: int = 1) -> int:
        """Add ``n`` to counter ``field`` of ``key``; return the new value."""
        with self._lock:
            stats = self._stats.setdefault(key, EndpointStats())
            value = getattr(stats, field) + n
            setattr(stats, field, value)
            return int(value)

    def get(self, key: str) -> EndpointStats:
        """A copy of the counters of ``key`` (zeros if unknown)."""
        with self._lock:
            return EndpointStats(**asdict(self._stats.get(key, EndpointStats())))

    def snapshot(self) -> dict[str, EndpointStats]:
        """A copy of every counter."""
        with self._lock:
            return {k: EndpointStats(**asdict(v)) for k, v in self._stats.items()}


class Mailbox(Generic[T]):
    """A bounded, thread-safe FIFO that evicts its oldest item when full.

    One consumer (a :class:`Worker`) takes items with :meth:`get` and reports
    each one finished with :meth:`done`. The consumer waits on a C-level
    ``queue.SimpleQueue`` that carries one token per queued item (an eviction
    replaces an item without adding a token), which wakes it about twice as
    fast as a ``threading.Condition`` does.

    Args:
        capacity: number of items kept; 1 gives latest-only semantics.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("mailbox capacity must be >= 1")
        self._items: collections.deque[T] = collections.deque()
        self._capacity = capacity
        self._lock = threading.Lock()
        self._tokens: queue.SimpleQueue[None] = queue.SimpleQueue()
        self._closed = False
        self._in_work = 0

    def put(self, item: T) -> T | None:
        """Append ``item``; return the evicted oldest item, if any. Never blocks."""
        with self._lock:
            if self._closed:
                return item
            evicted = self._items.popleft() if len(self._items) >= self._capacity else None
            self._items.append(item)
        if evicted is None:  # an eviction took the place (and the token) of an old item
            self._tokens.put(None)
        return evicted

    def get(self, timeout: float | None = None) -> T | None:
        """Pop the oldest item, waiting up to ``timeout`` s; ``None`` if closed or timed out.

        An item returned counts as in work until :meth:`done`.
        """
        try:
            self._tokens.get(timeout=timeout)
        except queue.Empty:
            return None
        with self._lock:
            if not self._items:
                return None
            self._in_work += 1
            return self._items.popleft()

    def done(self) -> None:
        """The consumer finished the item it got last."""
        with self._lock:
            self._in_work -= 1

    def idle(self) -> bool:
        """Whether no item is queued or in work."""
        with self._lock:
            return not self._items and not self._in_work

    def close(self) -> list[T]:
        """Close the mailbox, wake the consumer and return the items left."""
        with self._lock:
            self._closed = True
            left = list(self._items)
            self._items.clear()
        self._tokens.put(None)
        return left

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


class Worker(Generic[T]):
    """A daemon thread that feeds every mailbox item to ``process``.

    ``process`` must not raise; an exception is logged and the worker goes on.
    """

    def __init__(self, name: str, mailbox: Mailbox[T], process: Callable[[T], None]) -> None:
        self._mailbox = mailbox
        self._process = process
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mailbox = self._mailbox
        while True:
            item = mailbox.get(timeout=0.5)
            if item is None:
                if mailbox.closed:
                    return
                continue
            try:
                self._process(item)
            except Exception:
                _log.exception("worker %s: unexpected error", self._thread.name)
            finally:
                mailbox.done()

    def stop(self, timeout: float = 2.0) -> list[T]:
        """Close the mailbox, join the thread (unless called from it); return unprocessed items."""
        left = self._mailbox.close()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        return left

    def wait_idle(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s until the mailbox is empty and no item is in work."""
        deadline = time.monotonic() + timeout
        while True:
            if self._mailbox.idle():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
