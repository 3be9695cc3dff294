"""positioner_runtime.files: bounded reads of regular files only, and writes that land only on new
paths or on what positioner wrote itself, atomically."""

from __future__ import annotations

import io
import os
import threading
import time

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from positioner_runtime.errors import FileError, NotOursError
from positioner_runtime.files import (
    check_output,
    mark,
    owner_kind,
    read_bytes,
    read_text,
    write_atomic,
    write_owned,
)

CAP_BYTES = 64 * 1024


def returns_within(call, seconds: float):
    """``call()``'s result or exception, or AssertionError if it has not returned after
    ``seconds`` (the thread is left behind: a read that blocks cannot be interrupted)."""
    outcome: list = []

    def run() -> None:
        try:
            outcome.append(call())
        except Exception as err:  # noqa: BLE001 - handed to the test
            outcome.append(err)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert outcome, f'still running after {seconds} s'
    return outcome[0]


# --- reads ------------------------------------------------------------------------------------
def test_a_regular_file_under_the_cap_is_read_whole(tmp_path):
    path = tmp_path / 'rules.yaml'
    path.write_bytes(b'x' * CAP_BYTES)
    assert read_bytes(path, CAP_BYTES) == b'x' * CAP_BYTES
    path.write_text('model: paper\n')
    assert read_text(path, CAP_BYTES) == 'model: paper\n'


def test_a_file_over_the_cap_is_refused_before_it_is_read(tmp_path):
    huge = tmp_path / 'huge'
    with open(huge, 'wb') as stream:
        stream.truncate(1 << 30)  # 1 GiB, sparse
    started = time.monotonic()
    with pytest.raises(FileError, match=f'^{huge} is larger than 64 kB, the most it may be$'):
        read_bytes(huge, CAP_BYTES)
    assert time.monotonic() - started < 1.0


def test_a_file_whose_size_says_less_than_it_holds_is_read_to_the_cap_only():
    # /proc files report a size of 0; status holds more than 16 bytes.
    assert os.stat('/proc/self/status').st_size == 0
    with pytest.raises(FileError, match='/proc/self/status is larger than 16 bytes'):
        read_bytes('/proc/self/status', 16)


@pytest.mark.parametrize(
    ('make', 'named'),
    [
        (lambda tmp_path: '/dev/zero', 'a character device'),
        (lambda tmp_path: tmp_path, 'a folder'),
        (lambda tmp_path: (os.mkfifo(tmp_path / 'fifo'), tmp_path / 'fifo')[1], 'a FIFO'),
    ],
    ids=['dev-zero', 'folder', 'fifo'],
)
def test_anything_but_a_regular_file_is_refused_at_once(tmp_path, make, named):
    path = make(tmp_path)
    outcome = returns_within(lambda: read_bytes(path, CAP_BYTES), 3.0)
    assert isinstance(outcome, FileError) and str(outcome) == (
        f'{path} is {named}, not a regular file'
    )


def test_a_missing_or_undecodable_file_is_named_without_its_content(tmp_path):
    with pytest.raises(FileError, match='missing: cannot read it: No such file or directory$'):
        read_bytes(tmp_path / 'missing', CAP_BYTES)
    binary = tmp_path / 'binary'
    binary.write_bytes(b'SECRET\xff')
    with pytest.raises(FileError) as refused:
        read_text(binary, CAP_BYTES)
    assert str(refused.value) == f'{binary} is not UTF-8 text (byte 6 is not)'


# --- markers ----------------------------------------------------------------------------------
def png() -> bytes:
    fig = Figure(figsize=(2, 2))
    fig.add_subplot().plot([0, 1], [1, 0])
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format='png', dpi=100)
    return buffer.getvalue()


def test_a_marked_file_names_its_kind_until_it_is_edited():
    text = mark('kp: 1.5\n', 'controller settings')
    assert text.startswith(b'# written by positioner: controller settings; sha256 ')
    assert text.endswith(b'\nkp: 1.5\n') and owner_kind(text) == 'controller settings'
    assert owner_kind(text.replace(b'kp: 1.5', b'kp: 2.5')) is None  # edited: the user's
    assert owner_kind(b'kp: 1.5\n') is None


def test_a_marked_png_is_still_a_png_and_names_its_kind():
    import matplotlib.image

    image = png()
    marked = mark(image, 'figure')
    assert owner_kind(marked) == 'figure' and owner_kind(image) is None
    assert matplotlib.image.imread(io.BytesIO(marked)).shape == (200, 200, 4)
    at = len(marked) // 2
    edited = marked[:at] + bytes([marked[at] ^ 1]) + marked[at + 1 :]
    assert owner_kind(edited) is None
    with pytest.raises(ValueError, match='only text'):
        mark(b'GIF89a', 'figure')


# --- writes -----------------------------------------------------------------------------------
def test_write_owned_creates_rewrites_its_own_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / 'tuned.yaml'
    write_owned(path, 'kp: 1\n', 'controller settings')
    first = path.stat().st_ino
    write_owned(path, 'kp: 2\n', 'controller settings')
    assert path.read_text().endswith('\nkp: 2\n') and owner_kind(path.read_bytes())
    assert path.stat().st_ino != first  # replaced by a rename, not written in place
    assert sorted(os.listdir(tmp_path)) == ['tuned.yaml']


@pytest.mark.parametrize(
    'existing',
    [
        b'my notes\n',
        mark('kp: 1\n', 'rules'),  # positioner's, but another kind
        mark('kp: 1\n', 'controller settings').replace(b'kp: 1', b'kp: 9'),  # edited since
    ],
    ids=['foreign', 'other-kind', 'edited'],
)
def test_write_owned_refuses_a_file_that_is_not_its_own_and_leaves_it_intact(tmp_path, existing):
    path = tmp_path / 'tuned.yaml'
    path.write_bytes(existing)
    with pytest.raises(NotOursError, match="exists and is not positioner's own controller"):
        write_owned(path, 'kp: 2\n', 'controller settings')
    assert path.read_bytes() == existing
    write_owned(path, 'kp: 2\n', 'controller settings', force=True)
    assert owner_kind(path.read_bytes()) == 'controller settings'


def test_a_symbolic_link_is_never_followed_onto_its_target(tmp_path):
    target = tmp_path / 'foreign.yaml'
    target.write_bytes(b'precious\n')
    link = tmp_path / 'link.yaml'
    link.symlink_to(target)
    with pytest.raises(NotOursError):
        write_owned(link, 'kp: 2\n', 'controller settings')
    # Marked as positioner's own, the target is still not the link's to replace.
    target.write_bytes(mark('kp: 1\n', 'controller settings'))
    with pytest.raises(NotOursError):
        write_owned(link, 'kp: 2\n', 'controller settings')
    target.write_bytes(b'precious\n')
    write_owned(link, 'kp: 2\n', 'controller settings', force=True)  # replaces the link itself
    assert target.read_bytes() == b'precious\n' and not link.is_symlink()


def test_an_input_is_never_written_over_even_forced(tmp_path):
    bag = tmp_path / 'run.bag'
    bag.mkdir()
    storage = bag / 'run.mcap'
    storage.write_bytes(b'\x89MCAP0\r\n')
    hard = tmp_path / 'hard.png'
    os.link(storage, hard)
    for path in (storage, bag / 'plot.png', hard):
        with pytest.raises(FileError, match='is the input .*never written over'):
            check_output(path, 'figure', force=True, inputs=[bag if path != hard else storage])
    assert storage.read_bytes() == b'\x89MCAP0\r\n'


def test_a_path_in_no_folder_or_a_folder_is_refused(tmp_path):
    with pytest.raises(FileError, match='no such folder'):
        check_output(tmp_path / 'none' / 'x.yaml', 'rules')
    with pytest.raises(FileError, match='is a folder'):
        check_output(tmp_path, 'rules', force=True)


def test_a_new_file_that_appears_meanwhile_is_left_alone(tmp_path):
    path = tmp_path / 'late.yaml'
    path.write_bytes(b'theirs\n')
    with pytest.raises(FileError, match='appeared while it was being written'):
        write_atomic(path, b'ours\n', new=True)
    assert path.read_bytes() == b'theirs\n' and sorted(os.listdir(tmp_path)) == ['late.yaml']


def test_a_replaced_file_keeps_its_permissions(tmp_path):
    path = tmp_path / 'tuned.yaml'
    write_owned(path, 'kp: 1\n', 'controller settings')
    path.chmod(0o600)
    write_owned(path, 'kp: 2\n', 'controller settings')
    assert path.stat().st_mode & 0o777 == 0o600
