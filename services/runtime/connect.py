"""Open the bus a :class:`~.config.BusSettings` asks for."""

from __future__ import annotations

from .bus import Bus
from .config import BusSettings
from .memory import MemoryBus, MemoryNetwork

__all__ = ["open_bus"]


def open_bus(
    settings: BusSettings, *, network: MemoryNetwork | None = None, name: str | None = None
) -> Bus:
    """Open a :class:`~.zenoh_bus.ZenohBus` or :class:`~.memory.MemoryBus` from settings.

    Args:
        settings: bus settings (``settings.transport`` picks the transport).
        network: the in-memory network to join when ``transport == "memory"``
            (a private one if omitted).
        name: label for logs and threads (default: ``<transport>:<service_id>``).
    """
    label = name or f"{settings.transport}:{settings.service_id}"
    if settings.transport == "memory":
        return MemoryBus(network, name=label)
    from .zenoh_bus import ZenohBus

    return ZenohBus.from_settings(settings, name=label)
