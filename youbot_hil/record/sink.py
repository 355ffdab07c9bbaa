"""The recorder's MCAP output: chunked files that a crash cannot ruin, split by size and duration.

Chunks are LZ4-compressed and closed at least every ``chunk_s`` seconds (the recorder calls
:meth:`McapSink.flush`), so a killed recorder loses at most the open chunk and
``youbot-hil mcap recover`` rebuilds the index. Every file is self-contained: channels and
schemas are registered in each file on first use, and each starts with the same metadata.
Any OSError (disk full, read-only file system, missing permission) becomes a RecordingError
that names the file and the reason, so the recorder can stop cleanly and say why.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Final, Protocol

from mcap.writer import CompressionType, Writer

from youbot_hil import __version__
from youbot_hil.record.mcap_writer import McapWriter
from youbot_hil.record.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING

CHUNK_BYTES: Final = 1 << 20  #: a chunk also closes when it holds this much (uncompressed; mcap's default)


class RecordingError(Exception):
    """The recording cannot go on; str() names the file and the reason."""

    def __init__(self, path: Path, err: OSError) -> None:
        self.path = path
        self.errno = err.errno
        full = err.errno in (errno.ENOSPC, errno.EDQUOT)
        reason = "disk full" if full else (err.strerror or str(err))
        super().__init__(f"{path}: {reason}" + (f" ({err.strerror})" if full and err.strerror else ""))


@dataclass(frozen=True)
class ChannelDef:
    """How a topic is declared in every file that carries it."""

    schema_name: str
    schema: bytes
    metadata: dict[str, str] = field(default_factory=dict)


class ChannelSink(Protocol):
    """Where the recorder's messages go: an MCAP file (McapSink) or a live view (the Foxglove bridge)."""

    def define(self, topic: str, channel: ChannelDef) -> None:
        """Declare a topic before its first message."""

    def defined(self, topic: str) -> bool:
        """Whether define() was called for topic."""

    def write(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        """One message: JSON of its topic's schema, received at log_ns, stamped publish_ns."""


def output_base(out: Path, robot: str) -> Path:
    """The first file of a recording: out itself if it names an .mcap file, else a file in folder out."""
    if out.suffix == ".mcap":
        return out
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return out / f"{robot}-{stamp}.mcap"


def part_path(base: Path, index: int) -> Path:
    """File number index of a split recording: base itself, then base_001.mcap, base_002.mcap..."""
    return base if index == 0 else base.with_name(f"{base.stem}_{index:03d}{base.suffix}")


class McapSink:
    """Writes messages by topic into the current file; rotates to the next when a limit is reached."""

    def __init__(
        self,
        base: Path,
        metadata: dict[str, dict[str, str]],
        *,
        split_bytes: int = 0,
        split_s: float = 0.0,
        overwrite: bool = False,
        chunk_bytes: int = CHUNK_BYTES,
    ) -> None:
        self.base = base
        self._metadata = metadata
        self._split_bytes = split_bytes
        self._split_s = split_s
        self._overwrite = overwrite
        self._chunk_bytes = chunk_bytes
        self._defs: dict[str, ChannelDef] = {}
        self._ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._file: io.BufferedWriter | None = None
        self._writer: Writer | None = None
        self._opened_at = 0.0
        self.index = -1
        self.files: list[Path] = []
        self.messages = 0  #: messages handed to the current file
        self.flushed = 0  #: of those, in chunks already written to the file
        self._earlier = 0  #: messages in the files before the current one
        if not overwrite:  # a later part must not find its name taken either
            for taken in (base, *sorted(base.parent.glob(f"{base.stem}_[0-9][0-9][0-9]{base.suffix}"))):
                if taken.exists():
                    raise RecordingError(taken, FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST)))
        self._open(0)

    @property
    def total(self) -> int:
        """Messages over all files."""
        return self._earlier + self.messages

    @property
    def path(self) -> Path:
        """The file being written."""
        return self.files[-1]

    def define(self, topic: str, channel: ChannelDef) -> None:
        """Declare a topic (it is registered in each file when its first message comes)."""
        self._defs[topic] = channel

    def defined(self, topic: str) -> bool:
        """Whether define() was called for topic."""
        return topic in self._defs

    def write(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        """Add one message; RecordingError if the file cannot take it."""
        assert self._writer is not None
        try:
            cid = self._ids.get(topic)
            if cid is None:
                cid = self._register(topic)
            self._writer.add_message(cid, log_ns, data, publish_ns)
        except OSError as err:
            raise RecordingError(self.path, err) from err
        self.messages += 1

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS; then split if a limit is reached."""
        assert self._writer is not None and self._file is not None
        try:
            self._writer.flush()
            size = self._file.tell()
        except OSError as err:
            raise RecordingError(self.path, err) from err
        self.flushed = self.messages
        too_big = self._split_bytes > 0 and size >= self._split_bytes
        too_old = self._split_s > 0 and time.monotonic() - self._opened_at >= self._split_s
        if (too_big or too_old) and self.messages > 0:
            self._finish({"closed_by": "split"})
            self._open(self.index + 1)

    def close(self, stats: dict[str, str]) -> None:
        """Finish the current file: last chunk, the stats as metadata, summary and index."""
        self._finish({"closed_by": "stop", **stats})

    def abandon(self) -> None:
        """Let go of the file after a write error, without a summary (recover it later)."""
        f, self._file, self._writer = self._file, None, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    # ----------------------------------------------------------------- files

    def _open(self, index: int) -> None:
        path = part_path(self.base, index)
        try:
            if not path.parent.is_dir():
                if path.parent.exists():
                    raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path.parent))
                path.parent.mkdir(parents=True)
            f = open(path, "wb" if self._overwrite else "xb")  # noqa: SIM115 - kept open across calls
        except OSError as err:
            raise RecordingError(path, err) from err
        self.index = index
        self.files.append(path)
        self._file = f
        self._ids.clear()
        self._schema_ids.clear()
        self._earlier += self.messages
        self.messages = self.flushed = 0
        self._opened_at = time.monotonic()
        writer = McapWriter(f, chunk_size=self._chunk_bytes, compression=CompressionType.LZ4)
        try:
            writer.start(profile="", library=f"youbot-hil {__version__}")
            for name, data in self._metadata.items():
                writer.add_metadata(name, data)
            writer.add_metadata("part", {"index": str(index), "first": str(self.base), "opened": _utc_now()})
            f.flush()
        except OSError as err:
            raise RecordingError(path, err) from err
        self._writer = writer

    def _register(self, topic: str) -> int:
        d = self._defs[topic]
        assert self._writer is not None
        sid = self._schema_ids.get(d.schema_name)
        if sid is None:
            sid = self._schema_ids[d.schema_name] = self._writer.register_schema(
                d.schema_name, SCHEMA_ENCODING, d.schema
            )
        cid = self._ids[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, sid, d.metadata)
        return cid

    def _finish(self, stats: dict[str, str]) -> None:
        writer, f = self._writer, self._file
        if writer is None or f is None:
            return
        try:
            writer.add_metadata("recorder_stats", {"messages": str(self.messages), "closed": _utc_now(), **stats})
            writer.finish()
            f.flush()
            os.fsync(f.fileno())
        except OSError as err:
            raise RecordingError(self.path, err) from err
        finally:
            self.abandon()
        self.flushed = self.messages


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")
