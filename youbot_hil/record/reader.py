"""Reading recordings front to back, finished or not: the one reader behind every recording tool.

mcap's stream reader yields the records of each closed chunk as it goes, so a file whose writer
was killed (no summary, a torn last chunk) reads up to its last complete chunk; where it stops
is reported, not raised. Messages come in file order, which for the recorder's files is
log_time order.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Footer, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

#: told (bytes read, file size) as a reader goes through a file, for a progress bar
Progress = Callable[[int, int], None]
PROGRESS_EVERY = 2000  #: records between two progress calls


class RecordingFormatError(Exception):
    """The file is not an MCAP file at all."""


@dataclass(frozen=True)
class Recorded:
    """One message with its channel's topic and schema name."""

    topic: str
    schema: str
    channel_id: int
    log_time: int
    publish_time: int
    data: bytes

    def json(self) -> Any:
        """The message decoded (every channel of a recording is JSON)."""
        return json.loads(self.data)


class Recording:
    """One MCAP file. Iterate :meth:`messages` (or :meth:`records`) once per pass."""

    def __init__(self, path: Path, progress: Progress | None = None) -> None:
        self.path = Path(path)
        self.progress = progress
        self.truncated: str | None = None  #: why reading stopped before the end, if it did
        self.complete = False  #: the footer was read
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def records(self) -> Generator[McapRecord, None, None]:
        """Every record in file order, chunks opened; stops quietly at a torn end."""
        self.truncated = None
        self.complete = False
        with open(self.path, "rb") as f:
            reader = StreamReader(f, validate_crcs=True)
            it = iter(reader.records)
            try:
                first = next(it)
            except InvalidMagic as err:
                raise RecordingFormatError(f"{self.path}: not an MCAP file") from err
            except (McapError, struct.error) as err:
                raise RecordingFormatError(f"{self.path}: too short to be an MCAP file") from err
            yield first
            size = os.fstat(f.fileno()).st_size
            try:
                for n, record in enumerate(it):
                    if isinstance(record, Footer):
                        self.complete = True
                    if self.progress is not None and n % PROGRESS_EVERY == 0:
                        self.progress(f.tell(), size)
                    yield record
            except (McapError, struct.error, ValueError, RuntimeError) as err:
                # a killed writer: a torn chunk, no summary; everything before it was yielded
                self.truncated = f"ends after {f.tell()} bytes without a summary ({type(err).__name__}: {err})"
            if self.progress is not None:
                self.progress(size, size)

    def check(self) -> None:
        """Raise now (OSError, RecordingFormatError) if the file cannot be read as MCAP at all, before a
        tool connects anywhere; reads the magic and the header only."""
        records = self.records()
        try:
            next(records, None)
        finally:
            records.close()

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Recorded]:
        """Messages (optionally of some topics only), in file order; fills metadata, schemas, channels."""
        wanted = set(topics) if topics is not None else None
        for record in self.records():
            if isinstance(record, Message):
                ch = self.channels[record.channel_id]
                if wanted is None or ch.topic in wanted:
                    sch = self.schemas.get(ch.schema_id)
                    yield Recorded(
                        ch.topic, sch.name if sch else "", ch.id, record.log_time, record.publish_time, record.data
                    )
            elif isinstance(record, Channel):
                self.channels[record.id] = record
            elif isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
