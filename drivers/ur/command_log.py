"""The UR driver's record of every command it sends and every event (connect, fault, close).

Each entry is kept in :attr:`CommandLog.entries` (``URArm.log``), written to
the ``motioncal.drivers.ur`` logger and, when a path is given, appended to a
JSON-lines file; how a command ended is added to its entry and logged as a
line of its own.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

logger = logging.getLogger("motioncal.drivers.ur")


class CommandLog:
    """The commands sent to the controller at ``host``, as they are sent."""

    def __init__(self, host: str, path: str | Path | None = None) -> None:
        self.host = host
        self.path = Path(path) if path else None
        self.entries: list[dict[str, Any]] = []

    def record(self, command: str, **details: Any) -> dict[str, Any]:
        """Log a command (or event) as it is sent; :meth:`outcome` adds how it ended."""
        entry = {"time": time.time(), "host": self.host, "command": command, **details}
        self.entries.append(entry)
        logger.info("%s %s %s", self.host, command, json.dumps(details, default=str))
        self._write(entry)
        return entry

    def outcome(self, entry: dict[str, Any], outcome: Any) -> None:
        entry["outcome"] = outcome
        logger.info("%s %s -> %s", self.host, entry["command"], outcome)
        self._write({"time": time.time(), "command": entry["command"], "outcome": outcome})

    def _write(self, line: dict[str, Any]) -> None:
        if self.path is not None:
            with self.path.open("a") as f:
                f.write(json.dumps(line, default=str) + "\n")
