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
    'StoredTopic',
    'bag_information',
    'offered_qos',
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


def bag_information(
    storage: str,
    file_name: str,
    topics: Sequence[StoredTopic],
    start_ns: int,
    end_ns: int,
    compression_mode: str = '',
) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of one storage file, with the keys and values rosbag2 Jazzy
    writes.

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
        'relative_file_paths': [file_name],
        'files': [
            {
                'path': file_name,
                'starting_time': {'nanoseconds_since_epoch': start_ns},
                'duration': {'nanoseconds': duration_ns},
                'message_count': count,
            }
        ],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }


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
