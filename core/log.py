"""A small message buffer the core writes into and the Blender operator replays.

Mirrors glTF-Blender-IO's approach: the bpy-free layer never prints or raises for
user-level problems it can work around; it records ``(level, message)`` pairs, and the
operator turns them into ``self.report`` calls (or the CLI prints them to stderr).
"""
from __future__ import annotations

import logging

_logger = logging.getLogger("prt_baker.core")


class Log:
    """Buffered ``(level, message)`` records; also forwarded to :mod:`logging`."""

    def __init__(self):
        self._records: list[tuple[str, str]] = []

    def _add(self, level: str, msg: str):
        self._records.append((level, msg))
        _logger.log(getattr(logging, level), msg)

    def info(self, msg: str):
        self._add("INFO", msg)

    def warning(self, msg: str):
        self._add("WARNING", msg)

    def error(self, msg: str):
        self._add("ERROR", msg)

    def messages(self) -> list[tuple[str, str]]:
        """All records so far, oldest first."""
        return list(self._records)

    def warnings(self) -> list[str]:
        return [m for lvl, m in self._records if lvl == "WARNING"]

    def __len__(self):
        return len(self._records)
