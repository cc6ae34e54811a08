"""Key-expression intersection with Zenoh's semantics, in pure Python.

``*`` matches exactly one chunk, ``**`` zero or more chunks; neither matches a
verbatim chunk (one starting with ``@``, e.g. ``@m3p2i``), which only an equal
chunk matches. Both sides may hold wildcards, as in Zenoh, where a subscriber
on ``a/*`` receives a put on ``a/**``. The MemoryBus routes with this; a test
checks it against ``zenoh.KeyExpr.intersects``.
"""

from __future__ import annotations

from functools import cache, lru_cache

from ...schemas.keys import validate_key_expr

__all__ = ["intersects"]


def _verbatim(chunk: str) -> bool:
    return chunk.startswith("@")


def _chunks_match(a: str, b: str) -> bool:
    if a == "*":
        return not _verbatim(b)
    if b == "*":
        return not _verbatim(a)
    return a == b


@lru_cache(maxsize=4096)
def intersects(a: str, b: str) -> bool:
    """Whether key expressions ``a`` and ``b`` share at least one key.

    Raises ``ValueError`` for an invalid key expression.
    """
    ca = tuple(validate_key_expr(a).split("/"))
    cb = tuple(validate_key_expr(b).split("/"))

    @cache
    def walk(i: int, j: int) -> bool:
        if i == len(ca) or j == len(cb):
            rest = ca[i:] if j == len(cb) else cb[j:]
            return all(c == "**" for c in rest)
        x, y = ca[i], cb[j]
        if x == "**":
            return walk(i + 1, j) or (not _verbatim(y) and walk(i, j + 1))
        if y == "**":
            return walk(i, j + 1) or (not _verbatim(x) and walk(i + 1, j))
        return _chunks_match(x, y) and walk(i + 1, j + 1)

    return walk(0, 0)
