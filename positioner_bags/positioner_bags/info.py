"""What ``ros2 bag info`` tells of a bag, as data: :func:`bag_info`. No ROS, nothing written.

The facts come from the bag's metadata.yaml (through rosbags' reader, which checks that every file
it lists is there), or from the storage file's own metadata when a storage file is named. The
bag is opened as every reader here opens it (:func:`positioner_bags.reader.read_bag`), so a bag a
killed recorder left is refused with the command that completes it, and ``info`` never writes to
the user's bag (not even a sqlite3 log replay: repair does that, when asked).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.reader import DirectoryReader

from positioner_bags.directory import STORAGE_SUFFIXES
from positioner_bags.errors import BagError
from positioner_bags.reader import read_bag

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

__all__ = ['BagInfo', 'FileInfo', 'TopicInfo', 'bag_info']


class TopicInfo(NamedTuple):
    """One topic of a bag; ``offered_qos_profiles`` as metadata.yaml version 9 lists them (dicts),
    the profiles its publishers offered when it was recorded, which a replay offers again."""

    name: str
    msgtype: str
    message_count: int
    rate_hz: float | None  # message_count over the bag's duration; None for a bag of one instant
    serialization_format: str
    offered_qos_profiles: list[dict[str, Any]]


class FileInfo(NamedTuple):
    """One storage file; its count and times as the metadata lists them (None where it does not:
    a storage file opened on its own)."""

    path: Path
    size_bytes: int
    message_count: int | None
    start_ns: int | None
    duration_ns: int | None


class BagInfo(NamedTuple):
    """A bag as ``ros2 bag info`` prints it. Times are the messages' receive (log) times, ns since
    the epoch; ``end_ns`` is the last message's (``start_ns + duration_ns``)."""

    path: Path
    storage: str  # 'mcap' | 'sqlite3'
    files: tuple[FileInfo, ...]
    start_ns: int
    duration_ns: int
    message_count: int
    topics: tuple[TopicInfo, ...]
    compression_format: str  # '' or 'zstd'
    compression_mode: str  # '' or 'message' (sqlite3); MCAP chunk compression is inside the file
    ros_distro: str

    @property
    def size_bytes(self) -> int:
        """The bag's size: its storage files' (metadata.yaml left out, as ``ros2 bag info``)."""
        return sum(file.size_bytes for file in self.files)

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.duration_ns

    @property
    def duration_s(self) -> float:
        return self.duration_ns * 1e-9


def bag_info(path: Path | str) -> BagInfo:
    """The facts of the bag at ``path`` (its directory or a storage file).

    BagError, naming the path and never what it holds, if it is no readable bag or its metadata
    disagrees with itself.
    """
    path = Path(path)
    with read_bag(path) as reader:
        return _info(path, reader)


def _info(path: Path, reader: AnyReader) -> BagInfo:
    (bag,) = reader.readers  # one path in, one reader out
    storage = bag.storage
    if isinstance(storage, DirectoryReader):
        listed = {Path(entry['path']).name: entry for entry in storage.files}
        paths = [reader_of_file.path for reader_of_file in storage.storages]
    else:
        listed, paths = {}, [path]
    files = tuple(_file_info(file, listed.get(file.name)) for file in paths)
    count = reader.message_count
    # rosbags' end_time is one past the last message (an empty bag: start 2**63 - 1, end 0).
    start_ns, duration_ns = (
        (reader.start_time, reader.end_time - 1 - reader.start_time) if count else (0, 0)
    )
    topics = tuple(
        TopicInfo(
            connection.topic,
            connection.msgtype,
            connection.msgcount,
            connection.msgcount / (duration_ns * 1e-9) if duration_ns > 0 else None,
            connection.ext.serialization_format,
            dump_qos_v9(connection.ext.offered_qos_profiles),
        )
        for connection in reader.connections
        if isinstance(connection.ext, ConnectionExtRosbag2)
    )
    _check_consistent(path, count, topics, files)
    return BagInfo(
        path,
        STORAGE_SUFFIXES[paths[0].suffix],
        files,
        start_ns,
        duration_ns,
        count,
        topics,
        bag.compression_format or '',
        bag.compression_mode or '',
        bag.ros_distro or '',
    )


def _file_info(file: Path, listed: dict[str, Any] | None) -> FileInfo:
    try:
        size_bytes = file.stat().st_size
    except OSError as err:
        raise BagError(f'{file}: cannot read it: {err.strerror}') from None
    if listed is None:
        return FileInfo(file, size_bytes, None, None, None)
    try:
        return FileInfo(
            file,
            size_bytes,
            int(listed['message_count']),
            int(listed['starting_time']['nanoseconds_since_epoch']),
            int(listed['duration']['nanoseconds']),
        )
    except (KeyError, TypeError, ValueError):
        raise BagError(
            f'{file.parent}: the metadata.yaml entry of {file.name} is malformed'
        ) from None


def _check_consistent(
    path: Path, count: int, topics: tuple[TopicInfo, ...], files: tuple[FileInfo, ...]
) -> None:
    """The counts metadata.yaml gives must add up: per topic, and per file where it lists files
    (a bag whose metadata a hand or a tool edited would otherwise be reported as it claims)."""
    per_topic = sum(topic.message_count for topic in topics)
    per_file = [file.message_count for file in files if file.message_count is not None]
    if per_topic != count or (per_file and sum(per_file) != count):
        raise BagError(
            f'{path}: its metadata disagrees with itself ({count} messages, {per_topic} over its '
            f'topics' + (f', {sum(per_file)} over its files' if per_file else '') + '); '
            f'`positioner bag repair {path}` rebuilds metadata.yaml from the storage files'
        )
