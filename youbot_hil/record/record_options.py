"""What ``youbot-hil record`` is asked to do, and what a recording says about how it was made.

The options and the file's metadata (versions, the options, the daemon config it ran with) live
apart from the process so that the recorder's loop can take its options without importing the
process that starts it.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass, field
from importlib import metadata as pkg_metadata
from pathlib import Path

from youbot_hil import __version__
from youbot_hil.system.config import DaemonConfig


@dataclass(frozen=True)
class RecordOptions:
    """Everything ``youbot-hil record`` needs."""

    robot: str
    connect: list[str]
    can: str | None
    output: Path
    user: str | None = None
    password_file: Path | None = None
    split_bytes: int = 0
    split_s: float = 0.0
    chunk_s: float = 1.0
    overwrite: bool = False
    config: DaemonConfig = field(default_factory=DaemonConfig)
    config_path: Path | None = None


def versions() -> dict[str, str]:
    """Versions of what wrote the recording."""
    out = {"youbot-hil": __version__, "python": platform.python_version()}
    for dist in ("mcap", "eclipse-zenoh", "python-can", "pydantic"):
        try:
            out[dist] = pkg_metadata.version(dist)
        except pkg_metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


def recording_metadata(opts: RecordOptions) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a recording made with opts."""
    meta = {
        "versions": versions(),
        "recording": {
            "robot": opts.robot,
            "zenoh_connect": json.dumps(opts.connect),
            "can": opts.can or "",
            "chunk_s": str(opts.chunk_s),
            "split_bytes": str(opts.split_bytes),
            "split_s": str(opts.split_s),
        },
    }
    if opts.config_path is not None:
        meta["config"] = {
            "path": str(opts.config_path),
            "toml": opts.config_path.read_text(encoding="utf-8"),
            "json": opts.config.model_dump_json(),
        }
    return meta
