"""Rosbag2 bags written through rosbags, in the format Jazzy's ``ros2 bag record`` writes.

Every connection carries its type's full definition, so the bags open in ``ros2 bag``, Foxglove
and any rosbag2 reader without this workspace: the definitions come from rosbags' Jazzy type
store plus the interface packages (positioner_msgs) read from their installed share directories.

Through rosbags: the storage files (its MCAP and sqlite3 storage writers: records, chunks, indexes,
tables), the type definitions and RIHS01 hashes, the QoS serialisation. Around it, where rosbags
writes something rosbag2 Jazzy does not: metadata.yaml and the metadata stored inside the bag
(``ros_distro: jazzy``, not ``rosbags``), the MCAP channel key ``topic_type_hash`` and the message
``publish_time`` (the publisher's send time; rosbags repeats the log time), and what makes a
recording survive a kill: ``BagWriter.flush`` commits sqlite3 and closes the MCAP chunk (rosbags
commits and closes its last chunk only when the bag is closed). :func:`repair_bag` turns what a
killed recorder left into a complete bag, as ``ros2 bag reindex`` does.

``BagWriter`` is used from the thread that opened it; the live recorder feeds one from its
subscription callbacks through ``positioner_bringup.threaded_bag_writer.ThreadedBagWriter``.
"""
from __future__ import annotations

import os
import re
import shutil
import sqlite3
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, NamedTuple

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import ConnectionExtRosbag2, Nodetype
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import (Channel, McapWriter, decompress, deserialize_hiqq, deserialize_qqqi,
                                          deserialize_uint16, deserialize_uint64, read_bytes, read_exact, read_string,
                                          write_channel, write_record, write_string, write_uint16, write_uint32,
                                          write_uint64)
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.rosbag2.writer import zstd  # the zstd module rosbags compresses with
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from positioner_lab.errors import LabError

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator, Sequence
    from types import TracebackType

    from rosbags.interfaces import Connection, Qos
    from rosbags.interfaces.typing import Typesdict
    from rosbags.typesys.store import Typestore

# Metadata version of Jazzy's rosbag2 (offered QoS profiles as a YAML list).
ROSBAG2_VERSION = 9
# What rosbag2 writes as ros_distro (metadata.yaml, the MCAP metadata record, the sqlite3 schema
# table): the format and the type store are Jazzy's, whatever ROS_DISTRO the shell has.
ROS_DISTRO = 'jazzy'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}
# zstd for ``compress``. rosbags compresses whole MCAP chunks (STORAGE), so the file keeps its chunk
# index and every MCAP reader opens it, as after `ros2 bag record --storage-preset-profile zstd_fast`.
# Its sqlite3 storage cannot compress, so there each message is compressed (MESSAGE, as
# `--compression-mode message`), which keeps the database indexed; FILE would zstd the whole file.
COMPRESSION = {'mcap': CompressionMode.STORAGE, 'sqlite3': CompressionMode.MESSAGE}
INTERFACE_PACKAGES = ('positioner_msgs',)
# What a bag directory may hold before ``overwrite`` removes it: metadata and storage files
# (with the journal or write-ahead log a killed sqlite3 recording leaves).
BAG_FILE_SUFFIXES = ('.mcap', '.db3', '.db3-journal', '.db3-wal', '.db3-shm', '.zstd', '.tmp')
METADATA_FILE = 'metadata.yaml'
# Where repair_bag writes the repaired MCAP file before it replaces the damaged one (inside the bag).
REPAIR_DIRECTORY = '.repair'
MCAP_MAGIC = b'\x89MCAP0\r\n'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'
IDL_SEPARATOR = '=' * 80 + '\n'
# rosbags' IDL parser stops at preprocessor lines; a bag's IDL definition carries the included files itself.
IDL_INCLUDE = re.compile(r'^#include .*$', re.MULTILINE)


class BagError(LabError):
    """A bag cannot be written as asked; the message names the path, topic or type."""


class TopicStats(NamedTuple):
    """One topic's record: messages received, written to the bag, and dropped before reaching us.

    ``dropped`` counts gaps in the publisher's sequence numbers: messages it sent that never
    arrived (middleware history overflow, lost best-effort samples) while one publisher fed the topic.
    """

    topic: str
    msgtype: str
    received: int
    written: int
    dropped: int


def share_directory(package: str) -> Path:
    """The installed share directory of ``package`` (from the ament index)."""
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError as err:
        prefixes = os.environ.get('AMENT_PREFIX_PATH', '')
        raise BagError(f'interface package {package!r} is not installed in AMENT_PREFIX_PATH={prefixes!r}') from err


def interface_types(package: str, share_dir: Path) -> Typesdict:
    """The rosbags type definitions of one interface package's messages, services and actions.

    Messages come from ``msg/*.msg``. Services and actions come from the ``.idl`` files rosidl
    installs beside them, which name the parts as ROS does (``pkg/srv/Name_Request``,
    ``pkg/action/Name_Goal``); rosbags' .msg parser cannot name ``/srv/`` types.
    """
    types: Typesdict = {}
    try:
        for path in sorted((share_dir / 'msg').glob('*.msg')):
            types.update(get_types_from_msg(path.read_text(), f'{package}/msg/{path.stem}'))
        for kind in ('srv', 'action'):
            for path in sorted((share_dir / kind).glob('*.idl')):
                types.update(get_types_from_idl(read_idl(path)))
    except TypesysError as err:
        raise BagError(f'cannot parse the interfaces of {package!r} in {share_dir}: {err}') from err
    return types


def read_idl(path: Path) -> str:
    """An installed .idl file without its ``#include`` lines."""
    return IDL_INCLUDE.sub('', path.read_text())


def register_package(store: Typestore, package: str) -> None:
    """Add an installed interface package's types to ``store``."""
    try:
        store.register(interface_types(package, share_directory(package)))
    except TypesysError as err:
        raise BagError(f'the types of {package!r} clash with the type store: {err}') from err


def jazzy_typestore(packages: Iterable[str] = INTERFACE_PACKAGES) -> Typestore:
    """rosbags' ROS 2 Jazzy type store plus the installed interface ``packages``.

    Named explicitly: ``Stores.LATEST`` follows rosbags to later distributions.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    for package in packages:
        register_package(store, package)
    return store


def _is_bag_entry(entry: Path) -> bool:
    return entry.is_file() and (entry.name == METADATA_FILE or entry.suffix in BAG_FILE_SUFFIXES)


def remove_bag(path: Path) -> None:
    """Delete an existing bag, refusing anything that does not look like one."""
    entries = list(path.iterdir()) if path.is_dir() and not path.is_symlink() else None
    if entries is None or not all(_is_bag_entry(entry) for entry in entries):
        raise BagError(f'{path} is not a rosbag2 bag directory ({METADATA_FILE} and {", ".join(BAG_FILE_SUFFIXES)} '
                       'files only); not removing it')
    shutil.rmtree(path)


# --- metadata, as rosbag2 Jazzy writes it --------------------------------------------------------
class StoredTopic(NamedTuple):
    """One topic as a bag's metadata lists it; ``offered_qos_profiles`` in the version-9 form (a list of dicts)."""

    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: list[dict[str, Any]]
    type_description_hash: str
    message_count: int


def bag_information(storage: str, file_name: str, topics: Sequence[StoredTopic], start_ns: int, end_ns: int,
                    compression_mode: str = '') -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of one storage file, with the keys and values rosbag2 Jazzy writes.

    ``compression_mode`` is rosbag2's: '' (none, or MCAP chunk compression) or 'message' (zstd).
    """
    count = sum(topic.message_count for topic in topics)
    start_ns, duration_ns = (start_ns, max(0, end_ns - start_ns)) if count else (0, 0)
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': storage,
        'duration': {'nanoseconds': duration_ns},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': topic.name, 'type': topic.msgtype,
                                'serialization_format': topic.serialization_format,
                                'offered_qos_profiles': topic.offered_qos_profiles,
                                'type_description_hash': topic.type_description_hash},
             'message_count': topic.message_count}
            for topic in topics],
        'compression_format': 'zstd' if compression_mode else '',
        'compression_mode': compression_mode,
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start_ns},
                   'duration': {'nanoseconds': duration_ns}, 'message_count': count}],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }


def _yaml(data: Any) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


def write_metadata(bag: Path, information: dict[str, Any]) -> Path:
    """Write ``bag/metadata.yaml`` atomically (a reader never sees half of it)."""
    path = bag / METADATA_FILE
    temporary = path.with_suffix('.yaml.tmp')
    temporary.write_text(_yaml({'rosbag2_bagfile_information': information}), 'utf8')
    temporary.replace(path)
    return path


def _offered_qos(stored: str) -> list[dict[str, Any]]:
    """The offered QoS profiles as a storage file keeps them (a YAML string), in the version-9 form."""
    return dump_qos_v9(parse_qos(stored))


# --- storage files: rosbags' writers, plus what rosbag2 writes and they do not -------------------
class _McapStorage(McapWriter):
    """rosbags' MCAP storage, with rosbag2's channel metadata and publish time, and ``flush``.

    A chunk closes at 1 MiB (rosbags) or when flushed, whichever comes first. The header is on the
    disk from the start: a file killed at any moment is an MCAP file.
    """

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.bio.flush()

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """A channel with both keys rosbag2 Jazzy writes and reads: offered_qos_profiles, topic_type_hash."""
        metadata = BytesIO()
        for key, value in (('offered_qos_profiles', offered_qos_profiles), ('topic_type_hash', connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        ext = connection.ext
        assert isinstance(ext, ConnectionExtRosbag2)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic, ext.serialization_format,
                                     metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """One message record: log time ``timestamp``, publish time the publisher's send time if known."""
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        chunk = self.chunk
        chunk.message_start_time = min(timestamp, chunk.message_start_time)
        chunk.message_end_time = max(timestamp, chunk.message_end_time)
        chunk.msgs[connection.id].append((timestamp, chunk.bio.tell()))
        record = BytesIO()
        write_uint16(record, connection.id)
        write_uint32(record, 0)  # sequence: rosbag2 writes 0
        write_uint64(record, timestamp)
        write_uint64(record, timestamp if publish_time_ns is None else publish_time_ns)
        record.write(data)
        write_record(chunk.bio, 0x05, record)
        if chunk.bio.tell() > 2**20:
            self.close_chunk()

    def flush(self) -> None:
        """Close the pending chunk and hand the file to the disk: what was written survives a kill."""
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()
        os.fsync(self.bio.fileno())


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 storage, committing on ``flush`` into a write-ahead log (rosbag2's 'resilient' preset).

    A kill leaves the last commit whole: the log is replayed by the next writer that opens the
    database (:func:`repair_bag`). Closing folds the log back, leaving one .db3 file as rosbag2
    does. Jazzy's sqlite3 schema has no publish time.
    """

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.conn.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))
        self.conn.commit()
        self.conn.execute('PRAGMA journal_mode=WAL')
        self.conn.execute('PRAGMA synchronous=FULL')

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        super().write(connection, timestamp, data)

    def flush(self) -> None:
        self.conn.commit()

    def close(self, version: int, metadata: str) -> None:
        _store_sqlite3_metadata(self.conn, version, metadata)
        self.conn.execute('PRAGMA journal_mode=DELETE')
        self.conn.execute('PRAGMA optimize')
        self.conn.close()


def _store_sqlite3_metadata(connection: sqlite3.Connection, version: int, metadata: str) -> None:
    """The bag's metadata in its database (rosbag2 reads it from there), replacing any older copy; committed."""
    connection.execute('DELETE FROM metadata')
    connection.execute('INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)', (version, metadata))
    connection.commit()


class _Writer(Writer):
    """rosbags' bag writer on the storages above, closing with rosbag2's metadata (see :func:`bag_information`)."""

    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _Sqlite3Storage, StoragePlugin.MCAP: _McapStorage}

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """rosbags' ``write``, passing the publisher's send time on to the storage."""
        if self.storage is None or connection.id not in self.counts:
            raise WriterError(f'{self.path} is not open for writing {connection.topic}')
        if self.compression_mode == CompressionMode.MESSAGE:
            data = zstd.compress(data)
        self.storage.write(connection, timestamp, data, publish_time_ns)
        self.counts[connection.id] += 1
        self.min_timestamp = min(timestamp, self.min_timestamp)
        self.max_timestamp = max(timestamp, self.max_timestamp)

    def flush(self) -> None:
        if self.storage is not None:
            self.storage.flush()

    def information(self) -> dict[str, Any]:
        """What was written so far, as metadata.yaml states it."""
        assert self.storage is not None
        topics = [StoredTopic(c.topic, c.msgtype, c.ext.serialization_format, dump_qos_v9(c.ext.offered_qos_profiles),
                              c.digest, self.counts[c.id])
                  for c in self.connections if isinstance(c.ext, ConnectionExtRosbag2)]
        mode = 'message' if self.compression_mode == CompressionMode.MESSAGE else ''
        return bag_information(self.storage_plugin.name.lower(), self.storage.path.name, topics,
                               self.min_timestamp, self.max_timestamp, mode)

    def close(self) -> None:
        """Finalise the storage file with the bag's metadata inside, then write metadata.yaml."""
        information = self.information()
        storage, self.storage = self.storage, None
        assert storage is not None
        try:
            storage.close(self.version, _yaml(information))
        except BaseException:
            storage.abort()
            raise
        write_metadata(self.path, information)


class BagWriter:
    """A rosbag2 bag open for writing, one connection per topic, used from the thread that opened it.

    Closing always finalises the bag (MCAP summary, sqlite3 commit, metadata.yaml), also when an
    exception leaves the ``with`` block, so that whatever was written stays readable. (rosbags'
    own Writer discards the bag then.)
    """

    def __init__(self, path: Path | str, *, storage: str = 'mcap', compress: bool = False,
                 overwrite: bool = False, typestore: Typestore | None = None) -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f'unknown storage {storage!r}; expected one of {", ".join(STORAGES)}')
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagError(f'{self.path} exists already; not overwriting it unless told to (--overwrite)')
            remove_bag(self.path)
        self.storage = storage
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        self._writer = _Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=STORAGES[storage])
        if compress:
            self._writer.set_compression(COMPRESSION[storage], CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except (OSError, WriterError, sqlite3.Error) as err:
            raise BagError(f'cannot create bag {self.path}: {err}') from err
        self._connections: dict[str, Connection] = {}
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> None:
        """Open a connection for ``topic``; ``offered_qos`` are its publishers' profiles, for replay."""
        if topic in self._connections:
            raise BagError(f'topic {topic} is in {self.path} already as {self._connections[topic].msgtype}')
        self._know(msgtype)
        try:
            # Services as IDL: rosbags' readers cannot parse a .msg definition of a /srv/ type.
            msgdef = (self._idl_definition(msgtype) if msgtype.split('/')[1] == 'srv'
                      else self.typestore.generate_msgdef(msgtype, ros_version=2)[0])
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=self.typestore.hash_rihs01(msgtype),
                offered_qos_profiles=offered_qos)
        except (TypesysError, WriterError) as err:
            raise BagError(f'cannot add {topic} ({msgtype}) to {self.path}: {err}') from err

    def write(self, topic: str, data: bytes | memoryview, timestamp_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message, stamped with its receive time and, if known, its send time."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f'topic {topic} has no connection in {self.path}; add_topic first') from None
        self._writer.write(connection, timestamp_ns, data, publish_time_ns)

    def flush(self) -> None:
        """Make what was written so far survive a kill: commit (sqlite3), close the chunk and sync (MCAP)."""
        self._writer.flush()

    def count(self, topic: str) -> int:
        """Messages written on ``topic`` so far."""
        return self._writer.counts[self._connections[topic].id] if topic in self._connections else 0

    def close(self) -> None:
        """Finalise the bag; closing again does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
            except (OSError, WriterError, sqlite3.Error) as err:
                raise BagError(f'cannot finalise bag {self.path}: {err}') from err

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def _know(self, msgtype: str) -> None:
        """Make sure the type store defines ``msgtype``, registering its package on first sight."""
        parts = msgtype.split('/')
        if len(parts) != 3:
            raise BagError(f'type {msgtype!r} is not a ROS 2 type name (package/msg/Name)')
        if msgtype not in self.typestore.fielddefs:
            register_package(self.typestore, parts[0])
        if msgtype not in self.typestore.fielddefs:
            raise BagError(f'type {msgtype!r} is neither in the Jazzy type store nor among the '
                           f'.msg/.idl interfaces of {parts[0]!r}')

    def _nested_types(self, msgtype: str) -> Iterator[str]:
        """Every type ``msgtype`` contains, depth first, each once."""
        seen: set[str] = set()

        def walk(name: str) -> Iterator[str]:
            for _, (nodetype, args) in self.typestore.fielddefs[name][1]:
                # A named type is a string; base types are (name, size) tuples, also inside arrays.
                ref = args[0][1] if nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE) else args
                if isinstance(ref, str) and ref not in seen:
                    seen.add(ref)
                    yield ref
                    yield from walk(ref)

        return walk(msgtype)

    def _idl_definition(self, msgtype: str) -> str:
        """The ``ros2idl`` definition rosbag2 stores: the type's .idl file, then those of its fields' types."""
        package, kind, name = msgtype.split('/')
        interface = name.rsplit('_', 1)[0] if kind == 'srv' else name
        sections = [(package, kind, interface)] + [tuple(ref.split('/')) for ref in self._nested_types(msgtype)]
        texts = []
        for ref_package, ref_kind, ref_name in sections:
            path = share_directory(ref_package) / ref_kind / f'{ref_name}.idl'
            try:
                texts.append(f'{IDL_SEPARATOR}IDL: {ref_package}/{ref_kind}/{ref_name}\n{read_idl(path)}')
            except OSError as err:
                raise BagError(f'cannot read the definition of {msgtype!r}: {err}') from err
        return ''.join(texts)


# --- opening and repairing bags -----------------------------------------------------------------
class RepairReport(NamedTuple):
    """What :func:`repair_bag` did: the storage file, the messages it holds now, and what was cut."""

    bag: Path
    storage_file: Path
    message_count: int
    rewritten: bool  # MCAP cut short: written anew from its complete records
    bytes_dropped: int  # the tail after the last complete record (a chunk cut short by the kill)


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


_MCAP_HEADER, _MCAP_FOOTER, _MCAP_SCHEMA, _MCAP_CHANNEL, _MCAP_MESSAGE, _MCAP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06


def _mcap_record(file: BinaryIO) -> tuple[int, bytes] | None:
    """The next record (opcode, body), or None where the file ends or the record is cut short."""
    head = file.read(9)
    if len(head) < 9:
        return None
    length = deserialize_uint64(head[1:])[0]
    body = file.read(length)
    return (head[0], body) if len(body) == length else None


def _mcap_item(opcode: int, body: bytes) -> _McapSchema | _McapChannel | _McapMessage | None:
    """A schema, channel or message record parsed (the records repair needs); None for the others."""
    record = BytesIO(body)
    if opcode == _MCAP_MESSAGE:
        channel_id, _, log_time, publish_time = deserialize_hiqq(read_exact(record, 22))
        return _McapMessage(channel_id, log_time, publish_time, body[22:])
    if opcode == _MCAP_SCHEMA:
        schema_id = deserialize_uint16(read_exact(record, 2))[0]
        return _McapSchema(schema_id, read_string(record), read_string(record), read_bytes(record).decode())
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
    """The schemas, channels and messages of an MCAP file in file order, its chunks opened, up to its
    footer or the first record a kill cut short. After ``items()``: ``complete`` (the footer was
    reached), ``compression`` (of its chunks) and ``end_offset`` (where its last complete record ends)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.complete = False
        self.compression = ''
        self.end_offset = 0

    def items(self) -> Iterator[_McapSchema | _McapChannel | _McapMessage]:
        with self.path.open('rb') as file:
            if file.read(8) != MCAP_MAGIC or (record := _mcap_record(file)) is None or record[0] != _MCAP_HEADER:
                raise BagError(f'{self.path} is not an MCAP file (no MCAP magic and header)')
            self.end_offset = file.tell()
            while (record := _mcap_record(file)) is not None:
                opcode, body = record
                if opcode == _MCAP_FOOTER:
                    self.complete = True
                    return
                try:
                    items = [_mcap_item(*inner) for inner in self._chunk(body)] if opcode == _MCAP_CHUNK else [
                        _mcap_item(opcode, body)]
                except Exception:  # noqa: BLE001 - a damaged record raises anything from struct to zstd errors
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


def storage_files(bag: Path) -> list[Path]:
    """The storage files (.mcap, .db3) of the bag directory ``bag``."""
    return sorted(path for path in bag.iterdir() if path.is_file() and path.suffix in STORAGE_SUFFIXES)


def _left_by_a_kill(file: Path) -> bool:
    """An MCAP file without its footer, or a sqlite3 database beside its write-ahead log."""
    if file.suffix == '.db3':
        return file.with_name(f'{file.name}-wal').exists()
    with file.open('rb') as stream:
        size = stream.seek(0, os.SEEK_END)
        stream.seek(max(0, size - len(MCAP_MAGIC)))
        return size < 2 * len(MCAP_MAGIC) or stream.read() != MCAP_MAGIC


def open_reader(path: Path | str, default_typestore: Typestore | None = None) -> AnyReader:
    """rosbags' AnyReader (not opened yet) on the rosbag2 bag at ``path``: its directory or its storage file.

    Whatever the name: rosbags takes every path named ``*.bag`` for a ROS 1 bag, a rule rosbag2 does not
    have (and a ROS 1 bag cannot hold a ROS 2 cell). A bag a killed recorder left is refused with the
    command that completes it.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'no bag at {path}')
    files = storage_files(path) if path.is_dir() else [path]
    if path.is_dir() and not (path / METADATA_FILE).is_file():
        if files:
            raise BagError(f'{path} has no {METADATA_FILE}, as a recorder that was killed leaves it; '
                           f'`positioner bag repair {path}` completes it')
        raise BagError(f'{path} is not a rosbag2 bag: no {METADATA_FILE} and no .mcap or .db3 file')
    if not path.is_dir() and path.suffix not in STORAGE_SUFFIXES:
        raise BagError(f'{path} is neither a rosbag2 bag directory nor a storage file (.mcap, .db3)')
    if damaged := [file for file in files if _left_by_a_kill(file)]:
        raise BagError(f'{damaged[0]} was not closed (a recorder that was killed?); '
                       f'`positioner bag repair {path}` completes it')
    reader = AnyReader([path], default_typestore=default_typestore)
    if not reader.is2:  # the *.bag rule
        reader.is2, reader.readers = True, [Reader(path)]
    return reader


def repair_bag(path: Path | str) -> RepairReport:
    """Turn what a killed recorder left at ``path`` (the bag directory or its storage file) into a complete bag.

    As ``ros2 bag reindex``, metadata.yaml is written from what the storage file holds. A sqlite3
    database is opened for writing, which replays its write-ahead log (every commit) and folds it
    in. An MCAP file cut short is written anew from its complete records (everything up to the last
    chunk the recorder flushed), with summary and indexes, and then replaces the damaged file. A
    complete bag comes out as it was, with its metadata.yaml rebuilt. Nothing outside the bag is touched.
    """
    path = Path(path)
    if path.is_dir():
        bag, files = path, storage_files(path)
        if len(files) != 1:
            raise BagError(f'{bag} holds {len(files)} storage files (.mcap, .db3); repair takes a bag of one')
        file = files[0]
    elif path.is_file() and path.suffix in STORAGE_SUFFIXES:
        bag, file = path.parent, path
        if others := [entry.name for entry in bag.iterdir()
                      if entry != file and entry.name != REPAIR_DIRECTORY and not _is_bag_entry(entry)]:
            raise BagError(f'{file} is not in a bag directory of its own ({bag} also holds {", ".join(sorted(others))}); '
                           'not writing metadata.yaml there')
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
        connection = sqlite3.connect(file)  # replays the write-ahead log, or rolls back a transaction cut short
        try:
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {'topics', 'messages', 'metadata'} <= tables:
                raise BagError(f'{file} is not a rosbag2 sqlite3 database (tables: {", ".join(sorted(tables)) or "none"})')
            connection.execute('PRAGMA journal_mode=DELETE')  # folds the log into the database file
            counts = dict(connection.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id'))
            start_ns, end_ns = connection.execute('SELECT min(timestamp), max(timestamp) FROM messages').fetchone()
            topics = [StoredTopic(name, msgtype, serialization, _offered_qos(qos), type_hash, counts.get(topic_id, 0))
                      for topic_id, name, msgtype, serialization, qos, type_hash in connection.execute(
                          'SELECT id, name, type, serialization_format, offered_qos_profiles, type_description_hash '
                          'FROM topics ORDER BY id')]
            first = connection.execute('SELECT data FROM messages ORDER BY id LIMIT 1').fetchone()
            # Compressed per message (zstd frames) or plain CDR: the bag says so only in the metadata a kill lost.
            mode = 'message' if first is not None and bytes(first[0][:4]) == ZSTD_MAGIC else ''
            information = bag_information('sqlite3', file.name, topics, start_ns or 0, end_ns or 0, mode)
            _store_sqlite3_metadata(connection, ROSBAG2_VERSION, _yaml(information))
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
        topics = [StoredTopic(channel.topic, schemas[channel.schema_id].name, channel.encoding,
                              _offered_qos(channel.metadata.get('offered_qos_profiles', '')),
                              channel.metadata.get('topic_type_hash', ''), counts.get(channel.id, 0))
                  for channel in channels.values() if channel.schema_id in schemas]
        return bag_information('mcap', file.name, topics, start_ns, end_ns), False, 0
    dropped = file.stat().st_size - scan.end_offset
    work = file.parent / REPAIR_DIRECTORY
    if work.exists():  # left by a repair that was itself interrupted
        for leftover in work.iterdir():
            remove_bag(leftover)
        work.rmdir()
    writer = _Writer(work / file.stem, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
    if scan.compression:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    try:
        writer.open()
        connections: dict[int, Connection] = {}
        for item in _McapScan(file).items():
            if isinstance(item, _McapChannel) and item.id not in connections and item.schema_id in schemas:
                schema = schemas[item.schema_id]
                connections[item.id] = writer.add_connection(
                    item.topic, schema.name, msgdef=schema.data, rihs01=_type_hash(item, schema),
                    serialization_format=item.encoding,
                    offered_qos_profiles=parse_qos(item.metadata.get('offered_qos_profiles', '')))
            elif isinstance(item, _McapMessage) and item.channel_id in connections:
                writer.write(connections[item.channel_id], item.log_time, item.data, item.publish_time)
        information = writer.information()
        writer.close()
    except (OSError, WriterError) as err:
        writer.abort()
        raise BagError(f'cannot write the repaired {file}: {err}') from err
    (work / file.stem / file.name).replace(file)
    shutil.rmtree(work)
    return information, True, dropped


def _type_hash(channel: _McapChannel, schema: _McapSchema) -> str:
    """The channel's RIHS01 type hash: as stored (rosbag2 Jazzy, this recorder), else from the Jazzy type store."""
    if type_hash := channel.metadata.get('topic_type_hash'):
        return type_hash
    try:
        return jazzy_typestore().hash_rihs01(schema.name)
    except (BagError, TypesysError, KeyError) as err:
        raise BagError(f'{channel.topic} ({schema.name}) has no topic_type_hash and its type is not known here') from err


def format_stats(stats: Iterable[TopicStats]) -> str:
    """The counts as a table, one topic a line."""
    rows = [('topic', 'type', 'received', 'written', 'dropped')]
    rows += [(s.topic, s.msgtype, str(s.received), str(s.written), str(s.dropped)) for s in stats]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    return '\n'.join('  '.join(cell.ljust(width) if column < 2 else cell.rjust(width)
                               for column, (cell, width) in enumerate(zip(row, widths))).rstrip()
                     for row in rows)
