"""Rosbag2 bags written through rosbags, in the format Jazzy's ``ros2 bag record`` writes.

Every connection carries its type's full definition, so the bags open in ``ros2 bag``, Foxglove
and any rosbag2 reader without this workspace: the definitions come from rosbags' Jazzy type
store plus the interface packages (positioner_msgs) read from their installed share directories.

``BagWriter`` is used from the thread that opened it. ``Recording`` takes serialized messages from
any thread (the subscription callbacks), hands them to its writer thread through an unbounded
queue, and counts per topic what arrived, what was written and what the publisher's sequence
numbers say was lost.
"""
from __future__ import annotations

import functools
import os
import queue
import re
import shutil
import threading
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from positioner_lab.errors import LabError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Iterator, Sequence
    from types import TracebackType

    from rosbags.interfaces import Connection, Qos
    from rosbags.interfaces.typing import Typesdict
    from rosbags.typesys.store import Typestore

# Metadata version of Jazzy's rosbag2 (offered QoS profiles as a YAML list).
ROSBAG2_VERSION = 9
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
# zstd for ``compress``. rosbags compresses whole MCAP chunks (STORAGE), so the file keeps its chunk
# index and every MCAP reader opens it, as after `ros2 bag record --storage-preset-profile zstd_fast`.
# Its sqlite3 storage cannot compress, so there each message is compressed (MESSAGE, as
# `--compression-mode message`), which keeps the database indexed; FILE would zstd the whole file.
COMPRESSION = {'mcap': CompressionMode.STORAGE, 'sqlite3': CompressionMode.MESSAGE}
INTERFACE_PACKAGES = ('positioner_msgs',)
# What a bag directory may hold before ``overwrite`` removes it: metadata and storage files.
BAG_FILE_SUFFIXES = ('.mcap', '.db3', '.db3-journal', '.zstd', '.tmp')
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


def _remove_bag(path: Path) -> None:
    """Delete an existing bag, refusing anything that does not look like one."""
    entries = list(path.iterdir()) if path.is_dir() and not path.is_symlink() else None
    if entries is None or not all(
            entry.is_file() and (entry.name == 'metadata.yaml' or entry.suffix in BAG_FILE_SUFFIXES)
            for entry in entries):
        raise BagError(f'{path} is not a rosbag2 bag directory (metadata.yaml and {", ".join(BAG_FILE_SUFFIXES)} '
                       'files only); not removing it')
    shutil.rmtree(path)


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
            _remove_bag(self.path)
        self.storage = storage
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=STORAGES[storage])
        if compress:
            self._writer.set_compression(COMPRESSION[storage], CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except (OSError, WriterError) as err:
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

    def write(self, topic: str, data: bytes | memoryview, timestamp_ns: int) -> None:
        """Append one CDR-serialized message, stamped with its receive time."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f'topic {topic} has no connection in {self.path}; add_topic first') from None
        self._writer.write(connection, timestamp_ns, data)

    def count(self, topic: str) -> int:
        """Messages written on ``topic`` so far."""
        return self._writer.counts[self._connections[topic].id] if topic in self._connections else 0

    def close(self) -> None:
        """Finalise the bag; closing again does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
            except (OSError, WriterError) as err:
                self._writer.abort()
                raise BagError(f'cannot finalise bag {self.path}: {err}') from err
            except BaseException:
                self._writer.abort()
                raise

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


@dataclass
class _TopicCount:
    """Running counts of one topic, updated by the thread that receives its messages."""

    msgtype: str
    received: int = 0
    dropped: int = 0
    last_sequence: int | None = None

    def receive(self, sequence: int | None) -> None:
        """Count one message; a sequence number beyond the next expected one means the ones between were lost."""
        self.received += 1
        if sequence is not None and self.last_sequence is not None and sequence > self.last_sequence + 1:
            self.dropped += sequence - self.last_sequence - 1
        self.last_sequence = sequence


class _Call(NamedTuple):
    """Work for the writer thread whose outcome the caller waits for."""

    future: Future
    function: Callable[[], Any]


class Recording:
    """A bag fed from any thread: messages queue (unbounded, so none is lost) to one writer thread.

    That thread owns the ``BagWriter`` from opening to closing (rosbags' sqlite3 storage works only
    in the thread that opened it); opening and ``add_topic`` wait for it and raise its errors.
    ``receive`` for one topic must come from one thread at a time (the subscription callbacks of
    a node in one callback group). ``close`` writes what is queued, then finalises the bag.
    """

    def __init__(self, path: Path | str, **writer_options: Any) -> None:
        self._queue: queue.SimpleQueue[_Call | tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._counts: dict[str, _TopicCount] = {}
        self._error: Exception | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name=f'bag writer {path}', daemon=True)
        self._thread.start()
        try:
            self.writer: BagWriter = self._call(BagWriter, path, **writer_options)
        except BaseException:
            self._queue.put(None)
            self._thread.join()
            raise

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> None:
        """Open ``topic`` in the bag; call before its first message."""
        self._call(self.writer.add_topic, topic, msgtype, offered_qos)
        self._counts[topic] = _TopicCount(msgtype)

    def receive(self, topic: str, data: bytes, timestamp_ns: int, sequence: int | None = None) -> None:
        """Queue one serialized message received at ``timestamp_ns``.

        ``sequence`` is the publisher's sequence number, or None when it cannot be attributed to
        one publisher (several publish on the topic, or the middleware does not say).
        """
        self._counts[topic].receive(sequence)
        self._queue.put((topic, data, timestamp_ns))

    @property
    def received(self) -> int:
        """Messages received on all topics."""
        return sum(count.received for count in self._counts.values())

    def stats(self) -> tuple[TopicStats, ...]:
        """Counts per topic, in the order the topics were added."""
        return tuple(TopicStats(topic, count.msgtype, count.received, self.writer.count(topic), count.dropped)
                     for topic, count in self._counts.items())

    def close(self) -> tuple[TopicStats, ...]:
        """Write what is queued, finalise the bag and return the counts; closing again only returns them."""
        if not self._closed:
            self._closed = True
            try:
                self._call(self.writer.close)
            finally:
                self._queue.put(None)
                self._thread.join()
            if self._error is not None:
                written = sum(stats.written for stats in self.stats())
                raise BagError(f'writing {self.writer.path} failed after {written} of {self.received} '
                               f'messages: {self._error}') from self._error
        return self.stats()

    def _call(self, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``function`` on the writer thread, after everything queued before, and return its result."""
        future: Future = Future()
        self._queue.put(_Call(future, functools.partial(function, *args, **kwargs)))
        return future.result()

    def _serve(self) -> None:
        while (item := self._queue.get()) is not None:
            if isinstance(item, _Call):
                try:
                    item.future.set_result(item.function())
                except BaseException as err:  # noqa: BLE001 - raised again in the waiting caller
                    item.future.set_exception(err)
            elif self._error is None:
                try:
                    self.writer.write(*item)
                except Exception as err:  # noqa: BLE001 - kept for close(); the queue must keep draining
                    self._error = err


def format_stats(stats: Iterable[TopicStats]) -> str:
    """The counts as a table, one topic a line."""
    rows = [('topic', 'type', 'received', 'written', 'dropped')]
    rows += [(s.topic, s.msgtype, str(s.received), str(s.written), str(s.dropped)) for s in stats]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    return '\n'.join('  '.join(cell.ljust(width) if column < 2 else cell.rjust(width)
                               for column, (cell, width) in enumerate(zip(row, widths))).rstrip()
                     for row in rows)
