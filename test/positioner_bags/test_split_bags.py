"""A bag the writer splits as rosbag2 splits a recording (``--max-bag-duration``,
``--max-bag-size``): numbered storage files, each complete on its own once closed, listed in one
metadata.yaml; read back by rosbags and Foxglove's mcap reader (outside oracles); a split bag whose
last file a kill cut, repaired; the topics a recording selects by regular expression."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64

from positioner_bags import BagError, BagWriter, TopicSelection, open_reader, repair_bag
from positioner_bags.info import bag_info
from positioner_bringup.cli import main
from positioner_msgs.msg import ActuatorState

STATE = '/cell/actuator/state'
COMMAND = '/cell/positioner/command'
STATE_TYPE = 'positioner_msgs/msg/ActuatorState'
START_NS = 1_800_000_000_000_000_000
PERIOD_NS = 2_500_000  # 400 Hz
STATES = 1400  # 3.5 s: three files of a second and half of a fourth
COMMAND_EVERY = 100  # states
SECOND_NS = 10**9


def write_states(path: Path, states: int = STATES, **options: object) -> BagWriter:
    """States numbered in travel_mm at 400 Hz, a command every COMMAND_EVERY states (1 us after
    its state); the writer is returned closed, or, with ``close=False``, flushed and open."""
    close = options.pop('close', True)
    writer = BagWriter(path, **options)
    writer.add_topic(STATE, STATE_TYPE)
    writer.add_topic(COMMAND, 'std_msgs/msg/Float64')
    frame = 'x' * int(options.get('max_file_bytes', 0) and 1000)  # size splits: 1 kB states
    for index in range(states):
        state = ActuatorState(travel_mm=float(index))
        state.header.frame_id = frame
        writer.write(STATE, serialize_message(state), START_NS + index * PERIOD_NS)
        if index % COMMAND_EVERY == 0:
            data = serialize_message(Float64(data=float(index)))
            writer.write(COMMAND, data, START_NS + index * PERIOD_NS + 1000)
    if close:
        writer.close()
    else:
        writer.flush()
    return writer


def information(bag: Path) -> dict:
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def travels(path: Path) -> list[float]:
    """The numbers the states of a bag (directory) or of one storage file carry, in bag order."""
    with AnyReader([path]) as reader:
        return [
            reader.deserialize(raw, connection.msgtype).travel_mm
            for connection, _, raw in reader.messages()
            if connection.topic == STATE
        ]


def expected_files(bag: Path, suffix: str) -> list[dict]:
    """The ``files`` entries of STATES states split by the second: 400 states and 4 commands a
    full file, each starting at its first state and ending at its last."""
    per_file = SECOND_NS // PERIOD_NS
    entries = []
    for number, first in enumerate(range(0, STATES, per_file)):
        states = min(per_file, STATES - first)
        entries.append(
            {
                'path': f'{bag.name}_{number}{suffix}',
                'starting_time': {'nanoseconds_since_epoch': START_NS + first * PERIOD_NS},
                'duration': {'nanoseconds': (states - 1) * PERIOD_NS},
                'message_count': states + -(-states // COMMAND_EVERY),
            }
        )
    return entries


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_split_by_duration_lists_its_numbered_files_in_rosbag2s_metadata(tmp_path, storage):
    bag = tmp_path / 'run'
    write_states(bag, storage=storage, max_file_duration_s=1.0)
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    files = expected_files(bag, suffix)
    assert sorted(path.name for path in bag.iterdir()) == sorted(
        ['metadata.yaml', *(entry['path'] for entry in files)]
    )
    meta = information(bag)
    assert meta['relative_file_paths'] == [entry['path'] for entry in files]
    assert meta['files'] == files
    assert (meta['version'], meta['storage_identifier'], meta['ros_distro']) == (
        9,
        storage,
        'jazzy',
    )
    assert meta['starting_time'] == {'nanoseconds_since_epoch': START_NS}
    assert meta['duration'] == {'nanoseconds': (STATES - 1) * PERIOD_NS}
    commands = -(-STATES // COMMAND_EVERY)
    assert meta['message_count'] == STATES + commands == sum(f['message_count'] for f in files)
    assert {
        entry['topic_metadata']['name']: entry['message_count']
        for entry in meta['topics_with_message_count']
    } == {STATE: STATES, COMMAND: commands}
    assert (meta['compression_format'], meta['compression_mode']) == ('', '')
    # The whole bag, in order, and each file on its own (with the metadata it carries inside).
    assert travels(bag) == [float(index) for index in range(STATES)]
    per_file = SECOND_NS // PERIOD_NS
    for number, entry in enumerate(files):
        file = bag / entry['path']
        with AnyReader([file]) as reader:
            assert reader.message_count == entry['message_count']
            assert reader.start_time == entry['starting_time']['nanoseconds_since_epoch']
        first = number * per_file
        assert travels(file) == [float(i) for i in range(first, min(first + per_file, STATES))]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_split_by_size_closes_each_file_at_about_the_limit(tmp_path, storage):
    bag, limit = tmp_path / 'run', 100_000
    write_states(bag, storage=storage, max_file_bytes=limit)
    files = information(bag)['files']
    sizes = [(bag / entry['path']).stat().st_size for entry in files]
    # 1400 states of about 1.1 kB, 1.5 MB, in files of 0.1 MB; sqlite3's files hold fewer, as its
    # pages and index take a fifth more than the messages and its size is counted at commits.
    assert 10 <= len(files) <= 25, sizes
    assert [entry['path'] for entry in files] == [
        f'run_{n}{bag_suffix(storage)}' for n in range(len(files))
    ]
    for size in sizes[:-1]:
        assert limit <= size <= (1.1 if storage == 'mcap' else 1.6) * limit, sizes
    assert travels(bag) == [float(index) for index in range(STATES)]


def bag_suffix(storage: str) -> str:
    return '.mcap' if storage == 'mcap' else '.db3'


def test_a_compressed_split_mcap_bag_reads_back_whole_in_rosbags_and_the_mcap_reader(tmp_path):
    bag = tmp_path / 'run'
    write_states(bag, compress=True, max_file_duration_s=1.0)
    meta = information(bag)
    # Chunk compression is inside the MCAP file, which says so in each chunk: rosbag2's metadata
    # then has no compression (as after `--storage-preset-profile zstd_fast`), and rosbags reads
    # the messages as they are (a 'message' mode would have it decompress each one again).
    assert (meta['compression_format'], meta['compression_mode']) == ('', '')
    assert travels(bag) == [float(index) for index in range(STATES)]
    decoders, got = DecoderFactory(), []
    for name in meta['relative_file_paths']:
        with (bag / name).open('rb') as stream:
            reader = make_reader(stream)
            assert {chunk.compression for chunk in reader.get_summary().chunk_indexes} == {'zstd'}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic == STATE:
                    got.append(decoders.decoder_for('cdr', schema)(message.data).travel_mm)
    assert got == [float(index) for index in range(STATES)]


def test_a_compressed_split_sqlite3_bag_compresses_each_message_as_rosbag2_does(tmp_path):
    bag = tmp_path / 'run'
    write_states(bag, storage='sqlite3', compress=True, max_file_duration_s=1.0)
    meta = information(bag)
    assert (meta['compression_format'], meta['compression_mode']) == ('zstd', 'message')
    assert len(meta['files']) == 4
    assert travels(bag) == [float(index) for index in range(STATES)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_split_bag_whose_last_file_a_kill_cut_is_repaired_keeping_the_closed_files(
    tmp_path, storage, capsys
):
    bag = tmp_path / 'run'
    writer = write_states(bag, storage=storage, max_file_duration_s=1.0, close=False)
    writer.abort()  # as a kill leaves it: the last file open, no metadata.yaml
    suffix = bag_suffix(storage)
    closed = {n: (bag / f'run_{n}{suffix}').read_bytes() for n in range(3)}
    with pytest.raises(BagError, match=r'run_3\.(mcap|db3) was not closed|no metadata.yaml'):
        open_reader(bag)
    with pytest.raises(BagError, match=r'one file of the split bag .*positioner bag repair'):
        repair_bag(bag / f'run_0{suffix}')
    assert main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    assert f'{STATES + 14} messages' in out and f'run_0{suffix} kept as it was' in out
    assert (f'run_3{suffix} written anew' in out) == (storage == 'mcap')
    for number, data in closed.items():
        assert (bag / f'run_{number}{suffix}').read_bytes() == data
    assert sorted(path.name for path in bag.iterdir()) == sorted(
        ['metadata.yaml', *(f'run_{n}{suffix}' for n in range(4))]
        + ([f'run_3{suffix}.orig'] if storage == 'mcap' else [])
    )
    assert information(bag)['files'] == expected_files(bag, suffix)
    assert travels(bag) == [float(index) for index in range(STATES)]
    info = bag_info(bag)
    assert [(file.path.name, file.message_count) for file in info.files] == [
        (entry['path'], entry['message_count']) for entry in expected_files(bag, suffix)
    ]
    assert main(['bag', 'info', str(bag)]) == 0
    printed = capsys.readouterr().out
    assert all(f'run_{n}{suffix}' in printed for n in range(4))


def test_repair_refuses_storage_files_that_are_not_a_split_bags(tmp_path):
    bag = tmp_path / 'run'
    write_states(bag, states=800, max_file_duration_s=1.0)
    (bag / 'run_1.mcap').rename(bag / 'other.mcap')
    (bag / 'metadata.yaml').unlink()
    with pytest.raises(
        BagError, match=r"not a split bag's <bag>_0, <bag>_1, ... \(other.mcap, run_0"
    ):
        repair_bag(bag)
    assert not (bag / 'metadata.yaml').exists()


def test_file_limits_that_are_not_a_size_or_a_duration_are_refused(tmp_path):
    for options in (
        {'max_file_duration_s': -1.0},
        {'max_file_duration_s': float('nan')},
        {'max_file_bytes': -5},
    ):
        with pytest.raises(BagError, match='must be 0 .none. or positive'):
            BagWriter(tmp_path / 'bag', **options)
        assert not (tmp_path / 'bag').exists()


def test_a_topic_selection_matches_whole_names_and_excludes_before_it_includes():
    selection = TopicSelection(r'/valve_0[1-4]/.*', r'.*/actuator/drive')
    assert selection.included('/valve_01/actuator/state')
    assert not selection.included('/valve_05/actuator/state')
    assert not selection.included('/x/valve_01/actuator/state')  # matched only in part
    assert not selection.included('/valve_02/actuator/drive') and selection.excluded(
        '/valve_02/actuator/drive'
    )
    assert not TopicSelection().included('/anything') and not TopicSelection().excluded('/a')
    with pytest.raises(BagError, match=r"the exclude regex '\[' is not a regular expression"):
        TopicSelection('', '[')
