"""What a rosbag2 bag directory holds: metadata.yaml and storage files, and nothing else.

``remove_bag`` deletes only what looks like a bag, so that ``--overwrite`` on a wrong path refuses
rather than deletes.
"""

from __future__ import annotations

import re
import shutil
from typing import TYPE_CHECKING

from positioner_bags.errors import BagError
from positioner_bags.metadata import METADATA_FILE

if TYPE_CHECKING:
    from pathlib import Path

__all__ = [
    'ORIGINAL_SUFFIX',
    'STORAGE_SUFFIXES',
    'is_bag_entry',
    'remove_bag',
    'storage_files',
]

STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}
# A damaged MCAP file that repair wrote anew, kept beside it under its name plus this suffix.
ORIGINAL_SUFFIX = '.orig'
# What a bag directory may hold before ``overwrite`` removes it: metadata and storage files
# (with the journal or write-ahead log a killed sqlite3 recording leaves, and what repair kept).
BAG_FILE_SUFFIXES = (
    '.mcap',
    '.db3',
    '.db3-journal',
    '.db3-wal',
    '.db3-shm',
    '.zstd',
    '.tmp',
    ORIGINAL_SUFFIX,
)


def is_bag_entry(entry: Path) -> bool:
    """``entry`` is a file a bag directory holds: its metadata or a storage file (or its log)."""
    return entry.is_file() and (entry.name == METADATA_FILE or entry.suffix in BAG_FILE_SUFFIXES)


def remove_bag(path: Path) -> None:
    """Delete an existing bag, refusing anything that does not look like one."""
    entries = list(path.iterdir()) if path.is_dir() and not path.is_symlink() else None
    if entries is None or not all(is_bag_entry(entry) for entry in entries):
        raise BagError(
            f'{path} is not a rosbag2 bag directory ({METADATA_FILE} and '
            f'{", ".join(BAG_FILE_SUFFIXES)} files only); not removing it'
        )
    shutil.rmtree(path)


def storage_files(bag: Path) -> list[Path]:
    """The storage files (.mcap, .db3) of the bag directory ``bag``; a split bag's in rosbag2's
    order, by their numbers (``<bag>_2`` before ``<bag>_10``)."""
    return sorted(
        (path for path in bag.iterdir() if path.is_file() and path.suffix in STORAGE_SUFFIXES),
        key=_file_order,
    )


def _file_order(file: Path) -> tuple[str, int, str]:
    """Sorts rosbag2's numbered storage files ``<bag>_<N>`` by N, other names by name."""
    if numbered := re.fullmatch(r'(.*)_(\d+)', file.stem):
        return numbered[1], int(numbered[2]), file.suffix
    return file.stem, -1, file.suffix
