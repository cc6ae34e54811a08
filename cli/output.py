"""Writing a command's JSON document (``--json PATH``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_json(path: Path | None, doc: Any) -> str:
    """The document as indented JSON text; also written to ``path`` (parents made) if given."""
    text = json.dumps(doc, indent=2)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return text
