"""mcap's Writer with a cheaper ``add_message``: the recorder's hottest call.

The recorder writes every CAN frame as a message of its own (about 6,000 a second at 200 Hz), and
mcap's pure-Python ``add_message`` builds a Message record object and writes it field by field (a
dozen calls, five struct packs and two seeks per message): about 40 % of the recorder's CPU in the
stack (py-spy, 2026-12-25). This writes the same bytes, the Message record of the MCAP spec (opcode
0x05, u64 record length, u16 channel id, u32 sequence, u64 log time, u64 publish time, the data),
with one pack, and keeps the Writer's statistics and the open chunk's message index exactly as the
library does. Everything else (chunks, compression, schemas, summary, index) is the library's.

It reaches into the Writer's private state (``_Writer__statistics``, ``_Writer__chunk_builder``),
which mcap does not promise to keep: if an mcap release moves it, :attr:`McapWriter.fast` is False
and every message goes through the library's own ``add_message`` (tests/test_record_units.py
checks that the fast path is the one in use and that its files read back as the library's).
"""

from __future__ import annotations

import struct
from typing import Any, Final

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

#: opcode, record length, channel id, sequence, log time, publish time: a Message record's head
_HEAD: Final = struct.Struct("<BQHIQQ")
_FIELDS: Final = _HEAD.size - 9  #: the record length counts the fields after the opcode and the length


class McapWriter(Writer):
    """A chunked mcap Writer whose ``add_message`` packs the record in one call."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        stats = getattr(self, "_Writer__statistics", None)
        chunk = getattr(self, "_Writer__chunk_builder", None)
        self._stats: Any = stats
        self._chunk: Any = chunk
        self._chunk_size: int = getattr(self, "_Writer__chunk_size", 0)
        self._finalize: Any = getattr(self, "_Writer__maybe_finalize_chunk", None)
        self.fast = all(
            hasattr(obj, name)
            for obj, name in (
                (stats, "message_count"),
                (stats, "message_start_time"),
                (stats, "message_end_time"),
                (stats, "channel_message_counts"),
                (chunk, "message_indices"),
                (chunk, "message_start_time"),
                (chunk, "message_end_time"),
                (chunk, "num_messages"),
                (chunk, "record_writer"),
            )
        ) and bool(self._chunk_size and self._finalize)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """The library's add_message (same record, statistics and index), in far fewer Python calls."""
        if not self.fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats, chunk = self._stats, self._chunk
        # the Writer's statistics, as Writer.add_message keeps them
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        stats.message_end_time = max(stats.message_end_time, log_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        # the chunk's times and message index, as ChunkBuilder.add_message keeps them
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        chunk.message_end_time = max(chunk.message_end_time, log_time)
        records = chunk.record_writer
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, records.count))
        chunk.num_messages += 1
        records.write(_HEAD.pack(Opcode.MESSAGE, _FIELDS + len(data), channel_id, sequence, log_time, publish_time))
        records.write(data)
        if records.count > self._chunk_size:
            self._finalize()
