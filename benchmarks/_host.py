"""The machine line every benchmark report starts with (imported by the scripts here)."""

from __future__ import annotations

import contextlib
import os
import platform
from importlib import metadata
from pathlib import Path


def machine(packages: tuple[str, ...]) -> str:
    """CPU model, cores, Python and the versions of ``packages`` (distribution names)."""
    model = "unknown CPU"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    versions = "".join(f", {p} {metadata.version(p)}" for p in packages)
    return f"{model}, {os.cpu_count()} cores; Python {platform.python_version()}{versions}"
