"""Reading and writing the files whose paths come from outside: a parameter any peer on the domain
may set (the autotune's ``rules_file`` and ``save_to``), a command-line argument. No rclpy.

**Reads** take only a regular file (a FIFO, a device, a folder is refused before it is opened, and
opened without blocking, so one swapped in meanwhile cannot hang the read either) and read at most
their cap plus one byte: neither ``/dev/zero`` nor a 1 GiB file nor a ``/proc`` file that says it
is empty can exhaust memory or time. Errors name the path and what is wrong with it, never what the
file holds.

**Writes** land only on a new path or on a file positioner wrote itself. Every file written here
carries a marker in itself: a first comment line in text, a ``tEXt`` chunk in a PNG, and in a
format without comments (JSON) a string the writer places where the format allows one
(:func:`embedded_marker`), whose hash is of the file with its own digits zeroed. The marker
names the kind of file (``controller settings``, ``rules``, ``figure``, ...) and holds the SHA-256
of the rest of the file. A file is positioner's to replace only while it carries the marker of the
same kind and still matches its hash: one its user has edited since is theirs, and so is anything
without the marker. The marker is in the file rather than in a record beside it so that it holds
across restarts, copies and moves, leaves no extra file in the user's folders and needs no lock
between processes; the hash makes it a claim about these exact bytes, which no hand edit keeps.
Anything else at the path (a foreign file, a symbolic link, a folder) is refused unless the caller
forces the write; even forced, the write replaces the path's own directory entry, never the file a
symbolic link points to, and never one of the caller's inputs. The content goes to a temporary file
in the same folder, is flushed to disk, and takes the path's place in one rename (a new path: one
hard link, which fails if a file appeared there meanwhile): a reader sees the old file or the new
one, never a part.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import secrets
import stat
import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

from positioner_runtime.errors import FileError, NotOursError

__all__ = [
    'FileError',
    'NotOursError',
    'check_output',
    'embedded_marker',
    'mark',
    'owner_kind',
    'read_bytes',
    'read_text',
    'write_atomic',
    'write_owned',
]

#: The largest file whose marker is checked: above anything positioner writes, so that checking a
#: huge foreign file cannot cost its size in memory.
OWNED_CAP_BYTES = 64 * 1024 * 1024
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
_PNG_KEYWORD = b'positioner'
_KIND = re.compile(r'[a-z][a-z -]*[a-z]')
_TEXT_MARKER = re.compile(
    rb'# written by positioner: (?P<kind>[a-z][a-z -]*[a-z]); sha256 (?P<digest>[0-9a-f]{64})'
    rb' of the rest of this file [^\n]*'
)
_EMBEDDED_MARKER = re.compile(
    rb'written by positioner: (?P<kind>[a-z][a-z -]*[a-z]); sha256 (?P<digest>[0-9a-f]{64})'
    rb' of this file with these 64 digits zeroed'
)
_ZEROS = '0' * 64
_PNG_MARKER = re.compile(rb'(?P<kind>[a-z][a-z -]*[a-z]); sha256 (?P<digest>[0-9a-f]{64})')
# What the link of a new file may fail with on a file system without hard links (then: rename).
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.ENOSYS}


# --- reads ------------------------------------------------------------------------------------
def read_bytes(path: str | Path, cap_bytes: int) -> bytes:
    """The whole content of the regular file at ``path``, of at most ``cap_bytes``; FileError
    otherwise."""
    try:
        before = os.stat(path)  # a device or FIFO is never even opened (opening some acts)
        _check_regular(path, before.st_mode, before.st_size, cap_bytes)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as err:
        raise FileError(f'{path}: cannot read it: {_reason(err)}') from None
    try:
        info = os.fstat(fd)  # what was opened, which may have been swapped in since the stat
        _check_regular(path, info.st_mode, info.st_size, cap_bytes)
        chunks, total = [], 0
        while total <= cap_bytes:
            chunk = os.read(fd, cap_bytes + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as err:
        raise FileError(f'{path}: cannot read it: {_reason(err)}') from None
    finally:
        os.close(fd)
    if total > cap_bytes:  # it grew, or its size was not its length (a /proc file)
        raise FileError(f'{path} is larger than {_size(cap_bytes)}, the most it may be')
    return b''.join(chunks)


def read_text(path: str | Path, cap_bytes: int) -> str:
    """:func:`read_bytes` decoded as UTF-8; FileError naming the first bad byte's offset."""
    data = read_bytes(path, cap_bytes)
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as err:
        raise FileError(f'{path} is not UTF-8 text (byte {err.start} is not)') from None


def _check_regular(path: str | Path, mode: int, size_bytes: int, cap_bytes: int) -> None:
    if not stat.S_ISREG(mode):
        raise FileError(f'{path} is {_file_type(mode)}, not a regular file')
    if size_bytes > cap_bytes:
        raise FileError(f'{path} is larger than {_size(cap_bytes)}, the most it may be')


# --- markers ----------------------------------------------------------------------------------
def embedded_marker(kind: str) -> str:
    """The marker of ``kind`` for a text format without comments (a JSON layout): the writer puts
    this string in the text where the format allows a string, and :func:`mark` fills in the hash of
    the text."""
    return (
        f'written by positioner: {kind}; sha256 {_ZEROS} of this file with these 64 digits zeroed '
        '(once edited, the file is yours: positioner leaves it alone)'
    )


def mark(data: str | bytes, kind: str) -> bytes:
    """``data`` with positioner's marker of ``kind``: text (str) gets a first comment line
    (``#``, a comment in YAML and in the project's CSV) unless it holds the
    :func:`embedded_marker` of ``kind``, whose hash is then filled in; a PNG (bytes) a ``tEXt``
    chunk after its header."""
    if not _KIND.fullmatch(kind):
        raise ValueError(f'kind {kind!r}: lower-case words, as "controller settings"')
    if isinstance(data, str) and data.count(embedded_marker(kind)) == 1:
        body = data.encode('utf-8')
        zeroed = embedded_marker(kind).encode('ascii')
        return body.replace(zeroed, zeroed.replace(_ZEROS.encode(), _digest(body).encode()))
    if isinstance(data, str):
        body = data.encode('utf-8')
        marker = (
            f'# written by positioner: {kind}; sha256 {_digest(body)} of the rest of this file '
            '(once edited, the file is yours: positioner leaves it alone)\n'
        )
        return marker.encode('ascii') + body
    chunks = list(_png_chunks(data))
    if not chunks or chunks[0][0] != b'IHDR':
        raise ValueError('only text (str) and PNG images carry the marker')
    header_end = chunks[0][2]
    text = _PNG_KEYWORD + b'\0' + f'{kind}; sha256 {_digest(data)}'.encode('ascii')
    chunk = struct.pack('>I', len(text)) + b'tEXt' + text
    chunk += struct.pack('>I', zlib.crc32(chunk[4:]))
    return data[:header_end] + chunk + data[header_end:]


def owner_kind(data: bytes) -> str | None:
    """The kind in positioner's marker if ``data`` carries one and still matches its hash (what
    :func:`mark` made, unchanged), else None."""
    if data.startswith(PNG_SIGNATURE):
        for kind, start, end in _png_chunks(data):
            if kind == b'tEXt' and data[start + 8 :].startswith(_PNG_KEYWORD + b'\0'):
                found = _PNG_MARKER.fullmatch(data[start + 8 + len(_PNG_KEYWORD) + 1 : end - 4])
                rest = data[:start] + data[end:]
                break
        else:
            return None
    else:
        first, _, rest = data.partition(b'\n')
        found = _TEXT_MARKER.fullmatch(first)
        if found is None and (found := _EMBEDDED_MARKER.search(data)) is not None:
            rest = data[: found.start('digest')] + _ZEROS.encode() + data[found.end('digest') :]
    if found is None or found['digest'].decode() != _digest(rest):
        return None
    return found['kind'].decode()


def _png_chunks(data: bytes):
    """(type, start, end) of each whole chunk of a PNG, in order; stops at the first that does
    not fit."""
    if not data.startswith(PNG_SIGNATURE):
        return
    start = len(PNG_SIGNATURE)
    while start + 12 <= len(data):
        (length,) = struct.unpack_from('>I', data, start)
        end = start + 12 + length
        if end > len(data):
            return
        yield data[start + 4 : start + 8], start, end
        start = end


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# --- writes -----------------------------------------------------------------------------------
def check_output(
    path: str | Path, kind: str, *, force: bool = False, inputs: Iterable[str | Path] = ()
) -> bool:
    """Raise FileError unless :func:`write_owned` may write ``kind`` at ``path``; whether a file
    is there now.

    Refused: a path in no writable folder, a folder, one of ``inputs`` or a path inside one (even
    forced; through links too), and, unless ``force``, anything existing that is not positioner's
    ``kind`` as it wrote it (NotOursError).
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise FileError(f'{path}: no such folder {folder}')
    if not os.access(folder, os.W_OK | os.X_OK):
        raise FileError(f'{path}: the folder {folder} is not writable')
    for source in inputs:
        if _is_or_holds(Path(source), path):
            raise FileError(f'{path} is the input {source}, or inside it: never written over')
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    except OSError as err:
        raise FileError(f'{path}: {_reason(err)}') from None
    if stat.S_ISDIR(info.st_mode):
        raise FileError(f'{path} is a folder')
    if not force and not _is_ours(path, info, kind):
        raise NotOursError(
            f"{path} exists and is not positioner's own {kind} file (or it was edited since)"
        )
    return True


def write_owned(
    path: str | Path,
    data: str | bytes,
    kind: str,
    *,
    force: bool = False,
    inputs: Iterable[str | Path] = (),
) -> None:
    """Write ``data`` (text, or a PNG image) with positioner's marker of ``kind`` at ``path``,
    atomically, if :func:`check_output` allows it; FileError otherwise, with ``path`` untouched."""
    marked = mark(data, kind)
    existed = check_output(path, kind, force=force, inputs=inputs)
    write_atomic(path, marked, new=not existed)


def write_atomic(path: str | Path, data: bytes, *, new: bool = False) -> None:
    """Replace ``path`` (the directory entry: a symbolic link is replaced, not followed) by a file
    holding ``data``, in one rename of a temporary file flushed to disk first; with ``new``, refuse
    if a file appeared at ``path``. Nothing is checked about what was there: :func:`write_owned`
    does that."""
    path = Path(path)
    temporary = path.with_name(f'.{path.name}.{secrets.token_hex(6)}.tmp')
    try:
        previous_mode = None if new else stat.S_IMODE(os.lstat(path).st_mode)
    except OSError:
        previous_mode = None
    try:
        fd = os.open(
            temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666
        )
    except OSError as err:
        raise FileError(f'{path}: cannot write it: {_reason(err)}') from None
    try:
        try:
            with os.fdopen(fd, 'wb') as stream:
                stream.write(data)
                stream.flush()
                if previous_mode is not None:  # a file replaced keeps its permissions
                    os.fchmod(stream.fileno(), previous_mode)
                os.fsync(stream.fileno())
            if new:
                _link_new(temporary, path)
            else:
                os.replace(temporary, path)
        except OSError as err:
            raise FileError(f'{path}: cannot write it: {_reason(err)}') from None
        _sync_folder(path.parent)
    finally:
        if os.path.lexists(temporary):
            os.unlink(temporary)  # ours: created above with O_EXCL


def _link_new(temporary: Path, path: Path) -> None:
    try:
        os.link(temporary, path, follow_symlinks=False)
    except FileExistsError:
        raise FileError(f'{path} appeared while it was being written; left as it is') from None
    except OSError as err:
        if err.errno not in _NO_LINKS:
            raise
        if os.path.lexists(path):
            raise FileError(f'{path} appeared while it was being written; left as it is') from None
        os.replace(temporary, path)


def _sync_folder(folder: Path) -> None:
    """Flush the rename to disk (best effort: not every file system lets a folder be synced)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _is_ours(path: Path, info: os.stat_result, kind: str) -> bool:
    if not stat.S_ISREG(info.st_mode) or info.st_size > OWNED_CAP_BYTES:
        return False
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    with os.fdopen(fd, 'rb') as stream:
        data = stream.read(OWNED_CAP_BYTES + 1)
    return len(data) <= OWNED_CAP_BYTES and owner_kind(data) == kind


def _is_or_holds(source: Path, path: Path) -> bool:
    """Whether ``path`` is ``source`` or lies inside it, by name after links or by inode."""
    try:
        source_real, path_real = source.resolve(), path.resolve()
    except (OSError, RuntimeError):  # a loop of links: nothing to compare, refuse to be safe
        return True
    if source_real == path_real or source_real in path_real.parents:
        return True
    try:
        return os.path.samefile(source, path)
    except OSError:
        return False


def _file_type(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, 'a folder'),
        (stat.S_ISFIFO, 'a FIFO'),
        (stat.S_ISCHR, 'a character device'),
        (stat.S_ISBLK, 'a block device'),
        (stat.S_ISSOCK, 'a socket'),
    ):
        if test(mode):
            return name
    return 'not a file'


def _size(size_bytes: int) -> str:
    if size_bytes < 1024:
        return f'{size_bytes} bytes'
    return f'{size_bytes >> 10} kB' if size_bytes < 1 << 20 else f'{size_bytes >> 20} MB'


def _reason(err: OSError) -> str:
    return err.strerror or type(err).__name__
