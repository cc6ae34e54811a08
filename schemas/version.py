"""Version of the wire contract.

Every message carries ``schema_version``; a decoder rejects any other value.
Bump it on every incompatible change of a message (a renamed, removed or
re-typed field, a changed array layout) and re-export the JSON Schemas.
"""

from typing import Final

__all__ = ["SCHEMA_VERSION"]

SCHEMA_VERSION: Final[int] = 2
