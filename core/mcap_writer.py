"""An MCAP file written with messages added a batch at a time.

``BatchWriter`` lays a file out as the ``mcap`` package's ``mcap.writer.Writer`` does
with its defaults (zstd chunks of at most ``CHUNK_SIZE`` bytes closed after the
message that passes it, schemas and channels in the first chunk, a message index
per channel after each chunk, metadata and attachments written as they come, and
the summary: schemas, channels, statistics, chunk, attachment and metadata indexes,
summary offsets and the footer's CRC), so that the same calls give the same bytes
(``tests/test_mcap_writer.py`` compares the two). What differs is the cost: the
package's writer builds and packs each message record in Python one call at a time,
this one packs a batch of records and its index entries at once. The rare records
(schemas, channels, chunks, indexes, metadata, attachments, statistics, footer) are
the package's own record classes.
"""
from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
    Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)

#: The magic bytes that open and close an MCAP file (the specification's; the same as
#: ``mcap.writer.MCAP0_MAGIC``, whose module imports ``importlib.metadata``: about 25 ms).
MCAP0_MAGIC = b"\x89MCAP0\r\n"
#: Largest uncompressed chunk before it is closed [bytes] (``mcap.writer.Writer``'s default).
CHUNK_SIZE = 1024 * 1024
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish time
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


class _Chunk:
    """The chunk being filled: its records and, per channel in order of first message,
    the (log time, offset in the chunk) of each message."""

    def __init__(self):
        self.parts: list[bytes] = []
        self.size = 0
        self.messages = 0
        self.start_time = self.end_time = 0
        self.index: dict[int, list[np.ndarray]] = {}

    def add(self, data: bytes) -> None:
        self.parts.append(data)
        self.size += len(data)


def _compressed(data: bytes) -> tuple[bytes, int]:
    """A chunk's zstd compression and its CRC-32 (both let go of the GIL)."""
    return zstandard.compress(data), zlib.crc32(data)


class BatchWriter:
    """Write an MCAP file to ``stream`` (binary, positioned at its start): ``start``, then
    ``register_schema`` / ``register_channel``, ``add_messages`` batches, ``add_metadata``,
    ``add_attachment`` and ``finish``, as with ``mcap.writer.Writer``."""

    def __init__(self, stream: BinaryIO, chunk_size: int = CHUNK_SIZE):
        self._stream, self._chunk_size = stream, chunk_size
        self._offset = 0
        self._chunk = _Chunk()
        self._closed = None  # (chunk, its bytes, their compression): closed, not yet written
        self._compressor = None  # the thread compressing closed chunks
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(attachment_count=0, channel_count=0,
                                 channel_message_counts=defaultdict(int), chunk_count=0,
                                 message_count=0, metadata_count=0, message_start_time=0,
                                 message_end_time=0, schema_count=0)

    # -- records written to the file as they come ---------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _record(self, record) -> bytes:
        builder = RecordBuilder()
        record.write(builder)
        return builder.end()

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP0_MAGIC + self._record(Header(profile, library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._stats.schema_count += 1
        self._chunk.add(self._record(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=metadata or {})
        self._channels.append(channel)
        self._stats.channel_count += 1
        self._chunk.add(self._record(channel))
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._write_closed_chunk()
        record = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record), name=name))
        self._stats.metadata_count += 1
        self._write(record)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        self._write_closed_chunk()
        record = self._record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                         media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._offset, length=len(record), create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._stats.attachment_count += 1
        self._write(record)

    # -- messages -----------------------------------------------------------------
    def add_messages(self, channel_id: int, log_times, sequences, messages: list[bytes]) -> None:
        """Add messages of one channel, in order: ``log_times`` [ns] (also their publish
        times) and ``sequences`` one per message (integers)."""
        log_times = np.asarray(log_times, dtype=np.uint64)
        sequences = np.asarray(sequences, dtype=np.uint32)
        if not (len(log_times) == len(sequences) == len(messages)):
            raise ValueError("add_messages: one log time and one sequence number per message")
        stats = self._stats
        if len(messages) == 0:
            return
        if stats.message_count == 0:
            stats.message_start_time = int(log_times[0])
        stats.message_start_time = min(stats.message_start_time, int(log_times.min()))
        stats.message_end_time = max(stats.message_end_time, int(log_times.max()))
        stats.channel_message_counts[channel_id] += len(messages)
        stats.message_count += len(messages)
        records = [_MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(m), channel_id, s, t, t) + m
                   for m, s, t in zip(messages, sequences.tolist(), log_times.tolist())]
        sizes = np.fromiter(map(len, records), dtype=np.int64, count=len(records))
        start = 0
        while start < len(records):
            chunk = self._chunk
            offsets = chunk.size + np.concatenate(([0], np.cumsum(sizes[start:])))
            # The chunk closes after the first message that takes it past chunk_size.
            over = np.flatnonzero(offsets[1:] > self._chunk_size)
            stop = start + (int(over[0]) + 1 if over.size else len(records) - start)
            self._fill(chunk, channel_id, log_times[start:stop], offsets[:stop - start],
                       records[start:stop])
            if over.size:
                self._close_chunk()
            start = stop

    def _fill(self, chunk: _Chunk, channel_id: int, log_times: np.ndarray, offsets: np.ndarray,
              records: list[bytes]) -> None:
        entries = np.empty(len(records), dtype=_INDEX_ENTRY)
        entries["log_time"], entries["offset"] = log_times, offsets
        chunk.index.setdefault(channel_id, []).append(entries)
        first, last = int(log_times.min()), int(log_times.max())
        chunk.start_time = first if chunk.messages == 0 else min(chunk.start_time, first)
        chunk.end_time = max(chunk.end_time, last)
        chunk.messages += len(records)
        chunk.parts.extend(records)
        chunk.size = int(offsets[-1]) + len(records[-1])

    def _close_chunk(self) -> None:
        """Close the chunk being filled: its compression starts in a thread (zstd lets go
        of the GIL), and its records are written when the next chunk closes or another
        record follows, so that compressing one chunk overlaps filling the next."""
        chunk = self._chunk
        if chunk.messages == 0:
            return
        self._chunk = _Chunk()
        self._stats.chunk_count += 1
        data = b"".join(chunk.parts)
        self._write_closed_chunk()
        if self._compressor is None:
            from concurrent.futures import ThreadPoolExecutor

            self._compressor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-zstd")
        self._closed = (chunk, data, self._compressor.submit(_compressed, data))

    def _write_closed_chunk(self) -> None:
        """Write the chunk record and message indexes of the chunk last closed, if any."""
        if self._closed is None:
            return
        chunk, data, compressing = self._closed
        self._closed = None
        compressed, crc = compressing.result()
        record = self._record(Chunk(compression="zstd", data=compressed,
                                    message_start_time=chunk.start_time,
                                    message_end_time=chunk.end_time,
                                    uncompressed_crc=crc, uncompressed_size=len(data)))
        index = ChunkIndex(message_start_time=chunk.start_time, message_end_time=chunk.end_time,
                           chunk_start_offset=self._offset, chunk_length=len(record),
                           message_index_offsets={}, message_index_length=0, compression="zstd",
                           compressed_size=len(compressed), uncompressed_size=len(data))
        self._write(record)
        indexes = []
        position = self._offset
        for channel_id, parts in chunk.index.items():
            entries = np.concatenate(parts).tobytes()
            index.message_index_offsets[channel_id] = position + sum(map(len, indexes))
            indexes.append(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(entries), channel_id,
                                       len(entries)) + entries)
        index.message_index_length = sum(map(len, indexes))
        self._write(b"".join(indexes))
        self._chunk_indexes.append(index)

    def close(self) -> None:
        """Stop the compression thread (``finish`` does; call it when the file is abandoned)."""
        if self._compressor is not None:
            self._compressor.shutdown(wait=True)
            self._compressor = None

    # -- the summary ----------------------------------------------------------------
    def finish(self) -> None:
        """Close the last chunk and write the summary and footer (the stream stays open)."""
        self._close_chunk()
        self._write_closed_chunk()
        self.close()
        self._write(self._record(DataEnd(0)))
        summary_start = self._offset
        summary = RecordBuilder()
        offsets = []
        groups = ((Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [self._stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes))
        for opcode, records in groups:
            group_start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                         group_length=summary.count - group_start))
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                         zlib.crc32(data))
        self._write(data)
        self._write(self._record(Footer(summary_start=summary_start,
                                        summary_offset_start=summary_offset_start, summary_crc=crc)))
        self._write(MCAP0_MAGIC)
