"""Recording a robot's messages to MCAP and replaying them (``m3p2i record`` / ``replay``,
``m3p2i up --record``), as ``ros2 bag`` and dora's ``record`` / ``replay`` do.

:class:`Recorder` subscribes to key expressions (by default every key of one
robot, ``m3p2i/<robot>/**``) and writes each message, the bytes as they
travelled, to an MCAP file (the ``mcap`` library):

- one channel per key (``m3p2i/robot0/state``, ``m3p2i/robot0/health/bridge/0``,
  ...), ``message_encoding`` ``msgpack``, with metadata ``m3p2i.type`` (the
  message class) and ``m3p2i.schema_version``;
- one schema per message type, encoding ``jsonschema``, the message's JSON
  Schema (``schemas/json/<Type>.schema.json``; arrays are the typed binary
  maps described there);
- log time and publish time from the message's own ``wall_time`` stamp (ns),
  sequence from its ``seq``;
- a metadata record ``m3p2i`` (robot, key expressions, schema version).

Only messages that decode as their key's type (:mod:`~m3p2i_aip.schemas.topics`)
are written; others are counted (``skipped``). Any MCAP reader opens the file
(``mcap info``, Foxglove, ``mcap.reader.make_reader``).

:func:`replay` publishes a recording's messages again, the same bytes on the
same keys, in log-time order, spaced as recorded divided by ``speed`` (``inf``:
as fast as they go), so that a viewer, ``m3p2i echo`` or a lock-step
controller consume them as they would the live stack.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from ..schemas.codec import DecodeError, decode
from ..schemas.export import json_schema_texts
from ..schemas.keys import validate_key_expr
from ..schemas.messages import Message
from ..schemas.topics import message_type
from ..schemas.version import SCHEMA_VERSION
from .runtime.bus import Bus, Subscription
from .runtime.keyexpr import intersects

__all__ = [
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "Recorded",
    "Recorder",
    "ReplayStats",
    "read_recording",
    "replay",
]

log = logging.getLogger("m3p2i.recording")

#: The channels' message encoding (the MCAP registry's name for msgpack).
MESSAGE_ENCODING = "msgpack"
#: The schemas' encoding: the messages' JSON Schema.
SCHEMA_ENCODING = "jsonschema"
_LIBRARY = "m3p2i-aip recorder (mcap-python)"
#: Most seconds :meth:`Recorder.close` writes what is still queued (100,000 messages
#: at most; about 0.2 ms each).
DRAIN_S = 60.0


@dataclass
class _Stats:
    written: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)


class Recorder:
    """Writes every message on ``keys`` (key expressions) to the MCAP file ``path``.

    Start it with :meth:`start` (or ``with``), stop it with :meth:`close`, which
    takes what is still queued and writes the file's summary. ``metadata`` goes
    into the file's ``m3p2i`` metadata record.
    """

    def __init__(
        self,
        bus: Bus,
        path: str | Path,
        keys: Sequence[str],
        *,
        metadata: Mapping[str, str] | None = None,
        queue_size: int = 100_000,
    ) -> None:
        if not keys:
            raise ValueError("a recorder needs at least one key expression")
        self.bus = bus
        self.path = Path(path)
        self.keys = [validate_key_expr(k) for k in keys]
        self.metadata = dict(metadata or {})
        self.queue_size = queue_size
        self._lock = threading.Lock()
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[type[Message], int] = {}
        self._channels: dict[str, int] = {}
        self._subs: list[Subscription] = []
        self._texts = json_schema_texts()
        self.stats = _Stats()

    @property
    def written(self) -> int:
        """Messages written so far."""
        return sum(self.stats.written.values())

    def start(self) -> Recorder:
        """Open the file and subscribe."""
        if self._writer is not None:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = self.path.open("wb")
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=_LIBRARY)
        self._writer.add_metadata(
            "m3p2i",
            {"keys": ",".join(self.keys), "schema_version": str(SCHEMA_VERSION), **self.metadata},
        )
        for key in self.keys:
            self._subs.append(
                self.bus.subscribe_raw(key, self._on_sample, queue_size=self.queue_size)
            )
        log.info("recording %s to %s", ", ".join(self.keys), self.path)
        return self

    def _channel(self, key: str, model: type[Message]) -> int:
        assert self._writer is not None
        channel = self._channels.get(key)
        if channel is not None:
            return channel
        schema = self._schemas.get(model)
        if schema is None:
            text = self._texts[f"{model.__name__}.schema.json"]
            schema = self._writer.register_schema(
                name=f"m3p2i.{model.__name__}", encoding=SCHEMA_ENCODING, data=text.encode()
            )
            self._schemas[model] = schema
        channel = self._writer.register_channel(
            topic=key,
            message_encoding=MESSAGE_ENCODING,
            schema_id=schema,
            metadata={"m3p2i.type": model.__name__, "m3p2i.schema_version": str(SCHEMA_VERSION)},
        )
        self._channels[key] = channel
        return channel

    def _on_sample(self, key: str, payload: bytes) -> None:
        model = message_type(key)
        if model is None:
            self.stats.skipped[key] += 1
            return
        try:
            msg = decode(payload, model, max_payload=self.bus.max_payload)
        except DecodeError:
            self.stats.skipped[key] += 1
            return
        stamp = int(round(msg.wall_time * 1e9))
        with self._lock:
            if self._writer is None:
                return
            channel = self._channel(key, model)
            self._writer.add_message(
                channel, log_time=stamp, data=payload, publish_time=stamp,
                sequence=msg.seq % (1 << 32),
            )  # fmt: skip
            self.stats.written[key] += 1

    def close(self) -> None:
        """Unsubscribe, write every message that came before (a recorder that fell behind
        on a busy host catches up: nothing new comes once unsubscribed) and finish the
        file."""
        for sub in self._subs:
            sub.close(drain_s=DRAIN_S)
        self._subs.clear()
        with self._lock:
            if self._writer is not None:
                self._writer.finish()
                self._writer = None
            if self._stream is not None:
                self._stream.close()
                self._stream = None
        log.info("recorded %d messages to %s", self.written, self.path)

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Recorded:
    """One recorded message: its key, log time (ns), sequence and the bytes."""

    key: str
    log_time: int
    sequence: int
    data: bytes


def read_recording(path: str | Path, keys: Sequence[str] = ()) -> Iterator[Recorded]:
    """The messages of an MCAP recording in log-time order, those on ``keys`` (key
    expressions) only if given."""
    with Path(path).open("rb") as stream:
        reader = make_reader(stream)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if keys and not any(intersects(k, channel.topic) for k in keys):
                continue
            yield Recorded(channel.topic, message.log_time, message.sequence, message.data)


@dataclass
class ReplayStats:
    """What :func:`replay` sent: messages per key, and the wall time it took."""

    sent: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def replay(
    bus: Bus,
    path: str | Path,
    *,
    speed: float = 1.0,
    keys: Sequence[str] = (),
    stop: threading.Event | None = None,
    on_message: Callable[[Recorded], None] | None = None,
) -> ReplayStats:
    """Publish the recording at ``path`` on ``bus`` (the bytes on their keys), spaced as
    recorded over ``speed`` (> 0; ``inf``: no waiting); ends early when ``stop`` is set.
    ``on_message`` sees each message as it is sent."""
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    stop = stop or threading.Event()
    stats = ReplayStats()
    start_wall = time.monotonic()
    first: int | None = None
    for rec in read_recording(path, keys):
        if first is None:
            first = rec.log_time
        if not math.isinf(speed):
            due = start_wall + (rec.log_time - first) * 1e-9 / speed
            delay = due - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
        if stop.is_set():
            break
        bus.put_bytes(rec.key, rec.data, block=True)
        stats.sent[rec.key] += 1
        if on_message is not None:
            on_message(rec)
    stats.seconds = time.monotonic() - start_wall
    return stats
