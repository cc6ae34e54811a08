"""An in-process Zenoh router (the PyPI wheel ships no ``zenohd``).

A Python session opened in ``router`` mode routes for client sessions that
connect to its listen endpoints::

    python -m m3p2i_aip.services.runtime.router --listen tcp/0.0.0.0:7447

All :class:`~.config.BusSettings` sources apply (``M3P2I_LISTEN``, ``--config``,
TLS and auth fields, ``auth_dictionary`` for user/password checks).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Self

import zenoh

from .config import (
    BusSettings,
    ConfigError,
    add_bus_arguments,
    add_insecure_argument,
    exposure_refusal,
    load_settings,
    settings_from_args,
)
from .config import to_zenoh_config as _to_zenoh_config
from .service import configure_logging

__all__ = ["Router", "main"]

_log = logging.getLogger("m3p2i.router")


class Router:
    """A Zenoh router session running in this process.

    Args:
        settings: listen endpoints (required), TLS/auth and base config; the
            mode is forced to ``router``.
    """

    def __init__(self, settings: BusSettings) -> None:
        if not settings.listen:
            raise ValueError("a router needs at least one listen endpoint")
        self.settings = settings
        self.session: zenoh.Session | None = None

    @classmethod
    def on(cls, *listen: str) -> Router:
        """A router listening on ``listen`` endpoints (other settings from env/defaults)."""
        return cls(load_settings(overrides={"listen": list(listen), "mode": "router"}))

    @property
    def listen(self) -> list[str]:
        """The listen endpoints."""
        return list(self.settings.listen)

    def start(self) -> Self:
        """Open the router session."""
        if self.session is None:
            self.session = zenoh.open(_to_zenoh_config(self.settings, mode="router"))
            _log.info("router %s listening on %s", self.session.zid(), ", ".join(self.listen))
        return self

    def close(self) -> None:
        """Close the router session."""
        if self.session is not None:
            self.session.close()
            self.session = None
            _log.info("router closed")

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Run a router until SIGINT/SIGTERM."""
    parser = add_bus_arguments(argparse.ArgumentParser(description="m3p2i Zenoh router"))
    parser.add_argument("--log-level", default="INFO")
    add_insecure_argument(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        settings = settings_from_args(args)
        router = Router(settings)
    except ConfigError as exc:
        print(f"m3p2i serve router: error: config: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # no listen endpoint
        print(f"m3p2i serve router: error: listen: {exc}", file=sys.stderr)
        return 2
    if (refusal := exposure_refusal(settings, args.insecure, _log)) is not None:
        print(f"m3p2i serve router: error: listen: {refusal}", file=sys.stderr)
        return 2
    try:
        router.start()
    except zenoh.ZError as exc:  # e.g. a malformed access_control block: Zenoh names it
        print(f"m3p2i serve router: error: the router did not start: {exc}", file=sys.stderr)
        return 2
    with router:
        while not stop.wait(0.5):
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
