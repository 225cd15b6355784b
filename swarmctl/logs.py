"""Logging for long-running commands: text for people, or one JSON object per line."""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable


class JsonFormatter(logging.Formatter):
    """``{"t": ..., "level": ..., "logger": ..., "msg": ..., "node": ..., "event": ...}``"""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, object] = {
            "t": round(record.created, 3),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key in ("node", "event"):
            if hasattr(record, key):
                out[key] = getattr(record, key)
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            out.update({k: v for k, v in fields.items() if k not in out})
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def setup_logging(as_json: bool = False, level: int = logging.INFO) -> None:
    handler = logging.StreamHandler(sys.stderr)
    if as_json:
        handler.setFormatter(JsonFormatter())
    else:
        formatter = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
        formatter.converter = time.gmtime
        handler.setFormatter(formatter)
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


class NodeLog:
    """One node's structured log lines (its id, the event, its fields: what ``--log-json``
    prints); with ``once_per``, at most one line of that kind every ``every_s``."""

    def __init__(
        self, logger: logging.Logger, node_id: int, mono: Callable[[], float], every_s: float
    ) -> None:
        self._logger, self._node, self._mono, self._every_s = logger, node_id, mono, every_s
        self._last: dict[str, float] = {}

    def event(
        self, what: str, once_per: str | None = None, level: int = logging.INFO, **fields: object
    ) -> None:
        if once_per is not None:
            now = self._mono()
            if now - self._last.get(once_per, -math.inf) < self._every_s:
                return
            self._last[once_per] = now
        self._logger.log(
            level,
            "node %d: %s%s", self._node, what,
            "".join(f" {k}={v}" for k, v in fields.items()),
            extra={"node": self._node, "event": what, "fields": fields},
        )  # fmt: skip
