"""A bag's metadata as rosbag2 Jazzy writes it: ``rosbag2_bagfile_information``, metadata.yaml.

rosbags writes its own name as ``ros_distro``; these bags say ``jazzy``, in metadata.yaml and in
the copy stored inside the storage file, so that ``ros2 bag info`` reads them as its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import yaml
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path

__all__ = [
    'METADATA_FILE',
    'ROSBAG2_VERSION',
    'ROS_DISTRO',
    'StoredFile',
    'StoredTopic',
    'bag_information',
    'offered_qos',
    'stored_parts',
    'to_yaml',
    'write_metadata',
]

# Metadata version of Jazzy's rosbag2 (offered QoS profiles as a YAML list).
ROSBAG2_VERSION = 9
# What rosbag2 writes as ros_distro (metadata.yaml, the MCAP metadata record, the sqlite3 schema
# table): the format and the type store are Jazzy's, whatever ROS_DISTRO the shell has.
ROS_DISTRO = 'jazzy'
METADATA_FILE = 'metadata.yaml'


class StoredTopic(NamedTuple):
    """One topic as a bag's metadata lists it; ``offered_qos_profiles`` in the version-9 form (a
    list of dicts)."""

    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: list[dict[str, Any]]
    type_description_hash: str
    message_count: int


class StoredFile(NamedTuple):
    """One storage file as metadata.yaml lists it under ``files``: its name in the bag directory,
    its message count and the receive times of its first and last message."""

    name: str
    message_count: int
    start_ns: int
    end_ns: int


def _span(start_ns: int, end_ns: int, count: int) -> dict[str, Any]:
    """rosbag2's starting_time and duration; (0, 0) for no message (rosbags' empty bag)."""
    start_ns, duration_ns = (start_ns, max(0, end_ns - start_ns)) if count else (0, 0)
    return {
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'duration': {'nanoseconds': duration_ns},
    }


def bag_information(
    storage: str,
    files: Sequence[StoredFile],
    topics: Sequence[StoredTopic],
    compression_mode: str = '',
) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of the storage files ``files`` (in order: a split bag's
    ``<bag>_0``, ``<bag>_1``, ...), with the keys and values rosbag2 Jazzy writes.

    ``compression_mode`` is rosbag2's: '' (none, or MCAP chunk compression) or 'message' (zstd).
    """
    count = sum(topic.message_count for topic in topics)
    used = [file for file in files if file.message_count]
    span = _span(
        min((file.start_ns for file in used), default=0),
        max((file.end_ns for file in used), default=0),
        count,
    )
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': storage,
        'duration': span['duration'],
        'starting_time': span['starting_time'],
        'message_count': count,
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': topic.name,
                    'type': topic.msgtype,
                    'serialization_format': topic.serialization_format,
                    'offered_qos_profiles': topic.offered_qos_profiles,
                    'type_description_hash': topic.type_description_hash,
                },
                'message_count': topic.message_count,
            }
            for topic in topics
        ],
        'compression_format': 'zstd' if compression_mode else '',
        'compression_mode': compression_mode,
        'relative_file_paths': [file.name for file in files],
        'files': [
            {
                'path': file.name,
                **_span(file.start_ns, file.end_ns, file.message_count),
                'message_count': file.message_count,
            }
            for file in files
        ],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }


def stored_parts(information: dict[str, Any]) -> tuple[list[StoredTopic], list[StoredFile]]:
    """The topics and files of a ``rosbag2_bagfile_information`` :func:`bag_information` made."""
    topics = [
        StoredTopic(
            entry['topic_metadata']['name'],
            entry['topic_metadata']['type'],
            entry['topic_metadata']['serialization_format'],
            entry['topic_metadata']['offered_qos_profiles'],
            entry['topic_metadata']['type_description_hash'],
            entry['message_count'],
        )
        for entry in information['topics_with_message_count']
    ]
    files = [
        StoredFile(
            entry['path'],
            entry['message_count'],
            start := entry['starting_time']['nanoseconds_since_epoch'],
            start + entry['duration']['nanoseconds'],
        )
        for entry in information['files']
    ]
    return topics, files


def to_yaml(data: Any) -> str:
    """YAML in rosbag2's key order (as given), block style."""
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


def write_metadata(bag: Path, information: dict[str, Any]) -> Path:
    """Write ``bag/metadata.yaml`` atomically (a reader never sees half of it)."""
    path = bag / METADATA_FILE
    temporary = path.with_suffix('.yaml.tmp')
    temporary.write_text(to_yaml({'rosbag2_bagfile_information': information}), 'utf8')
    temporary.replace(path)
    return path


def offered_qos(stored: str) -> list[dict[str, Any]]:
    """The offered QoS profiles as a storage file keeps them (a YAML string), in the version-9
    form."""
    return dump_qos_v9(parse_qos(stored))
