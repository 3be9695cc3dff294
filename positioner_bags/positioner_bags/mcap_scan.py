"""An MCAP file read record by record, trusting nothing it says: what repair and the readers know
of a file a kill cut short, a disk damaged or somebody crafted.

Every length read from the file is checked against what the file has left, and against
``MAX_RECORD_BYTES``, before anything is read; every record is parsed to its exact length; a
chunk is decompressed to no more than the size it declares and checked against that size and its
CRC (this project's writer stores one; rosbags alone writes none). :class:`McapScan` walks the
file, and on a record that fails any of this it resynchronises: it searches on, from the byte
after the damaged record's start, for the next record that checks (a chunk, a schema or channel, a
message of a known channel followed by a record), so that one damaged record costs only itself. A
chunk whose frame is sound but whose contents fail (a compressed chunk that does not decompress, a
CRC that does not match) is skipped whole: which of its records is damaged cannot be told. After
the data section, the summary and footer are checked against what the scan found, so that a file
is ``complete`` only when every reader may trust its index.

:func:`check_structure` is the cheap walk the readers do before opening a closed file with
rosbags: record heads only (and each chunk's header), plus the footer and the summary's chunk
indexes, which rosbags follows with lengths of their own.
"""

from __future__ import annotations

import re
import struct
import zlib
from typing import TYPE_CHECKING, BinaryIO, NamedTuple

from lz4.frame import LZ4FrameDecompressor
from rosbags.rosbag2.writer import zstd  # the zstd module rosbags compresses with

from positioner_bags.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

__all__ = [
    'MAX_RECORD_BYTES',
    'MCAP_MAGIC',
    'Damage',
    'McapChannel',
    'McapMessage',
    'McapScan',
    'McapSchema',
    'bounded_decompress',
    'check_structure',
]

MCAP_MAGIC = b'\x89MCAP0\r\n'
# The longest record (and decompressed chunk) read: rosbags and this writer close a chunk at 1 MiB,
# rosbag2 at its cache size (MBs); longer is taken for damage rather than read into memory.
MAX_RECORD_BYTES = 256 * 2**20
HEAD_BYTES = 9  # opcode (1) and length (8)

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = range(9, 14)
SUMMARY_OFFSET, DATA_END = 14, 15
FIRST_PRIVATE_OPCODE = 0x80  # 0x80-0xFF: records of other programs, skipped by length
CHUNK_COMPRESSIONS = ('', 'zstd', 'lz4')
# Where a resynchronisation may land: records whose structure checks well enough to tell them from
# noise. Chunks, schemas and channels; messages only of a known channel, followed by a record.
_RESYNC_OPCODES = re.compile(b'[\x03-\x06]')
_SEARCH_WINDOW_BYTES = 2**20

_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')


class McapSchema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: str


class McapChannel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    encoding: str
    metadata: dict[str, str]


class McapMessage(NamedTuple):
    channel_id: int
    log_time: int
    publish_time: int
    data: bytes


class Damage(NamedTuple):
    """Bytes the scan skipped: a record that failed, up to where the next one checks (0 bytes: a
    chunk found by its own sizes past a damaged record length)."""

    offset: int
    length: int


Item = McapSchema | McapChannel | McapMessage


class _Malformed(Exception):
    """A record's bytes do not hold what its opcode says."""


class _Cursor:
    """Fields read from a record body, each bounded by the body."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = memoryview(data)
        self.at = 0

    def take(self, size: int) -> memoryview:
        if size < 0 or self.at + size > len(self.data):
            raise _Malformed
        self.at += size
        return self.data[self.at - size : self.at]

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def prefixed(self) -> memoryview:
        return self.take(self.u32())

    def string(self) -> str:
        try:
            return str(self.prefixed(), 'utf-8')
        except UnicodeDecodeError:
            raise _Malformed from None

    def string_map(self) -> dict[str, str]:
        pairs = _Cursor(self.prefixed())
        mapping = {}
        while not pairs.done():
            key = pairs.string()
            mapping[key] = pairs.string()
        return mapping

    def done(self) -> bool:
        return self.at == len(self.data)

    def end(self) -> None:
        """The body must hold exactly what was read."""
        if not self.done():
            raise _Malformed


def bounded_decompress(data: bytes | memoryview, compression: str, size: int) -> bytes:
    """``data`` decompressed, never to more than ``size`` bytes; raises ValueError unless it gives
    exactly ``size`` bytes (a frame longer than it declares is cut at size + 1 and refused)."""
    if size > MAX_RECORD_BYTES:
        raise ValueError(f'a chunk of {size} bytes is longer than {MAX_RECORD_BYTES}')
    if compression == '':
        raw = bytes(data)
    elif compression == 'zstd':
        decompressor = zstd.ZstdDecompressor()
        try:
            raw = decompressor.decompress(data, max_length=size + 1)
        except zstd.ZstdError as err:
            raise ValueError(f'zstd: {err}') from None
        if not decompressor.eof:
            raise ValueError('zstd frame does not end where the chunk says')
    elif compression == 'lz4':
        decompressor = LZ4FrameDecompressor()
        try:
            raw = decompressor.decompress(bytes(data), max_length=size + 1)
        except RuntimeError as err:
            raise ValueError(f'lz4: {err}') from None
    else:
        raise ValueError('unknown chunk compression')
    if len(raw) != size:
        raise ValueError(f'chunk holds {len(raw)} bytes, not the {size} it declares')
    return raw


class _Chunk(NamedTuple):
    """A chunk record's header and, once opened, its records."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    compressed_size: int
    records_at: int  # offset of its (compressed) records in the body


def _chunk_header(prefix: bytes | memoryview, length: int | None) -> _Chunk:
    """The header of a chunk record of body ``length`` from the body's first bytes; its sizes must
    add up to that length (None: to no length in particular)."""
    body = _Cursor(prefix)
    try:
        start_ns, end_ns, size, crc = body.u64(), body.u64(), body.u64(), body.u32()
        compression = body.string()
        compressed_size = body.u64()
    except struct.error:
        raise _Malformed from None
    chunk = _Chunk(start_ns, end_ns, size, crc, compression, compressed_size, body.at)
    if (
        compression not in CHUNK_COMPRESSIONS
        or size > MAX_RECORD_BYTES
        or (length is not None and body.at + compressed_size != length)
    ):
        raise _Malformed
    return chunk


# Enough of a chunk's body for its header: 4 numbers, a compression name of up to 4 bytes, a size.
_CHUNK_HEADER_BYTES = 28 + 4 + 4 + 8


def _parse(opcode: int, body: bytes | memoryview) -> Item | None:
    """A schema, channel or message parsed to its exact length; None for the records repair does
    not need, once their structure checks. Raises _Malformed otherwise."""
    record = _Cursor(body)
    try:
        if opcode == MESSAGE:
            channel_id, _, log_time, publish_time = (
                record.u16(),
                record.u32(),
                record.u64(),
                record.u64(),
            )
            return McapMessage(channel_id, log_time, publish_time, bytes(record.data[22:]))
        if opcode == SCHEMA:
            schema = McapSchema(record.u16(), record.string(), record.string(), record.string())
        elif opcode == CHANNEL:
            schema = McapChannel(
                record.u16(), record.u16(), record.string(), record.string(), record.string_map()
            )
        else:
            _check_other(opcode, record)
            return None
        record.end()
        return schema
    except struct.error:
        raise _Malformed from None


def _check_other(opcode: int, record: _Cursor) -> None:
    """The structure of the records that hold nothing repair keeps (indexes, summary, metadata)."""
    if opcode == MESSAGE_INDEX:
        record.u16()
        if len(record.prefixed()) % 16:
            raise _Malformed
    elif opcode == CHUNK_INDEX:
        _chunk_index(record)
    elif opcode == ATTACHMENT:
        record.u64(), record.u64(), record.string(), record.string()
        record.take(record.u64())
        record.u32()
    elif opcode == ATTACHMENT_INDEX:
        record.take(40)
        record.string(), record.string()
    elif opcode == STATISTICS:
        _statistics(record)
    elif opcode == METADATA:
        record.string()
        record.string_map()
    elif opcode == METADATA_INDEX:
        record.u64(), record.u64(), record.string()
    elif opcode == SUMMARY_OFFSET:
        record.take(17)
    elif opcode == DATA_END:
        record.u32()
    elif opcode == FOOTER:
        record.take(20)
    elif opcode == HEADER:
        record.string(), record.string()
    elif opcode < FIRST_PRIVATE_OPCODE:
        raise _Malformed
    else:
        record.at = len(record.data)  # a private record: its length is all there is to check
    record.end()


class _ChunkIndex(NamedTuple):
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


def _chunk_index(record: _Cursor) -> _ChunkIndex:
    start_ns, end_ns, offset, length = record.u64(), record.u64(), record.u64(), record.u64()
    offsets = _Cursor(record.prefixed())
    index_offsets = {}
    while not offsets.done():
        channel_id = offsets.u16()
        index_offsets[channel_id] = offsets.u64()
    return _ChunkIndex(
        start_ns,
        end_ns,
        offset,
        length,
        index_offsets,
        record.u64(),
        record.string(),
        record.u64(),
        record.u64(),
    )


class _Statistics(NamedTuple):
    message_count: int
    schema_count: int
    channel_count: int
    chunk_count: int
    start_time: int
    end_time: int
    channel_message_counts: dict[int, int]


def _statistics(record: _Cursor) -> _Statistics:
    messages, schemas, channels = record.u64(), record.u16(), record.u32()
    record.u32(), record.u32()  # attachments, metadata
    chunks, start_ns, end_ns = record.u32(), record.u64(), record.u64()
    pairs = _Cursor(record.prefixed())
    counts = {}
    while not pairs.done():
        channel_id = pairs.u16()
        counts[channel_id] = pairs.u64()
    return _Statistics(messages, schemas, channels, chunks, start_ns, end_ns, counts)


class _File:
    """A file read at offsets; every read is bounded by what the file holds."""

    def __init__(self, file: BinaryIO) -> None:
        self.file = file
        self.size = file.seek(0, 2)

    def read(self, offset: int, length: int) -> bytes | None:
        """``length`` bytes at ``offset``, or None if the file does not hold them all."""
        if offset < 0 or length < 0 or offset + length > self.size:
            return None
        self.file.seek(offset)
        data = self.file.read(length)
        return data if len(data) == length else None

    def head(self, offset: int) -> tuple[int, int] | None:
        """(opcode, body length) of the record at ``offset`` if its body fits in the file and in
        MAX_RECORD_BYTES, else None."""
        head = self.read(offset, HEAD_BYTES)
        if head is None:
            return None
        length = _U64.unpack_from(head, 1)[0]
        if length > min(MAX_RECORD_BYTES, self.size - offset - HEAD_BYTES):
            return None
        return head[0], length


class _ScannedChunk(NamedTuple):
    """Where a chunk was found and what its header says, to check the summary's chunk index."""

    offset: int
    length: int  # with its head
    header: _Chunk
    message_indexes: dict[int, int]  # channel id: offset of the message index record after it
    message_index_length: int


class _Record(NamedTuple):
    """One record that checked: its opcode, where it ends, what it holds (the items of a chunk)."""

    opcode: int
    end: int
    items: list[Item]
    chunk: _Chunk | None = None
    length_damaged: bool = False  # a chunk found by its header's sizes, not its record length


class _Unsound(NamedTuple):
    """A record whose frame checks but whose contents do not (a chunk that fails to decompress or
    to match its CRC): skipped whole, up to ``end``."""

    end: int


class McapScan:
    """The schemas, channels and messages of an MCAP file, in file order, its chunks opened, every
    damaged part skipped.

    After ``items()``: ``closed`` (a footer and the end magic were reached), ``complete`` (closed,
    nothing damaged, and the summary agrees with the data: every reader may trust the file as it
    is), ``damage`` (the byte ranges skipped; the last may be the tail a kill cut short),
    ``compression`` (of its chunks) and ``message_count``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.closed = False
        self.complete = False
        self.compression = ''
        self.damage: list[Damage] = []
        self.message_count = 0
        self._channels: dict[int, McapChannel] = {}
        self._schemas: dict[int, McapSchema] = {}
        self._counts: dict[int, int] = {}
        self._times = (2**64, -1)
        self._chunks: list[_ScannedChunk] = []
        self._metadata: dict[int, int] = {}  # offset: length of the metadata records

    def items(self) -> Iterator[Item]:
        with self.path.open('rb') as stream:
            file = _File(stream)
            at = _header_end(file, self.path)
            while at < file.size:
                record = self._record(file, at)
                if not isinstance(record, _Record):
                    unsound = isinstance(record, _Unsound)
                    end = record.end if unsound else self._resync(file, at + 1)
                    self.damage.append(Damage(at, end - at))
                    at = end
                    continue
                if record.opcode in (FOOTER, DATA_END):
                    if record.opcode == FOOTER:
                        self.closed, agrees = _ends_file(file, record.end), False
                    else:
                        self.closed, agrees = self._summary(file, record.end)
                    if not self.closed:
                        self.damage.append(Damage(record.end, file.size - record.end))
                    self.complete = self.closed and agrees and not self.damage
                    return
                if record.length_damaged:  # nothing lost, but no reader would find its way
                    self.damage.append(Damage(at, 0))
                self._note(file, at, record)
                yield from record.items
                at = record.end

    def _note(self, file: _File, at: int, record: _Record) -> None:
        """Keep what the summary is checked against."""
        if record.opcode == MESSAGE_INDEX and self._chunks:
            last = self._chunks[-1]
            if at == last.offset + last.length + last.message_index_length:
                last.message_indexes[_U16.unpack(file.read(at + HEAD_BYTES, 2))[0]] = at
                self._chunks[-1] = last._replace(
                    message_index_length=record.end - last.offset - last.length
                )
        elif record.opcode == METADATA:
            self._metadata[at] = record.end - at
        elif record.chunk is not None:
            self._chunks.append(_ScannedChunk(at, record.end - at, record.chunk, {}, 0))
            self.compression = self.compression or record.chunk.compression
        for item in record.items:
            if isinstance(item, McapMessage):
                self.message_count += 1
                self._counts[item.channel_id] = self._counts.get(item.channel_id, 0) + 1
                self._times = (
                    min(self._times[0], item.log_time),
                    max(self._times[1], item.log_time),
                )
            elif isinstance(item, McapSchema):
                self._schemas[item.id] = item
            else:
                self._channels[item.id] = item

    def _record(self, file: _File, at: int) -> _Record | _Unsound | None:
        """The record at ``at`` if it checks; _Unsound for a chunk to skip whole; None for
        damage."""
        if file.read(at, 1) == bytes((CHUNK,)):
            return self._chunk(file, at)
        head = file.head(at)
        if head is None:
            return None
        opcode, length = head
        if opcode == MESSAGE:  # no need to read a message of an unknown channel
            channel = file.read(at + HEAD_BYTES, 2)
            if channel is None or _U16.unpack(channel)[0] not in self._channels:
                return None
        try:
            item = _parse(opcode, file.read(at + HEAD_BYTES, length))
        except _Malformed:
            return None
        return _Record(opcode, at + HEAD_BYTES + length, [] if item is None else [item])

    def _chunk(self, file: _File, at: int) -> _Record | _Unsound | None:
        """The chunk at ``at``, found by the sizes its header gives. Where those disagree with its
        record length, the length is the damaged field if the chunk checks by its CRC or its
        compression (a plain chunk without CRC is resynchronised into instead)."""
        declared = _U64.unpack(file.read(at + 1, 8) or bytes(8))[0]
        prefix = file.read(at + HEAD_BYTES, min(_CHUNK_HEADER_BYTES, file.size - at - HEAD_BYTES))
        try:
            chunk = _chunk_header(prefix if prefix is not None else b'', None)
        except _Malformed:
            return None
        length = chunk.records_at + chunk.compressed_size
        if length > min(MAX_RECORD_BYTES, file.size - at - HEAD_BYTES):
            return None
        body = file.read(at + HEAD_BYTES, length)
        end = at + HEAD_BYTES + length
        checked = bool(chunk.compression or chunk.crc)
        try:
            raw = bounded_decompress(
                memoryview(body)[chunk.records_at :], chunk.compression, chunk.uncompressed_size
            )
            if chunk.crc and zlib.crc32(raw) != chunk.crc:
                raise ValueError('CRC mismatch')
            items = _chunk_items(raw)
        except (ValueError, _Malformed):
            # Nothing in a compressed or checksummed chunk can be trusted once it fails; a plain
            # unchecked one is resynchronised into, which keeps its records after the damage.
            return _Unsound(end) if checked and declared == length else None
        if declared != length and not checked:
            return None
        return _Record(CHUNK, end, items, chunk, length_damaged=declared != length)

    def _resync(self, file: _File, start: int) -> int:
        """The offset of the next record from ``start`` on that checks, or the file's size."""
        window_at = start
        while window_at < file.size:
            window = file.read(window_at, min(_SEARCH_WINDOW_BYTES, file.size - window_at))
            for match in _RESYNC_OPCODES.finditer(window):
                if self._lands(file, window_at + match.start()):
                    return window_at + match.start()
            window_at += len(window)
        return file.size

    def _lands(self, file: _File, at: int) -> bool:
        """A resynchronisation may land at ``at``: a chunk whose frame checks (its contents may
        still fail: then it is skipped whole), a schema or channel, or a message of a known channel
        followed by a record or by the end of the file."""
        record = self._record(file, at)
        if isinstance(record, _Unsound) or (
            isinstance(record, _Record) and record.opcode != MESSAGE
        ):
            return True
        following = None if record is None else file.read(record.end, 1)
        return record is not None and (following is None or SCHEMA <= following[0] <= DATA_END)

    def _summary(self, file: _File, start: int) -> tuple[bool, bool]:
        """Whether the summary section from ``start`` leads to a footer that ends the file, and
        whether it agrees with the data scanned (what the readers take from it)."""
        schemas, channels, indexes, statistics = {}, {}, [], None
        group_offsets, metadata, offsets_at, at = [], {}, None, start
        try:
            while (head := file.head(at)) is not None and head[0] != FOOTER:
                opcode, length = head
                body = _Cursor(file.read(at + HEAD_BYTES, length))
                if opcode in (SCHEMA, CHANNEL):
                    item = _parse(opcode, body.data)
                    (schemas if opcode == SCHEMA else channels)[item.id] = item
                elif opcode == CHUNK_INDEX:
                    indexes.append(_chunk_index(body))
                elif opcode == STATISTICS:
                    statistics = _statistics(body)
                elif opcode == SUMMARY_OFFSET:
                    offsets_at = at if offsets_at is None else offsets_at
                    group_offsets.append((body.u8(), body.u64(), body.u64()))
                elif opcode == METADATA_INDEX:
                    offset = body.u64()
                    metadata[offset] = body.u64()
                    body.string()
                else:
                    _check_other(opcode, body)
                body.at = len(body.data) if opcode in (SCHEMA, CHANNEL) else body.at
                body.end()
                at += HEAD_BYTES + length
            if head is None or head[1] != 20:
                return False, False
            footer = _Cursor(file.read(at + HEAD_BYTES, 20))
            summary_start, offsets_start = footer.u64(), footer.u64()
        except (_Malformed, struct.error):
            return False, False
        scanned = [
            _ChunkIndex(
                c.header.message_start_time,
                c.header.message_end_time,
                c.offset,
                c.length,
                c.message_indexes,
                c.message_index_length,
                c.header.compression,
                c.header.compressed_size,
                c.header.uncompressed_size,
            )
            for c in self._chunks
        ]
        agrees = (
            summary_start in ((0, start) if at > start else (0,))
            and offsets_start == (offsets_at or 0)
            and schemas.items() <= self._schemas.items()
            and channels.items() <= self._channels.items()
            and (not indexes or indexes == scanned)
            and metadata.items() <= self._metadata.items()
            and (statistics is None or self._agrees(statistics))
            and all(start <= group and group + size <= at for _, group, size in group_offsets)
        )
        return _ends_file(file, at + HEAD_BYTES + 20), agrees

    def _agrees(self, statistics: _Statistics) -> bool:
        return (
            statistics.message_count == self.message_count
            and statistics.chunk_count == len(self._chunks)
            and {k: v for k, v in statistics.channel_message_counts.items() if v} == self._counts
            and (
                not self.message_count
                or (statistics.start_time, statistics.end_time) == self._times
            )
        )


def _ends_file(file: _File, at: int) -> bool:
    """The end magic is at ``at`` and ends the file."""
    return at + len(MCAP_MAGIC) == file.size and file.read(at, len(MCAP_MAGIC)) == MCAP_MAGIC


def _header_end(file: _File, path: Path) -> int:
    """Where the records after the magic and header start; BagError if the file has neither."""
    head = file.head(len(MCAP_MAGIC))
    if file.read(0, len(MCAP_MAGIC)) == MCAP_MAGIC and head is not None and head[0] == HEADER:
        try:
            _check_other(HEADER, _Cursor(file.read(len(MCAP_MAGIC) + HEAD_BYTES, head[1])))
            return len(MCAP_MAGIC) + HEAD_BYTES + head[1]
        except (_Malformed, struct.error):
            pass
    raise BagError(f'{path} is not an MCAP file (no MCAP magic and header)')


def _chunk_items(raw: bytes) -> list[Item]:
    """The schemas, channels and messages of a chunk, each parsed to its exact length."""
    items, at = [], 0
    while at < len(raw):
        if at + HEAD_BYTES > len(raw):
            raise _Malformed
        opcode, length = raw[at], _U64.unpack_from(raw, at + 1)[0]
        end = at + HEAD_BYTES + length
        if opcode not in (SCHEMA, CHANNEL, MESSAGE) or end > len(raw):
            raise _Malformed
        items.append(_parse(opcode, memoryview(raw)[at + HEAD_BYTES : end]))
        at = end
    return items


def check_structure(path: Path) -> None:
    """Raise BagError (one line) unless every record of the closed MCAP file at ``path`` fits in
    it, each chunk's header agrees with its length, and the footer and the summary's chunk indexes
    point at records of the file: what rosbags' reader follows without checking. Reads the record
    heads only."""
    with path.open('rb') as stream:
        file = _File(stream)
        at = _header_end(file, path)
        starts: set[int] = set()
        chunks: dict[int, _Chunk] = {}
        while (head := file.head(at)) is not None and head[0] != FOOTER:
            opcode, length = head
            starts.add(at)
            try:
                if opcode == CHUNK:
                    prefix = file.read(at + HEAD_BYTES, min(length, _CHUNK_HEADER_BYTES))
                    chunks[at] = _chunk_header(prefix, length)
                elif opcode == CHUNK_INDEX:
                    index = _chunk_index(_Cursor(file.read(at + HEAD_BYTES, length)))
                    chunk = chunks.get(index.chunk_start_offset)
                    if chunk is None or (
                        index.chunk_length,
                        index.compression,
                        index.compressed_size,
                        index.uncompressed_size,
                    ) != (
                        HEAD_BYTES + chunk.records_at + chunk.compressed_size,
                        chunk.compression,
                        chunk.compressed_size,
                        chunk.uncompressed_size,
                    ):
                        raise _Malformed
            except (_Malformed, struct.error):
                raise BagError(
                    f'{path}: the {"chunk" if opcode == CHUNK else "chunk index"} at byte {at} '
                    'is damaged (or crafted)'
                ) from None
            at += HEAD_BYTES + length
        if head is None:
            raise BagError(_overrun(path, file, at))
        # rosbags reads the footer at the end of the file: it must be the one the walk reached.
        ends = at + HEAD_BYTES + 20 + len(MCAP_MAGIC) == file.size
        footer = file.read(at + HEAD_BYTES, 16) if head[1] == 20 and ends else None
        summary_start = None if footer is None else _U64.unpack_from(footer)[0]
        offsets_start = None if footer is None else _U64.unpack_from(footer, 8)[0]
        if summary_start not in starts | {0} or offsets_start not in starts | {0}:
            raise BagError(f'{path}: its footer at byte {at} is damaged (or crafted)')


def _overrun(path: Path, file: _File, at: int) -> str:
    """Why there is no record at ``at``, in one line."""
    head = file.read(at, HEAD_BYTES)
    if head is None:
        return f'{path}: the record at byte {at} is cut short by the end of the file'
    length, left = _U64.unpack_from(head, 1)[0], file.size - at - HEAD_BYTES
    limit = f'the {left} the file has left' if length > left else f'the {MAX_RECORD_BYTES} read'
    return (
        f'{path}: the record at byte {at} claims {length} bytes, more than {limit} '
        '(damaged or crafted)'
    )
