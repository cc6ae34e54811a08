"""A small JSON5 reader (the format of Zenoh configs) built on :mod:`json`.

Supports what config files use: ``//`` and ``/* */`` comments, unquoted keys,
single-quoted strings, trailing commas, hexadecimal numbers, leading ``+`` and
leading or trailing decimal points. Raises ``ValueError`` with the position of
the first problem.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Final

__all__ = ["load_json5", "loads_json5"]

_IDENT: Final[re.Pattern[str]] = re.compile(r"[A-Za-z_$][A-Za-z0-9_$]*")
_NUMBER: Final[re.Pattern[str]] = re.compile(
    r"[+-]?(?:0[xX][0-9a-fA-F]+|(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
)
_ESCAPES: Final[dict[str, str]] = {
    "n": "\n",
    "t": "\t",
    "r": "\r",
    "b": "\b",
    "f": "\f",
    "v": "\v",
    "0": "\0",
    "\\": "\\",
    "/": "/",
    "'": "'",
    '"': '"',
    "\n": "",
}
_LITERALS: Final[frozenset[str]] = frozenset({"true", "false", "null", "Infinity", "NaN"})


def _read_string(text: str, i: int) -> tuple[str, int]:
    quote = text[i]
    out: list[str] = []
    i += 1
    while i < len(text):
        c = text[i]
        if c == quote:
            return "".join(out), i + 1
        if c == "\\":
            nxt = text[i + 1 : i + 2]
            if nxt == "u":
                out.append(chr(int(text[i + 2 : i + 6], 16)))
                i += 6
                continue
            if nxt not in _ESCAPES:
                raise ValueError(f"JSON5: bad escape \\{nxt} at offset {i}")
            out.append(_ESCAPES[nxt])
            i += 2
            continue
        if c == "\n":
            raise ValueError(f"JSON5: unterminated string at offset {i}")
        out.append(c)
        i += 1
    raise ValueError("JSON5: unterminated string at end of input")


def _to_json(text: str) -> str:
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c.isspace():
            i += 1
        elif text.startswith("//", i):
            end = text.find("\n", i)
            i = n if end < 0 else end + 1
        elif text.startswith("/*", i):
            end = text.find("*/", i + 2)
            if end < 0:
                raise ValueError(f"JSON5: unterminated comment at offset {i}")
            i = end + 2
        elif c in "\"'":
            value, i = _read_string(text, i)
            out.append(json.dumps(value))
        elif c in "]}":
            if out and out[-1] == ",":
                out.pop()
            out.append(c)
            i += 1
        elif c in "{[:,":
            out.append(c)
            i += 1
        elif (m := _NUMBER.match(text, i)) and (c.isdigit() or c in "+-."):
            token = m.group(0).lstrip("+")
            body = token.lstrip("-")
            if body[:2].lower() == "0x":
                token = str(int(token, 16))
            else:
                token = re.sub(r"^(-?)\.", r"\g<1>0.", token)
                token = re.sub(r"\.(?=$|[eE])", ".0", token)
            out.append(token)
            i = m.end()
        elif m := _IDENT.match(text, i):
            word = m.group(0)
            out.append(word if word in _LITERALS else json.dumps(word))
            i = m.end()
        else:
            raise ValueError(f"JSON5: unexpected character {c!r} at offset {i}")
    return "".join(out)


def loads_json5(text: str) -> Any:
    """Parse JSON5 text into Python values."""
    converted = _to_json(text)
    try:
        return json.loads(converted)
    except json.JSONDecodeError as exc:
        raise ValueError(f"JSON5: {exc.msg}") from exc


def load_json5(path: str | Path) -> Any:
    """Read and parse a JSON5 (or JSON) file."""
    return loads_json5(Path(path).read_text(encoding="utf-8"))
