"""Errors the command line reports as one line and exit code 2."""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input from the user: ``field`` names the option or config field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
