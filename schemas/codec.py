"""msgpack codec of the messages.

``encode(msg) -> bytes`` packs the model's fields as a msgpack map; numpy arrays
become ``{"dtype", "shape", "data": <bin>}`` maps (typed binary, never lists of
floats). ``decode(payload, Model)`` unpacks with size limits and validates in
pydantic strict mode with the wire context, so anything that does not match the
model -- random bytes, wrong types, another schema version, NaN, oversize
arrays or payloads -- raises one exception type, :class:`DecodeError`.
"""

from __future__ import annotations

from typing import Any, Final, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from .ndarray import array_to_wire
from .version import SCHEMA_VERSION

__all__ = ["DEFAULT_MAX_PAYLOAD", "DecodeError", "decode", "encode"]

#: Largest payload :func:`decode` accepts, bytes.
DEFAULT_MAX_PAYLOAD: Final[int] = 64 * 1024 * 1024
_MAX_CONTAINER_LEN: Final[int] = 1 << 16
_MAX_ERRORS_SHOWN: Final[int] = 3

M = TypeVar("M", bound=BaseModel)


class DecodeError(ValueError):
    """A payload could not be decoded into the requested message type."""


def _fields(model: BaseModel) -> dict[str, Any]:
    """The field values of ``model`` as ``model_dump(mode="python")`` orders them.

    Without extra or computed fields (none of the messages has them) that is
    the instance's ``__dict__``: msgpack then walks the values itself, and
    :func:`_default` is asked only for arrays, numpy scalars and nested models.
    """
    if model.__pydantic_extra__ or type(model).__pydantic_computed_fields__:
        return model.model_dump(mode="python")
    return model.__dict__


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return array_to_wire(obj)
    if isinstance(obj, BaseModel):
        return _fields(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def encode(msg: BaseModel) -> bytes:
    """Encode a message to msgpack bytes (arrays as typed binary maps).

    The bytes are those of ``msgpack.packb(msg.model_dump(mode="python"))``
    with arrays as maps, without the serializer's pass over the model.
    """
    return msgpack.packb(_fields(msg), default=_default, use_bin_type=True)


def decode(
    payload: bytes | bytearray | memoryview,
    model: type[M],
    *,
    max_payload: int = DEFAULT_MAX_PAYLOAD,
) -> M:
    """Decode and validate ``payload`` as ``model``.

    Args:
        payload: msgpack bytes produced by :func:`encode` (or a compatible sender).
        model: the expected message class.
        max_payload: largest accepted payload, bytes.

    Raises:
        DecodeError: for anything that is not a valid ``model`` message.
    """
    name = model.__name__
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError(f"{name}: payload must be bytes, got {type(payload).__name__}")
    size = len(payload)
    if size > max_payload:
        raise DecodeError(f"{name}: payload of {size} bytes exceeds the limit of {max_payload}")
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_bin_len=max_payload,
            max_str_len=max_payload,
            max_array_len=_MAX_CONTAINER_LEN,
            max_map_len=_MAX_CONTAINER_LEN,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises many types on garbage input
        raise DecodeError(
            f"{name}: payload is not valid msgpack ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(obj, dict):
        raise DecodeError(f"{name}: payload must be a msgpack map, got {type(obj).__name__}")
    version = obj.get("schema_version")
    if version != SCHEMA_VERSION:
        raise DecodeError(
            f"{name}: schema_version {version!r} is not supported, expected {SCHEMA_VERSION}"
        )
    try:
        return model.model_validate(obj, strict=True, context={"wire": True})
    except ValidationError as exc:
        shown = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '<root>'}: {err['msg']}"
            for err in exc.errors()[:_MAX_ERRORS_SHOWN]
        )
        more = exc.error_count() - _MAX_ERRORS_SHOWN
        suffix = f" (+{more} more)" if more > 0 else ""
        raise DecodeError(f"{name}: invalid payload: {shown}{suffix}") from exc
