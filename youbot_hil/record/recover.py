"""``youbot-hil mcap recover``: a complete, indexed MCAP file from one whose writer never finished.

A recorder killed by SIGKILL or a power cut leaves a file with no summary and a torn last
chunk. Every record before the tear is read back in order (youbot_hil.record.reader) and
written to a new file, which gets chunk and message indexes, statistics and a summary, plus a
``recovered`` metadata record saying where the original stopped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from youbot_hil.record.mcap_writer import McapWriter
from youbot_hil.record.reader import Progress, Recording


@dataclass(frozen=True)
class RecoverReport:
    """What was carried over."""

    source: str
    output: str
    messages: int
    channels: int
    complete: bool  #: the source was already a finished file
    truncated: str | None  #: where and why the source stopped, if it did


def recover(source: Path, output: Path, progress: Progress | None = None) -> RecoverReport:
    """Copy every readable record of source into a finished file at output."""
    if output.resolve() == source.resolve():
        raise ValueError("the output must be another file than the input")
    rec = Recording(source, progress)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = 0
    with open(output, "wb") as f:
        writer: Writer = McapWriter(f, compression=CompressionType.LZ4)
        started = False
        for record in rec.records():
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=record.library)
                started = True
            elif isinstance(record, Message):
                writer.add_message(
                    channels[record.channel_id], record.log_time, record.data, record.publish_time, record.sequence
                )
                messages += 1
            elif isinstance(record, Channel) and record.id not in channels:
                sid = schemas.get(record.schema_id, 0)
                channels[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, sid, dict(record.metadata)
                )
            elif isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
        if not started:
            writer.start()
        writer.add_metadata(
            "recovered",
            {"source": str(source), "messages": str(messages), "truncated": rec.truncated or ""},
        )
        writer.finish()
    return RecoverReport(str(source), str(output), messages, len(channels), rec.complete, rec.truncated)
