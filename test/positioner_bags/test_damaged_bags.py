"""A damaged MCAP bag costs only its damaged part: repair keeps every intact chunk after it and the
file as it was; a crafted length is one line, never a read of that length; and, for any bytes
flipped or cut (hypothesis), repair, analyze and the readers never hang, never give a traceback,
and never lose an intact chunk.

The oracle of what the file holds is the test's own walk of its records (opcode, length), and the
messages are read back with rosbags and Foxglove's mcap reader.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import struct
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest
from backports import zstd
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from positioner_bags import BagError, BagWriter, repair_bag
from positioner_bringup.cli import main
from positioner_lab.errors import BagAnalysisError
from positioner_lab.recording import load_recording, write_recording
from positioner_lab.session import simulate_session
from positioner_sim.presets import load_preset

CHUNK, SCHEMA, CHANNEL, FOOTER = 0x06, 0x03, 0x04, 0x02
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'
# A chunk record's opcode, length and header up to its records (compression 'zstd').
CHUNK_HEAD_BYTES = 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8
BATCHES, PER_BATCH = 6, 40  # the killed writer flushes (closes a chunk) after each batch

# A recording writer (the recorder's BagWriter, zstd chunks) killed with one batch not flushed.
KILLED_WRITER = '''
import sys, time
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64
from positioner_bags import BagWriter
path, batches, per_batch = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
writer = BagWriter(path, compress=True)
writer.add_topic('/n', 'std_msgs/msg/Float64')
for number in range((batches + 1) * per_batch):
    writer.write('/n', serialize_message(Float64(data=float(number))), number + 1)
    if number % per_batch == per_batch - 1 and number < batches * per_batch:
        writer.flush()
print('written', flush=True)
time.sleep(600)
'''


class Record(NamedTuple):
    offset: int
    opcode: int
    end: int


def records(data: bytes) -> list[Record]:
    """The top-level records of an MCAP file, as far as their lengths hold."""
    found, at = [], 8
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from('<Q', data, at + 1)[0]
        if at + 9 + length > len(data):
            break
        found.append(Record(at, opcode, at + 9 + length))
        if opcode == FOOTER:
            break
        at += 9 + length
    return found


def chunks(data: bytes) -> list[Record]:
    return [record for record in records(data) if record.opcode == CHUNK]


def numbers(bag: Path) -> list[float]:
    """The Float64 values of the bag in rosbags' reader."""
    with AnyReader([bag]) as reader:
        return [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]


def kill_a_compressed_recording(bag: Path) -> bytes:
    writer = subprocess.Popen(
        [sys.executable, '-c', KILLED_WRITER, str(bag), str(BATCHES), str(PER_BATCH)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert writer.stdout.readline() == 'written\n'
    finally:
        writer.kill()
        writer.wait()
    return (bag / 'bag.mcap').read_bytes()


@pytest.mark.parametrize('where', ['frame header', 'compressed data'])
def test_a_killed_compressed_recording_with_a_damaged_chunk_keeps_every_other_chunk(
    tmp_path, where
):
    bag = tmp_path / 'bag'
    killed = bytearray(kill_a_compressed_recording(bag))
    flushed = chunks(bytes(killed))
    assert len(flushed) == BATCHES  # one chunk a flush; the last batch died with the writer
    damaged = flushed[2]
    frame = killed.index(ZSTD_MAGIC, damaged.offset)
    # One byte: of the zstd frame's magic (it no longer decompresses), or of its data (it
    # decompresses to other bytes, which only the chunk's CRC tells).
    killed[frame if where == 'frame header' else (frame + damaged.end) // 2] ^= 0x5A
    (bag / 'bag.mcap').write_bytes(bytes(killed))

    done = subprocess.run(
        ['positioner', 'bag', 'repair', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stderr == '', done.stderr
    assert 'bag.mcap written anew from its intact records' in done.stdout
    assert 'the original kept as bag.mcap.orig' in done.stdout
    expected = [
        float(number)
        for batch in range(BATCHES)
        if batch != 2
        for number in range(batch * PER_BATCH, (batch + 1) * PER_BATCH)
    ]
    assert numbers(bag) == expected  # every chunk after the damaged one too
    with (bag / 'bag.mcap').open('rb') as stream:  # an indexed file, every chunk's CRC right
        reader = make_reader(stream, validate_crcs=True)
        assert reader.get_summary().statistics.message_count == len(expected)
        assert sum(1 for _ in reader.iter_messages()) == len(expected)
    assert (bag / 'bag.mcap.orig').read_bytes() == bytes(killed)  # the original, kept
    assert sorted(path.name for path in bag.iterdir()) == [
        'bag.mcap',
        'bag.mcap.orig',
        'metadata.yaml',
    ]


def test_a_repair_never_overwrites_an_original_kept_before(tmp_path):
    bag = tmp_path / 'bag'
    kill_a_compressed_recording(bag)
    (bag / 'bag.mcap.orig').write_bytes(b'mine')
    with pytest.raises(BagError, match=r'bag.mcap.orig exists already .*not overwriting it'):
        repair_bag(bag)
    assert (bag / 'bag.mcap.orig').read_bytes() == b'mine'
    assert sorted(path.name for path in bag.iterdir()) == ['bag.mcap', 'bag.mcap.orig']


@pytest.fixture(scope='module')
def session():
    return simulate_session(load_preset('AT63SR5 Air Torque'), [(50.0, 0.3)])


@pytest.fixture(scope='module', params=[True, False], ids=['zstd', 'plain'])
def cell_bag(request, session, tmp_path_factory) -> Path:
    """A short closed cell bag (an autotune's first second), chunks of 100 messages, zstd or
    not."""
    plain = write_recording(session.recording, tmp_path_factory.mktemp('plain') / 'cell')
    bag = tmp_path_factory.mktemp('chunked') / 'cell'
    with AnyReader([plain]) as reader, BagWriter(bag, compress=request.param) as writer:
        for connection in reader.connections:
            writer.add_topic(connection.topic, connection.msgtype)
        for number, (connection, timestamp_ns, raw) in enumerate(reader.messages()):
            if timestamp_ns * 1e-9 - session.recording.start_s > 1.0:
                break
            writer.write(connection.topic, raw, timestamp_ns)
            if number % 100 == 99:
                writer.flush()
    return bag


def crafted(cell_bag: Path, tmp_path: Path, closed: bool) -> tuple[Path, int]:
    """A copy of ``cell_bag`` whose second chunk claims 2**62 bytes; the number of messages.
    Closed: with its summary and metadata.yaml; else as a kill leaves it."""
    bag = tmp_path / 'crafted'
    shutil.copytree(cell_bag, bag)
    data = bytearray((bag / 'cell.mcap').read_bytes())
    found = chunks(bytes(data))
    struct.pack_into('<Q', data, found[1].offset + 1, 2**62)
    if not closed:
        del data[found[-1].end :]
        (bag / 'metadata.yaml').unlink()
    (bag / 'cell.mcap').write_bytes(bytes(data))
    with AnyReader([cell_bag]) as reader:
        return bag, reader.message_count


def test_a_crafted_record_length_gives_one_line_and_a_non_zero_exit(cell_bag, tmp_path):
    bag, total = crafted(cell_bag, tmp_path, closed=True)
    done = subprocess.run(
        ['positioner', 'analyze', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and done.stdout == ''
    (line,) = done.stderr.splitlines()
    assert line.startswith('positioner analyze: ') and 'claims 4611686018427387904 bytes' in line
    assert 'more than the' in line and 'the file has left' in line
    assert f'`positioner bag repair {bag}` keeps its intact parts' in line
    # What the line says to do makes it a bag analyze reads, every message kept.
    repaired = subprocess.run(
        ['positioner', 'bag', 'repair', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert repaired.returncode == 0 and 'written anew' in repaired.stdout, repaired.stderr
    assert f'{total} messages' in repaired.stdout
    done = subprocess.run(
        ['positioner', 'analyze', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stderr == '', done.stderr


def test_repair_takes_a_chunk_by_its_checked_header_past_a_crafted_length(cell_bag, tmp_path):
    """The chunk's own sizes give its true length, and its CRC (or decompression) checks it: the
    crafted length costs nothing, and nothing after it is lost."""
    bag, total = crafted(cell_bag, tmp_path, closed=False)
    done = subprocess.run(
        ['positioner', 'bag', 'repair', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stderr == '', done.stderr
    assert f'{total} messages' in done.stdout
    with AnyReader([bag]) as repaired, AnyReader([cell_bag]) as intact:
        assert [(c.topic, t, bytes(raw)) for c, t, raw in repaired.messages()] == [
            (c.topic, t, bytes(raw)) for c, t, raw in intact.messages()
        ]


# --- any damage --------------------------------------------------------------------------------
@contextlib.contextmanager
def at_most(seconds: int):
    """Fail, not hang, if the block takes longer than ``seconds``."""

    def expire(*_):
        raise TimeoutError(f'still running after {seconds} s')

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


class Layout(NamedTuple):
    """Where the parts of the intact file are, and the messages each chunk holds."""

    data: bytes
    header_end: int
    chunks: list[tuple[Record, list[tuple[str, int, bytes]]]]
    definitions: list[Record]  # the top-level schema and channel records

    def __repr__(self) -> str:  # hypothesis prints it with every failing example
        return f'Layout({len(self.data)} bytes, {len(self.chunks)} chunks)'


def chunk_messages(data: bytes, chunk: Record, topics: dict[int, str]) -> list[tuple]:
    """(topic, log time, data) of the messages in a chunk, by the MCAP specification."""
    body = data[chunk.offset + 9 : chunk.end]
    (compression_length,) = struct.unpack_from('<I', body, 28)
    compression = body[32 : 32 + compression_length]
    records_at = 32 + compression_length + 8
    inner = zstd.decompress(body[records_at:]) if compression == b'zstd' else body[records_at:]
    messages, at = [], 0
    while at < len(inner):
        opcode, length = inner[at], struct.unpack_from('<Q', inner, at + 1)[0]
        if opcode == 0x05:
            channel_id, _, log_time = struct.unpack_from('<HIQ', inner, at + 9)
            messages.append((topics[channel_id], log_time, inner[at + 9 + 22 : at + 9 + length]))
        at += 9 + length
    return messages


@pytest.fixture(scope='module')
def layout(cell_bag) -> Layout:
    data = (cell_bag / 'cell.mcap').read_bytes()
    with (cell_bag / 'cell.mcap').open('rb') as stream:
        topics = {c.id: c.topic for c in make_reader(stream).get_summary().channels.values()}
    found = records(data)
    return Layout(
        data,
        found[0].end,
        [(chunk, chunk_messages(data, chunk, topics)) for chunk in chunks(data)],
        [r for r in found if r.opcode in (SCHEMA, CHANNEL) and r.end < chunks(data)[0].offset],
    )


def touched(record: Record, flips: list[int], length: int) -> bool:
    return record.end > length or any(record.offset <= at < record.end for at in flips)


@settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    flips=st.lists(
        st.tuples(
            st.booleans(),
            st.floats(0.0, 1.0, exclude_max=True),
            st.floats(0.0, 1.0, exclude_max=True),
            st.integers(1, 255),
        ),
        min_size=0,
        max_size=3,
    ),
    cut=st.one_of(st.none(), st.floats(0.0, 1.0)),
    closed=st.booleans(),
)
def test_any_flipped_or_cut_bytes_cost_at_most_their_chunks(
    layout, cell_bag, tmp_path_factory, capsys, flips, cut, closed
):
    """A flip anywhere in the file, or (half the flips) in a chunk's head and header: its opcode,
    length, times, sizes, CRC, compression, where a reader finds its way through the file."""
    data = bytearray(layout.data)
    offsets = []
    for in_head, where, within, mask in flips:
        if in_head:
            chunk = layout.chunks[int(where * len(layout.chunks))][0]
            at = chunk.offset + int(within * CHUNK_HEAD_BYTES)
        else:
            at = int(where * len(data))
        offsets.append(at)
        data[at] ^= mask
    length = len(data) if cut is None else int(cut * len(data))
    del data[length:]
    bag = tmp_path_factory.mktemp('damaged') / 'cell'
    shutil.copytree(cell_bag, bag)
    (bag / 'cell.mcap').write_bytes(bytes(data))
    if not closed:
        (bag / 'metadata.yaml').unlink()

    with at_most(120):
        # The readers and analyze, on the bag as it is: a report or one line, never a traceback.
        with contextlib.suppress(BagAnalysisError):
            load_recording(bag)
        assert main(['analyze', str(bag), '--json']) in (0, 2)
        assert 'Traceback' not in capsys.readouterr().err
        try:
            report = repair_bag(bag)
        except BagError as err:  # only when the file's magic or header is damaged
            assert 'is not an MCAP file' in str(err)
            assert min(offsets + [length]) < layout.header_end
            return
        with AnyReader([bag]) as reader:
            kept = {
                (connection.topic, timestamp_ns, bytes(raw))
                for connection, timestamp_ns, raw in reader.messages()
            }
        assert main(['analyze', str(bag), '--json']) in (0, 2)
        assert 'Traceback' not in capsys.readouterr().err

    first_chunk_intact = not touched(layout.chunks[0][0], offsets, length)
    definitions_intact = not any(touched(r, offsets, length) for r in layout.definitions)
    if not (first_chunk_intact or definitions_intact):
        return  # both copies of the definitions damaged: messages without a topic
    for record, messages in layout.chunks:
        if not touched(record, offsets, length):
            lost = sum(message not in kept for message in messages)
            assert lost == 0, f'chunk at {record.offset}: {lost} of its messages lost'
    assert report.rewritten or (bag / 'cell.mcap').read_bytes() == bytes(data)
