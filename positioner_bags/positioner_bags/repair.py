"""Turning what a killed recorder or a damaged disk left into a complete bag, as ``ros2 bag
reindex`` does.

A recorder flushes its bag every half second (:mod:`positioner_bags.threaded_writer`): a kill
leaves a sqlite3 database beside its write-ahead log, or an MCAP file without its summary and
footer, cut somewhere in its last chunk. :func:`repair_bag` replays the log, or scans the MCAP file
record by record (:class:`positioner_bags.mcap_scan.McapScan`: each damaged part skipped, every
intact record after it kept) and writes it anew beside the original, which it keeps under
``<name>.orig``; then it writes metadata.yaml from what the storage file holds. A split bag
(rosbag2's ``<bag>_0``, ``<bag>_1``, ...) has its files taken one by one: a kill leaves only the
last one open, the closed ones are kept as they are, and metadata.yaml lists them all.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, WriterError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import TypesysError

from positioner_bags.directory import (
    ORIGINAL_SUFFIX,
    STORAGE_SUFFIXES,
    is_bag_entry,
    remove_bag,
    storage_files,
)
from positioner_bags.errors import BagError
from positioner_bags.mcap_scan import MCAP_MAGIC, McapChannel, McapMessage, McapScan, McapSchema
from positioner_bags.metadata import (
    ROSBAG2_VERSION,
    StoredFile,
    StoredTopic,
    bag_information,
    offered_qos,
    stored_parts,
    to_yaml,
    write_metadata,
)
from positioner_bags.storage import Rosbag2Writer, store_sqlite3_metadata
from positioner_bags.typestore import jazzy_typestore

if TYPE_CHECKING:
    from rosbags.interfaces import Connection

__all__ = ['FileRepair', 'RepairReport', 'left_by_a_kill', 'repair_bag']

# Where repair_bag writes the repaired MCAP file before it takes the damaged one's place (inside
# the bag).
REPAIR_DIRECTORY = '.repair'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'
# A sqlite3 file's write version, in its header: 2 while the database is in write-ahead-log mode.
SQLITE_WRITE_VERSION_OFFSET = 18
SQLITE_WAL_VERSION = b'\x02'


class FileRepair(NamedTuple):
    """What :func:`repair_bag` did to one storage file: the messages it holds now, what was cut
    and where the original is kept."""

    storage_file: Path
    message_count: int
    rewritten: bool  # MCAP not complete: written anew from its intact records
    bytes_dropped: int  # damaged records skipped, and the tail a kill cut short
    damaged_parts: int  # how many separate ranges of bytes that was
    original: Path | None  # the MCAP file as it was, when it was rewritten


class RepairReport(NamedTuple):
    """What :func:`repair_bag` did: the bag and each of its storage files, in order. The
    properties are the bag's, or those of its last file (the one a kill leaves open)."""

    bag: Path
    files: tuple[FileRepair, ...]

    @property
    def storage_file(self) -> Path:
        return self.files[-1].storage_file

    @property
    def message_count(self) -> int:
        return sum(file.message_count for file in self.files)

    @property
    def rewritten(self) -> bool:
        return self.files[-1].rewritten

    @property
    def bytes_dropped(self) -> int:
        return self.files[-1].bytes_dropped

    @property
    def damaged_parts(self) -> int:
        return self.files[-1].damaged_parts

    @property
    def original(self) -> Path | None:
        return self.files[-1].original


# --- repair --------------------------------------------------------------------------------------
def left_by_a_kill(file: Path) -> bool:
    """An MCAP file without its footer, or a sqlite3 database beside its write-ahead log."""
    if file.suffix == '.db3':
        return file.with_name(f'{file.name}-wal').exists()
    with file.open('rb') as stream:
        size = stream.seek(0, os.SEEK_END)
        stream.seek(max(0, size - len(MCAP_MAGIC)))
        return size < 2 * len(MCAP_MAGIC) or stream.read() != MCAP_MAGIC


def _in_wal_mode(file: Path) -> bool:
    """A sqlite3 database in write-ahead-log mode, which even a read-only connection writes a log
    beside (the writer leaves that mode when it closes a file: one still in it it never closed)."""
    with file.open('rb') as stream:
        stream.seek(SQLITE_WRITE_VERSION_OFFSET)
        return stream.read(1) == SQLITE_WAL_VERSION


def repair_bag(path: Path | str) -> RepairReport:
    """Turn what a killed recorder left at ``path`` (the bag directory or its storage file) into a
    complete bag.

    As ``ros2 bag reindex``, metadata.yaml is written from what the storage files hold, each of a
    split bag in its order. A sqlite3 database is opened for writing, which replays its write-ahead
    log (every commit) and folds it in. An MCAP file that is not complete (cut short, damaged, or
    its index disagreeing with its data) is written anew from every record that checks, with
    summary and indexes, and takes the file's name; the file as it was stays beside it as
    ``<name>.orig``. A complete file comes out as it was (a split bag's closed files), and a
    complete bag with its metadata.yaml rebuilt. Nothing outside the bag is touched, nothing inside
    it is overwritten.
    """
    path = Path(path)
    if path.is_dir():
        bag, files = path, storage_files(path)
        if not files:
            raise BagError(f'{bag} holds no storage file (.mcap, .db3); nothing to repair')
        if len({file.suffix for file in files}) != 1:
            raise BagError(
                f'{bag} holds both .mcap and .db3 files; a bag is of one storage: not repairing it'
            )
        prefix = files[0].stem.rpartition('_')[0]
        if len(files) > 1 and [file.stem for file in files] != [
            f'{prefix}_{number}' for number in range(len(files))
        ]:
            raise BagError(
                f'{bag} holds {len(files)} storage files that are not a split bag\'s '
                f'<bag>_0, <bag>_1, ... ({", ".join(file.name for file in files)}); '
                'not repairing it'
            )
    elif path.is_file() and path.suffix in STORAGE_SUFFIXES:
        bag, files = path.parent, [path]
        if others := [
            entry.name
            for entry in bag.iterdir()
            if entry != path and entry.name != REPAIR_DIRECTORY and not is_bag_entry(entry)
        ]:
            raise BagError(
                f'{path} is not in a bag directory of its own ({bag} also holds '
                f'{", ".join(sorted(others))}); not writing metadata.yaml there'
            )
        if len(storage_files(bag)) > 1:
            raise BagError(
                f'{path} is one file of the split bag {bag}; repair the bag: '
                f'`positioner bag repair {bag}`'
            )
    else:
        raise BagError(f'no rosbag2 bag directory or storage file (.mcap, .db3) at {path}')
    topics: dict[tuple[str, str], StoredTopic] = {}
    stored: list[StoredFile] = []
    repairs: list[FileRepair] = []
    modes = set()
    for file in files:
        if STORAGE_SUFFIXES[file.suffix] == 'sqlite3':
            information, scan, original = _repair_sqlite3(file), None, None
        else:
            information, scan, original = _repair_mcap(file)
        file_topics, (file_entry,) = stored_parts(information)
        for topic in file_topics:
            key = (topic.name, topic.msgtype)
            known = topics.get(key)
            count = topic.message_count + (known.message_count if known else 0)
            topics[key] = (known or topic)._replace(message_count=count)
        stored.append(file_entry)
        modes.add(information['compression_mode'])
        damage = scan.damage if scan is not None else []
        repairs.append(
            FileRepair(
                file,
                information['message_count'],
                original is not None,
                sum(part.length for part in damage),
                len(damage),
                original,
            )
        )
    # 'message' if any file has its messages compressed: an empty file cannot tell.
    write_metadata(
        bag,
        bag_information(
            STORAGE_SUFFIXES[files[0].suffix], stored, list(topics.values()), max(modes)
        ),
    )
    return RepairReport(bag, tuple(repairs))


def _repair_sqlite3(file: Path) -> dict[str, Any]:
    """The information of a sqlite3 file: a closed one read only (a split bag's closed files stay
    as they are, byte for byte), one a kill left opened for writing, which replays its write-ahead
    log (every commit) or rolls back a transaction cut short, and gets its metadata stored."""
    killed = left_by_a_kill(file) or _in_wal_mode(file)
    try:
        connection = (
            sqlite3.connect(file)
            if killed
            else sqlite3.connect(f'{file.resolve().as_uri()}?mode=ro', uri=True)
        )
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
            if killed:
                connection.execute('PRAGMA journal_mode=DELETE')  # folds the log in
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
            count = sum(counts.values())
            information = bag_information(
                'sqlite3', [StoredFile(file.name, count, start_ns or 0, end_ns or 0)], topics, mode
            )
            if killed:
                store_sqlite3_metadata(connection, ROSBAG2_VERSION, to_yaml(information))
        finally:
            connection.close()
    except sqlite3.Error as err:
        raise BagError(f'{file} is not a readable sqlite3 database: {err}') from err
    return information


def _repair_mcap(file: Path) -> tuple[dict[str, Any], McapScan, Path | None]:
    scan = McapScan(file)
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    counts: dict[int, int] = {}
    start_ns, end_ns = 2**63 - 1, 0
    for item in scan.items():
        if isinstance(item, McapSchema):
            schemas.setdefault(item.id, item)
        elif isinstance(item, McapChannel):
            channels.setdefault(item.id, item)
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
        count = sum(topic.message_count for topic in topics)
        information = bag_information(
            'mcap', [StoredFile(file.name, count, start_ns, end_ns)], topics
        )
        return information, scan, None
    original = file.with_name(file.name + ORIGINAL_SUFFIX)
    if original.exists() or original.is_symlink():
        raise BagError(
            f'{original} exists already (the original an earlier repair kept?); not '
            'overwriting it: move it away first'
        )
    work = file.parent / REPAIR_DIRECTORY
    if work.exists():  # left by a repair that was itself interrupted
        for leftover in work.iterdir():
            remove_bag(leftover)
        work.rmdir()
    information = _rewrite_mcap(file, work / file.stem, schemas, scan.compression)
    # The original keeps its bytes under a new name before the repaired file takes its name: at
    # every moment each is on the disk under one name or the other.
    try:
        os.link(file, original)
    except OSError:  # a file system without hard links
        file.replace(original)
    (work / file.stem / file.name).replace(file)
    shutil.rmtree(work)
    return information, scan, original


def _rewrite_mcap(
    file: Path, bag: Path, schemas: dict[int, McapSchema], compression: str
) -> dict[str, Any]:
    """Write every message of ``file`` whose channel and schema were found into a new bag at
    ``bag``; its information."""
    writer = Rosbag2Writer(bag, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
    if compression:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    try:
        writer.open()
        connections: dict[int, Connection] = {}
        for item in McapScan(file).items():
            if (
                isinstance(item, McapChannel)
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
            elif isinstance(item, McapMessage) and item.channel_id in connections:
                writer.write(
                    connections[item.channel_id], item.log_time, item.data, item.publish_time
                )
        information = writer.information()
        writer.close()
    except (OSError, WriterError) as err:
        writer.abort()
        raise BagError(f'cannot write the repaired {file}: {err}') from err
    except BaseException:
        writer.abort()
        raise
    return information


def _type_hash(channel: McapChannel, schema: McapSchema) -> str:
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
