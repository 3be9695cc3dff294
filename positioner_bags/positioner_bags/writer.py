"""``BagWriter``: a rosbag2 bag open for writing, one connection per topic.

Used from the thread that opened it (rosbags' sqlite3 storage works only there); a recorder that
receives on several threads feeds one through
:class:`positioner_bags.threaded_writer.ThreadedBagWriter`.
"""

from __future__ import annotations

import contextlib
import math
import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.rosbag2 import CompressionFormat, WriterError
from rosbags.typesys import TypesysError

from positioner_bags.directory import remove_bag
from positioner_bags.errors import BagError
from positioner_bags.metadata import ROSBAG2_VERSION
from positioner_bags.storage import COMPRESSION, STORAGES, Rosbag2Writer
from positioner_bags.typestore import definition, ensure_type, jazzy_typestore

if TYPE_CHECKING:
    from collections.abc import Sequence
    from types import TracebackType

    from rosbags.interfaces import Connection, Qos
    from rosbags.typesys.store import Typestore

__all__ = ['BagWriter']


class BagWriter:
    """A rosbag2 bag open for writing, one connection per topic, used from the thread that opened
    it.

    Closing always finalises the bag (MCAP summary, sqlite3 commit, metadata.yaml), also when an
    exception leaves the ``with`` block, so that whatever was written stays readable. (rosbags' own
    Writer discards the bag then.) ``max_file_duration_s`` and ``max_file_bytes`` (0: no limit)
    split the bag into rosbag2's numbered storage files, ``<bag>_0.mcap``, ``<bag>_1.mcap``, ...
    (see :class:`positioner_bags.storage.Rosbag2Writer`).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        storage: str = 'mcap',
        compress: bool = False,
        overwrite: bool = False,
        typestore: Typestore | None = None,
        max_file_duration_s: float = 0.0,
        max_file_bytes: int = 0,
    ) -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f'unknown storage {storage!r}; expected one of {", ".join(STORAGES)}')
        if (
            not (math.isfinite(max_file_duration_s) and max_file_duration_s >= 0)
            or max_file_bytes < 0
        ):
            raise BagError(
                f'the limits of a storage file must be 0 (none) or positive, not '
                f'{max_file_duration_s} s and {max_file_bytes} bytes'
            )
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagError(
                    f'{self.path} exists already; not overwriting it unless told to (--overwrite)'
                )
            remove_bag(self.path)
        self.storage = storage
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        self._writer = Rosbag2Writer(
            self.path,
            version=ROSBAG2_VERSION,
            storage_plugin=STORAGES[storage],
            max_file_duration_ns=round(max_file_duration_s * 1e9),
            max_file_bytes=max_file_bytes,
        )
        if compress:
            self._writer.set_compression(COMPRESSION[storage], CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except (OSError, WriterError, sqlite3.Error) as err:
            raise BagError(f'cannot create bag {self.path}: {err}') from err
        self._connections: dict[str, Connection] = {}
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> None:
        """Open a connection for ``topic``; ``offered_qos`` are its publishers' profiles, for
        replay."""
        if topic in self._connections:
            raise BagError(
                f'topic {topic} is in {self.path} already as {self._connections[topic].msgtype}'
            )
        ensure_type(self.typestore, msgtype)
        try:
            self._connections[topic] = self._writer.add_connection(
                topic,
                msgtype,
                msgdef=definition(self.typestore, msgtype),
                rihs01=self.typestore.hash_rihs01(msgtype),
                offered_qos_profiles=offered_qos,
            )
        except (TypesysError, WriterError, OSError) as err:
            raise BagError(f'cannot add {topic} ({msgtype}) to {self.path}: {err}') from err

    def write(
        self,
        topic: str,
        data: bytes | memoryview,
        timestamp_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one CDR-serialized message, stamped with its receive time and, if known, its send
        time."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(
                f'topic {topic} has no connection in {self.path}; add_topic first'
            ) from None
        self._writer.write(connection, timestamp_ns, data, publish_time_ns)

    def flush(self) -> None:
        """Make what was written so far survive a kill: commit (sqlite3), close the chunk and sync
        (MCAP)."""
        self._writer.flush()

    def count(self, topic: str) -> int:
        """Messages written on ``topic`` so far."""
        if topic not in self._connections:
            return 0
        return self._writer.counts[self._connections[topic].id]

    def close(self) -> None:
        """Finalise the bag; closing again does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
            except (OSError, WriterError, sqlite3.Error) as err:
                raise BagError(f'cannot finalise bag {self.path}: {err}') from err

    def abort(self) -> None:
        """Close the storage file as it is, without index or metadata.yaml, as a kill leaves it
        (:func:`positioner_bags.repair.repair_bag` completes it); closing again does nothing."""
        if not self._closed:
            self._closed = True
            # On a full disk the last buffered bytes fail again: what was flushed is on the disk.
            with contextlib.suppress(OSError, sqlite3.Error):
                self._writer.abort()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
