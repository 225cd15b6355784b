"""The map server's options (config section ``web``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import msgspec
from msgspec import Meta


class WebSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    rate_hz: Annotated[float, Meta(ge=5, le=30)] = 10.0  # frames pushed to each page per second
    trail_s: Annotated[float, Meta(ge=0, le=600)] = 30.0  # length of each drone's trail
    # commands from the page need this token (a file holding it; relative to the config
    # file); None: a fresh token is made and printed at start when the server listens
    # beyond loopback (on loopback, none is asked for)
    token_file: str | None = None
    # slippy-map tiles under the swarm, e.g. https://tile.openstreetmap.org/{z}/{x}/{y}.png
    # (None: no tiles, a metric grid; the page then needs no network at all)
    tile_url: str | None = None
    tile_attribution: str = ""

    def __post_init__(self) -> None:
        if self.tile_url is not None:
            missing = [k for k in ("{z}", "{x}", "{y}") if k not in self.tile_url]
            if missing or not self.tile_url.startswith(("http://", "https://")):
                raise ValueError(
                    f"tile_url {self.tile_url!r}: expected an http(s) URL with {{z}}, {{x}}, {{y}}"
                )
            if "{s}" in self.tile_url:  # one host: the page's content policy names it
                raise ValueError(f"tile_url {self.tile_url!r}: name one host instead of {{s}}")

    def resolved(self, config_dir: Path) -> WebSettings:
        if self.token_file is None:
            return self
        path = Path(self.token_file).expanduser()
        path = path if path.is_absolute() else config_dir / path
        return msgspec.structs.replace(self, token_file=str(path))
