"""Turning what a killed recorder left into a complete bag, as ``ros2 bag reindex`` does.

A recorder flushes its bag every half second (:mod:`positioner_bags.threaded_writer`): a kill
leaves a sqlite3 database beside its write-ahead log, or an MCAP file without its summary and
footer, cut somewhere in its last chunk. :func:`repair_bag` replays the log, or scans the MCAP file
record by record up to the first one the kill cut short and writes it anew, then writes
metadata.yaml from what the storage file holds.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, NamedTuple

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, WriterError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import (
    decompress,
    deserialize_hiqq,
    deserialize_qqqi,
    deserialize_uint16,
    deserialize_uint64,
    read_bytes,
    read_exact,
    read_string,
)
from rosbags.typesys import TypesysError

from positioner_bags.directory import STORAGE_SUFFIXES, is_bag_entry, remove_bag, storage_files
from positioner_bags.errors import BagError
from positioner_bags.metadata import (
    ROSBAG2_VERSION,
    StoredTopic,
    bag_information,
    offered_qos,
    to_yaml,
    write_metadata,
)
from positioner_bags.storage import Rosbag2Writer, store_sqlite3_metadata
from positioner_bags.typestore import jazzy_typestore

if TYPE_CHECKING:
    from collections.abc import Iterator

    from rosbags.interfaces import Connection

__all__ = ['RepairReport', 'left_by_a_kill', 'repair_bag']

# Where repair_bag writes the repaired MCAP file before it replaces the damaged one (inside the
# bag).
REPAIR_DIRECTORY = '.repair'
MCAP_MAGIC = b'\x89MCAP0\r\n'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'


class RepairReport(NamedTuple):
    """What :func:`repair_bag` did: the storage file, the messages it holds now, and what was
    cut."""

    bag: Path
    storage_file: Path
    message_count: int
    rewritten: bool  # MCAP cut short: written anew from its complete records
    bytes_dropped: int  # the tail after the last complete record (a chunk cut short by the kill)


# --- the MCAP scan -------------------------------------------------------------------------------
class _McapSchema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: str


class _McapChannel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    encoding: str
    metadata: dict[str, str]


class _McapMessage(NamedTuple):
    channel_id: int
    log_time: int
    publish_time: int
    data: bytes


_MCAP_HEADER, _MCAP_FOOTER, _MCAP_SCHEMA = 0x01, 0x02, 0x03
_MCAP_CHANNEL, _MCAP_MESSAGE, _MCAP_CHUNK = 0x04, 0x05, 0x06


def _mcap_record(file: BinaryIO) -> tuple[int, bytes] | None:
    """The next record (opcode, body), or None where the file ends or the record is cut short."""
    head = file.read(9)
    if len(head) < 9:
        return None
    length = deserialize_uint64(head[1:])[0]
    body = file.read(length)
    return (head[0], body) if len(body) == length else None


def _mcap_item(opcode: int, body: bytes) -> _McapSchema | _McapChannel | _McapMessage | None:
    """A schema, channel or message record parsed (the records repair needs); None for the
    others."""
    record = BytesIO(body)
    if opcode == _MCAP_MESSAGE:
        channel_id, _, log_time, publish_time = deserialize_hiqq(read_exact(record, 22))
        return _McapMessage(channel_id, log_time, publish_time, body[22:])
    if opcode == _MCAP_SCHEMA:
        schema_id = deserialize_uint16(read_exact(record, 2))[0]
        return _McapSchema(
            schema_id, read_string(record), read_string(record), read_bytes(record).decode()
        )
    if opcode == _MCAP_CHANNEL:
        channel_id, schema_id = (deserialize_uint16(read_exact(record, 2))[0] for _ in range(2))
        topic, encoding = read_string(record), read_string(record)
        pairs = BytesIO(read_bytes(record))
        metadata = {}
        while pairs.tell() < len(pairs.getbuffer()):
            key = read_string(pairs)
            metadata[key] = read_string(pairs)
        return _McapChannel(channel_id, schema_id, topic, encoding, metadata)
    return None


class _McapScan:
    """The schemas, channels and messages of an MCAP file in file order, its chunks opened, up to
    its footer or the first record a kill cut short. After ``items()``: ``complete`` (the footer
    was reached), ``compression`` (of its chunks) and ``end_offset`` (where its last complete
    record ends)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.complete = False
        self.compression = ''
        self.end_offset = 0

    def items(self) -> Iterator[_McapSchema | _McapChannel | _McapMessage]:
        with self.path.open('rb') as file:
            if (
                file.read(8) != MCAP_MAGIC
                or (record := _mcap_record(file)) is None
                or record[0] != _MCAP_HEADER
            ):
                raise BagError(f'{self.path} is not an MCAP file (no MCAP magic and header)')
            self.end_offset = file.tell()
            while (record := _mcap_record(file)) is not None:
                opcode, body = record
                if opcode == _MCAP_FOOTER:
                    self.complete = True
                    return
                try:
                    items = (
                        [_mcap_item(*inner) for inner in self._chunk(body)]
                        if opcode == _MCAP_CHUNK
                        else [_mcap_item(opcode, body)]
                    )
                # A damaged record raises anything from struct to zstd errors.
                except Exception:  # noqa: BLE001
                    return
                self.end_offset = file.tell()
                yield from (item for item in items if item is not None)

    def _chunk(self, body: bytes) -> Iterator[tuple[int, bytes]]:
        record = BytesIO(body)
        _, _, uncompressed_size, crc = deserialize_qqqi(read_exact(record, 28))
        self.compression = read_string(record)
        compressed = read_exact(record, deserialize_uint64(read_exact(record, 8))[0])
        records = BytesIO(decompress(compressed, self.compression, uncompressed_size, crc))
        while (inner := _mcap_record(records)) is not None:
            yield inner


# --- repair --------------------------------------------------------------------------------------
def left_by_a_kill(file: Path) -> bool:
    """An MCAP file without its footer, or a sqlite3 database beside its write-ahead log."""
    if file.suffix == '.db3':
        return file.with_name(f'{file.name}-wal').exists()
    with file.open('rb') as stream:
        size = stream.seek(0, os.SEEK_END)
        stream.seek(max(0, size - len(MCAP_MAGIC)))
        return size < 2 * len(MCAP_MAGIC) or stream.read() != MCAP_MAGIC


def repair_bag(path: Path | str) -> RepairReport:
    """Turn what a killed recorder left at ``path`` (the bag directory or its storage file) into a
    complete bag.

    As ``ros2 bag reindex``, metadata.yaml is written from what the storage file holds. A sqlite3
    database is opened for writing, which replays its write-ahead log (every commit) and folds it
    in. An MCAP file cut short is written anew from its complete records (everything up to the last
    chunk the recorder flushed), with summary and indexes, and then replaces the damaged file. A
    complete bag comes out as it was, with its metadata.yaml rebuilt. Nothing outside the bag is
    touched.
    """
    path = Path(path)
    if path.is_dir():
        bag, files = path, storage_files(path)
        if len(files) != 1:
            raise BagError(
                f'{bag} holds {len(files)} storage files (.mcap, .db3); repair takes a bag of one'
            )
        file = files[0]
    elif path.is_file() and path.suffix in STORAGE_SUFFIXES:
        bag, file = path.parent, path
        if others := [
            entry.name
            for entry in bag.iterdir()
            if entry != file and entry.name != REPAIR_DIRECTORY and not is_bag_entry(entry)
        ]:
            raise BagError(
                f'{file} is not in a bag directory of its own ({bag} also holds '
                f'{", ".join(sorted(others))}); not writing metadata.yaml there'
            )
    else:
        raise BagError(f'no rosbag2 bag directory or storage file (.mcap, .db3) at {path}')
    if STORAGE_SUFFIXES[file.suffix] == 'sqlite3':
        information, rewritten, dropped = _repair_sqlite3(file), False, 0
    else:
        information, rewritten, dropped = _repair_mcap(file)
    write_metadata(bag, information)
    return RepairReport(bag, file, information['message_count'], rewritten, dropped)


def _repair_sqlite3(file: Path) -> dict[str, Any]:
    try:
        # Replays the write-ahead log, or rolls back a transaction cut short.
        connection = sqlite3.connect(file)
        try:
            tables = {
                row[0]
                for row in connection.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table'"
                )
            }
            if not {'topics', 'messages', 'metadata'} <= tables:
                raise BagError(
                    f'{file} is not a rosbag2 sqlite3 database '
                    f'(tables: {", ".join(sorted(tables)) or "none"})'
                )
            connection.execute('PRAGMA journal_mode=DELETE')  # folds the log into the database
            counts = dict(
                connection.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id')
            )
            start_ns, end_ns = connection.execute(
                'SELECT min(timestamp), max(timestamp) FROM messages'
            ).fetchone()
            topics = [
                StoredTopic(
                    name,
                    msgtype,
                    serialization,
                    offered_qos(qos),
                    type_hash,
                    counts.get(topic_id, 0),
                )
                for topic_id, name, msgtype, serialization, qos, type_hash in connection.execute(
                    'SELECT id, name, type, serialization_format, '
                    'offered_qos_profiles, type_description_hash '
                    'FROM topics ORDER BY id'
                )
            ]
            first = connection.execute('SELECT data FROM messages ORDER BY id LIMIT 1').fetchone()
            # Compressed per message (zstd frames) or plain CDR: the bag says so only in the
            # metadata a kill lost.
            mode = 'message' if first is not None and bytes(first[0][:4]) == ZSTD_MAGIC else ''
            information = bag_information(
                'sqlite3', file.name, topics, start_ns or 0, end_ns or 0, mode
            )
            store_sqlite3_metadata(connection, ROSBAG2_VERSION, to_yaml(information))
        finally:
            connection.close()
    except sqlite3.Error as err:
        raise BagError(f'{file} is not a readable sqlite3 database: {err}') from err
    return information


def _repair_mcap(file: Path) -> tuple[dict[str, Any], bool, int]:
    scan = _McapScan(file)
    schemas: dict[int, _McapSchema] = {}
    channels: dict[int, _McapChannel] = {}
    counts: dict[int, int] = {}
    start_ns, end_ns = 2**63 - 1, 0
    for item in scan.items():
        if isinstance(item, _McapSchema):
            schemas[item.id] = item
        elif isinstance(item, _McapChannel):
            channels[item.id] = item
        else:
            counts[item.channel_id] = counts.get(item.channel_id, 0) + 1
            start_ns, end_ns = min(start_ns, item.log_time), max(end_ns, item.log_time)
    if scan.complete:
        topics = [
            StoredTopic(
                channel.topic,
                schemas[channel.schema_id].name,
                channel.encoding,
                offered_qos(channel.metadata.get('offered_qos_profiles', '')),
                channel.metadata.get('topic_type_hash', ''),
                counts.get(channel.id, 0),
            )
            for channel in channels.values()
            if channel.schema_id in schemas
        ]
        return bag_information('mcap', file.name, topics, start_ns, end_ns), False, 0
    dropped = file.stat().st_size - scan.end_offset
    work = file.parent / REPAIR_DIRECTORY
    if work.exists():  # left by a repair that was itself interrupted
        for leftover in work.iterdir():
            remove_bag(leftover)
        work.rmdir()
    writer = Rosbag2Writer(
        work / file.stem, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP
    )
    if scan.compression:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    try:
        writer.open()
        connections: dict[int, Connection] = {}
        for item in _McapScan(file).items():
            if (
                isinstance(item, _McapChannel)
                and item.id not in connections
                and item.schema_id in schemas
            ):
                schema = schemas[item.schema_id]
                connections[item.id] = writer.add_connection(
                    item.topic,
                    schema.name,
                    msgdef=schema.data,
                    rihs01=_type_hash(item, schema),
                    serialization_format=item.encoding,
                    offered_qos_profiles=parse_qos(item.metadata.get('offered_qos_profiles', '')),
                )
            elif isinstance(item, _McapMessage) and item.channel_id in connections:
                writer.write(
                    connections[item.channel_id], item.log_time, item.data, item.publish_time
                )
        information = writer.information()
        writer.close()
    except (OSError, WriterError) as err:
        writer.abort()
        raise BagError(f'cannot write the repaired {file}: {err}') from err
    (work / file.stem / file.name).replace(file)
    shutil.rmtree(work)
    return information, True, dropped


def _type_hash(channel: _McapChannel, schema: _McapSchema) -> str:
    """The channel's RIHS01 type hash: as stored (rosbag2 Jazzy, this recorder), else from the
    Jazzy type store."""
    if type_hash := channel.metadata.get('topic_type_hash'):
        return type_hash
    try:
        return jazzy_typestore().hash_rihs01(schema.name)
    except (BagError, TypesysError, KeyError) as err:
        raise BagError(
            f'{channel.topic} ({schema.name}) has no topic_type_hash and its type is '
            'not known here'
        ) from err
