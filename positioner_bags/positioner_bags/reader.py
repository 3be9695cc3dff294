"""Opening a rosbag2 bag for reading: rosbags' AnyReader on a bag directory or storage file.

rosbags follows the lengths and offsets an MCAP file holds without checking them against the file
(a crafted length is a MemoryError), and decompresses a chunk to whatever size its frame gives. So
an MCAP file is walked first (:func:`positioner_bags.mcap_scan.check_structure`: record heads and
the index rosbags follows), and rosbags' chunk decompression is bounded by the size each chunk
declares.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, storage_mcap

from positioner_bags.directory import STORAGE_SUFFIXES, storage_files
from positioner_bags.errors import BagError
from positioner_bags.mcap_scan import bounded_decompress, check_structure
from positioner_bags.metadata import METADATA_FILE
from positioner_bags.repair import left_by_a_kill

if TYPE_CHECKING:
    from collections.abc import Iterator

    from rosbags.typesys.store import Typestore

__all__ = ['open_reader', 'read_bag']

# rosbags' table of chunk decompressors, called with the chunk's data and the size it declares.
for _compression in ('zstd', 'lz4'):
    storage_mcap.DECOMPRESSORS[_compression] = lambda data, size, compression=_compression: (
        bounded_decompress(data, compression, size)
    )


def open_reader(path: Path | str, default_typestore: Typestore | None = None) -> AnyReader:
    """rosbags' AnyReader (not opened yet) on the rosbag2 bag at ``path``: its directory or its
    storage file.

    Whatever the name: rosbags takes every path named ``*.bag`` for a ROS 1 bag, a rule rosbag2
    does not have (and a ROS 1 bag cannot hold a ROS 2 cell). A bag a killed recorder left is
    refused with the command that completes it, an MCAP file whose records or index do not fit
    in it with the command that keeps its intact parts.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'no bag at {path}')
    files = storage_files(path) if path.is_dir() else [path]
    if path.is_dir() and not (path / METADATA_FILE).is_file():
        if files:
            raise BagError(
                f'{path} has no {METADATA_FILE}, as a recorder that was killed leaves '
                f'it; `positioner bag repair {path}` completes it'
            )
        raise BagError(
            f'{path} is not a rosbag2 bag: no {METADATA_FILE} and no .mcap or .db3 file'
        )
    if not path.is_dir() and path.suffix not in STORAGE_SUFFIXES:
        raise BagError(
            f'{path} is neither a rosbag2 bag directory nor a storage file (.mcap, .db3)'
        )
    if damaged := [file for file in files if left_by_a_kill(file)]:
        raise BagError(
            f'{damaged[0]} was not closed (a recorder that was killed?); '
            f'`positioner bag repair {path}` completes it'
        )
    for file in files:
        if STORAGE_SUFFIXES[file.suffix] == 'mcap':
            try:
                check_structure(file)
            except BagError as err:
                raise BagError(
                    f'{err}; `positioner bag repair {path}` keeps its intact parts'
                ) from None
    reader = AnyReader([path], default_typestore=default_typestore)
    if not reader.is2:  # the *.bag rule
        reader.is2, reader.readers = True, [Reader(path)]
    return reader


@contextlib.contextmanager
def read_bag(path: Path | str, default_typestore: Typestore | None = None) -> Iterator[AnyReader]:
    """The bag at ``path`` open for reading (see :func:`open_reader`), closed after the block.

    Whatever rosbags or the file system raises on the way in becomes one BagError naming the path
    and what is wrong, never what the file holds: rosbags' messages quote a malformed
    metadata.yaml (its YAML parser shows the offending line), and a bag may come from anybody.
    """
    path = Path(path)
    try:
        reader = open_reader(path, default_typestore=default_typestore)
        reader.open()
    except BagError:
        raise
    except OSError as err:  # permission denied, a folder where a file was expected, ...
        raise BagError(
            f'{err.filename or path}: cannot read it: {err.strerror or type(err).__name__}'
        ) from None
    except Exception as err:  # noqa: BLE001 - rosbags raises anything on malformed metadata
        raise BagError(
            f'{path} is not a readable rosbag2 bag: its metadata.yaml or a storage file is '
            f'malformed ({type(err).__name__})'
        ) from None
    try:
        yield reader
    finally:
        reader.close()
