"""The storage files: rosbags' MCAP and sqlite3 writers, plus what rosbag2 Jazzy writes and they do
not.

Through rosbags: records, chunks, indexes and tables, the RIHS01 hashes, the QoS serialisation.
Added here: the MCAP channel key ``topic_type_hash`` and the message ``publish_time`` (the
publisher's send time; rosbags repeats the log time), the metadata stored inside the bag, and
``flush``, which makes a recording survive a kill: it commits sqlite3 and closes the MCAP chunk
(rosbags commits and closes its last chunk only when the bag is closed), and the split of a bag
into numbered storage files (rosbags writes one file a bag).
"""

from __future__ import annotations

import os
import zlib
from io import BytesIO
from typing import TYPE_CHECKING, Any, NamedTuple

from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import (
    Channel,
    McapWriter,
    write_channel,
    write_record,
    write_schema,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.rosbag2.writer import zstd  # the zstd module rosbags compresses with

from positioner_bags.metadata import (
    ROS_DISTRO,
    StoredFile,
    StoredTopic,
    bag_information,
    to_yaml,
    write_metadata,
)

if TYPE_CHECKING:
    import sqlite3
    from pathlib import Path
    from typing import Literal

    from rosbags.interfaces import Connection

__all__ = ['COMPRESSION', 'STORAGES', 'Rosbag2Writer', 'store_sqlite3_metadata']

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
# zstd for ``compress``. rosbags compresses whole MCAP chunks (STORAGE), so the file keeps its
# chunk index and every MCAP reader opens it, as after `ros2 bag record
# --storage-preset-profile zstd_fast`. Its sqlite3 storage cannot compress, so there each message
# is compressed (MESSAGE, as `--compression-mode message`), which keeps the database indexed;
# FILE would zstd the whole file.
COMPRESSION = {'mcap': CompressionMode.STORAGE, 'sqlite3': CompressionMode.MESSAGE}
# Where a chunk record holds the CRC of its records: after its opcode and length (9 bytes), its
# start and end times and its records' size (24).
CHUNK_CRC_OFFSET = 9 + 24


class _StorageName(NamedTuple):
    """The bag directory as rosbags' storages take it, with the name of the file to write there.

    rosbags' storages write ``path / f'{path.name}.mcap'`` (or ``.db3``): one file a bag, named as
    the bag. A split bag's files are rosbag2's ``<bag>_0``, ``<bag>_1``, ...: this stands in for
    ``path`` with that name, the directory kept.
    """

    directory: Path
    name: str

    def __truediv__(self, file_name: str) -> Path:
        return self.directory / file_name


class _McapStorage(McapWriter):
    """rosbags' MCAP storage, with rosbag2's channel metadata and publish time, ``flush``, and what
    lets a damaged file lose only its damaged chunks.

    A chunk closes at 1 MiB (rosbags) or when flushed, whichever comes first. The header is on the
    disk from the start: a file killed at any moment is an MCAP file. Each chunk carries the CRC-32
    of its records (rosbags writes 0, "no CRC"), so that a reader or
    :func:`positioner_bags.repair.repair_bag` tells a damaged chunk from an intact one. Schemas and
    channels are written twice, before the chunk that uses them and inside it (rosbags: inside
    only), so that a damaged first chunk does not take with it every later message of its
    channels.
    """

    def __init__(self, path: Path | _StorageName, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.bio.flush()
        self.offered_qos: dict[int, str] = {}

    def size_bytes(self) -> int:
        """The file's size once the pending chunk is written (uncompressed: an upper bound)."""
        return self.bio.tell() + self.chunk.bio.tell()

    def add_msgtype(self, connection: Connection) -> None:
        super().add_msgtype(connection)
        write_schema(self.bio, self.schemas[-1])

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """A channel with both keys rosbag2 Jazzy writes and reads: offered_qos_profiles,
        topic_type_hash."""
        metadata = BytesIO()
        for key, value in (
            ('offered_qos_profiles', offered_qos_profiles),
            ('topic_type_hash', connection.digest),
        ):
            write_string(metadata, key)
            write_string(metadata, value)
        ext = connection.ext
        assert isinstance(ext, ConnectionExtRosbag2)
        self.offered_qos[connection.id] = offered_qos_profiles
        self.channels.append(
            Channel(
                connection.id,
                connection.msgtype,
                connection.topic,
                ext.serialization_format,
                metadata.getvalue(),
            )
        )
        self.channel_stats[connection.id] = 0
        write_channel(self.bio, self.channels[-1], self.schemas)
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def write(
        self,
        connection: Connection,
        timestamp: int,
        data: bytes | memoryview,
        publish_time_ns: int | None = None,
    ) -> None:
        """One message record: log time ``timestamp``, publish time the publisher's send time if
        known."""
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

    def close_chunk(self) -> None:
        """rosbags' chunk, with the CRC-32 of its records in place of its 0."""
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        self.bio.seek(start + CHUNK_CRC_OFFSET)
        write_uint32(self.bio, crc)
        self.bio.seek(end)

    def flush(self) -> None:
        """Close the pending chunk and hand the file to the disk: what was written survives a
        kill."""
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()
        os.fsync(self.bio.fileno())


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 storage, committing on ``flush`` into a write-ahead log (rosbag2's
    'resilient' preset).

    A kill leaves the last commit whole: the log is replayed by the next writer that opens the
    database (:func:`positioner_bags.repair.repair_bag`). Closing folds the log back, leaving one
    .db3 file as rosbag2 does. Jazzy's sqlite3 schema has no publish time.
    """

    def __init__(self, path: Path | _StorageName, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.conn.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))
        self.conn.commit()
        self.conn.execute('PRAGMA journal_mode=WAL')
        self.conn.execute('PRAGMA synchronous=FULL')
        self.offered_qos: dict[int, str] = {}
        self._committed_bytes = self._file_bytes()
        self._pending_bytes = 0

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        self.offered_qos[connection.id] = offered_qos_profiles
        super().add_connection(connection, offered_qos_profiles)

    def _file_bytes(self) -> int:
        """The database's size once its write-ahead log is folded in (the log file itself is
        reused, not shrunk, so its size on the disk tells little)."""
        ((pages,),) = self.conn.execute('PRAGMA page_count')
        ((page_size,),) = self.conn.execute('PRAGMA page_size')
        return pages * page_size

    def size_bytes(self) -> int:
        """The database's size at the last commit plus the messages written since (asking
        sqlite3 at every message would cost more than it tells)."""
        return self._committed_bytes + self._pending_bytes

    def write(
        self,
        connection: Connection,
        timestamp: int,
        data: bytes | memoryview,
        publish_time_ns: int | None = None,
    ) -> None:
        super().write(connection, timestamp, data)
        self._pending_bytes += len(data)

    def flush(self) -> None:
        self.conn.commit()
        self._committed_bytes, self._pending_bytes = self._file_bytes(), 0

    def close(self, version: int, metadata: str) -> None:
        store_sqlite3_metadata(self.conn, version, metadata)
        self.conn.execute('PRAGMA journal_mode=DELETE')
        self.conn.execute('PRAGMA optimize')
        self.conn.close()


def store_sqlite3_metadata(connection: sqlite3.Connection, version: int, metadata: str) -> None:
    """The bag's metadata in its database (rosbag2 reads it from there), replacing any older copy;
    committed."""
    connection.execute('DELETE FROM metadata')
    connection.execute(
        'INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)', (version, metadata)
    )
    connection.commit()


class Rosbag2Writer(Writer):
    """rosbags' bag writer on the storages above, closing with rosbag2's metadata (see
    :func:`positioner_bags.metadata.bag_information`), and splitting the bag as rosbag2's
    ``--max-bag-duration`` and ``--max-bag-size`` do.

    With a limit (``max_file_duration_ns``, ``max_file_bytes``; 0 = none) the storage files are
    numbered as rosbag2 numbers them, ``<bag>_0``, ``<bag>_1``, ...: a message that finds the open
    file at a limit (its receive time that long after the file's first message, or the file that
    large) goes into a new file, after the open one was closed complete (summary, index, its own
    metadata inside), so that each closed file reads on its own and a kill leaves only the last
    one to repair. metadata.yaml, written at close, lists every file. Without a limit the bag is
    one file named as the bag, as rosbags names it.
    """

    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _Sqlite3Storage, StoragePlugin.MCAP: _McapStorage}

    def __init__(
        self,
        path: Path,
        *,
        version: Literal[8, 9],
        storage_plugin: StoragePlugin,
        max_file_duration_ns: int = 0,
        max_file_bytes: int = 0,
    ) -> None:
        super().__init__(path, version=version, storage_plugin=storage_plugin)
        self.max_file_duration_ns = max_file_duration_ns
        self.max_file_bytes = max_file_bytes
        self.closed_files: list[StoredFile] = []
        self._file_counts: dict[int, int] = {}
        self._file_messages = 0
        self._file_start_ns, self._file_end_ns = 2**63 - 1, 0

    @property
    def numbered(self) -> bool:
        """Whether the storage files are rosbag2's numbered ones (a limit was given)."""
        return bool(self.max_file_duration_ns or self.max_file_bytes)

    def open(self) -> None:
        """Create the bag directory and its first storage file."""
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise WriterError(f'{self.path} exists already, not overwriting.') from None
        self.storage = self._open_storage()

    def _open_storage(self) -> _McapStorage | _Sqlite3Storage:
        name = f'{self.path.name}_{len(self.closed_files)}' if self.numbered else self.path.name
        plugin = self.STORAGE_PLUGINS[self.storage_plugin]
        return plugin(_StorageName(self.path, name), self.compression_mode)

    def add_connection(self, topic: str, msgtype: str, **kwargs: Any) -> Connection:
        """rosbags' ``add_connection``; the connection counts from the open file on."""
        connection = super().add_connection(topic, msgtype, **kwargs)
        self._file_counts[connection.id] = 0
        return connection

    def write(
        self,
        connection: Connection,
        timestamp: int,
        data: bytes | memoryview,
        publish_time_ns: int | None = None,
    ) -> None:
        """rosbags' ``write``, passing the publisher's send time on to the storage; in a new file
        when the open one is at a limit."""
        if self.storage is None or connection.id not in self.counts:
            raise WriterError(f'{self.path} is not open for writing {connection.topic}')
        if self._at_limit(timestamp):
            self.split()
        if self.compression_mode == CompressionMode.MESSAGE:
            data = zstd.compress(data)
        self.storage.write(connection, timestamp, data, publish_time_ns)
        self.counts[connection.id] += 1
        self._file_counts[connection.id] += 1
        self._file_messages += 1
        self.min_timestamp = min(timestamp, self.min_timestamp)
        self.max_timestamp = max(timestamp, self.max_timestamp)
        self._file_start_ns = min(timestamp, self._file_start_ns)
        self._file_end_ns = max(timestamp, self._file_end_ns)

    def _at_limit(self, timestamp: int) -> bool:
        """The open file holds messages and reached a limit: ``timestamp`` goes into the next."""
        assert self.storage is not None
        if not self._file_messages:
            return False
        duration_ns = timestamp - self._file_start_ns
        return bool(
            self.max_file_duration_ns and duration_ns >= self.max_file_duration_ns
        ) or bool(self.max_file_bytes and self.storage.size_bytes() >= self.max_file_bytes)

    def split(self) -> None:
        """Close the open storage file complete and go on in the next, with every connection."""
        assert self.storage is not None
        closed = self.storage
        self._close_storage()
        self.storage = storage = self._open_storage()
        types: set[str] = set()
        for connection in self.connections:
            if connection.msgtype not in types:
                types.add(connection.msgtype)
                storage.add_msgtype(connection)
            storage.add_connection(connection, closed.offered_qos[connection.id])
        self._file_counts = dict.fromkeys(self._file_counts, 0)
        self._file_messages = 0
        self._file_start_ns, self._file_end_ns = 2**63 - 1, 0

    def flush(self) -> None:
        if self.storage is not None:
            self.storage.flush()

    def _topics(self, counts: dict[int, int]) -> list[StoredTopic]:
        return [
            StoredTopic(
                c.topic,
                c.msgtype,
                c.ext.serialization_format,
                dump_qos_v9(c.ext.offered_qos_profiles),
                c.digest,
                counts[c.id],
            )
            for c in self.connections
            if isinstance(c.ext, ConnectionExtRosbag2)
        ]

    def _open_file(self) -> StoredFile:
        assert self.storage is not None
        return StoredFile(
            self.storage.path.name,
            self._file_messages,
            self._file_start_ns,
            self._file_end_ns,
        )

    @property
    def _compression(self) -> str:
        return 'message' if self.compression_mode == CompressionMode.MESSAGE else ''

    def information(self) -> dict[str, Any]:
        """What was written so far, every file, as metadata.yaml states it."""
        return bag_information(
            self.storage_plugin.name.lower(),
            [*self.closed_files, self._open_file()],
            self._topics(self.counts),
            self._compression,
        )

    def _close_storage(self) -> None:
        """Finalise the open storage file with its own metadata inside: it reads on its own."""
        file = self._open_file()
        information = bag_information(
            self.storage_plugin.name.lower(),
            [file],
            self._topics(self._file_counts),
            self._compression,
        )
        storage, self.storage = self.storage, None
        assert storage is not None
        try:
            storage.close(self.version, to_yaml(information))
        except BaseException:
            storage.abort()
            raise
        self.closed_files.append(file)

    def close(self) -> None:
        """Finalise the open storage file, then write metadata.yaml listing every file."""
        information = self.information()
        self._close_storage()
        write_metadata(self.path, information)
