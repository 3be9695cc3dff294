"""``positioner bag info``: the facts of bags the project's writer wrote, in either storage, split
over two files and repaired, as text and JSON; one-line errors that never quote the file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from std_msgs.msg import Float64

from positioner_bags import BagError, BagWriter, repair_bag
from positioner_bags.info import bag_info
from positioner_bags.metadata import METADATA_FILE
from positioner_bringup.cli import main
from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import COMMAND_TOPIC, STATE_TOPIC

STATE = f'/cell/{STATE_TOPIC}'
COMMAND = f'/cell/{COMMAND_TOPIC}'
START_NS = 1_800_000_000_000_000_000
STATE_PERIOD_NS = 2_500_000  # 400 Hz
STATES = 800  # 2 s
COMMANDS = 4
ZERO = QosTime(0, 0)
SENSOR_QOS = Qos(
    QosHistory.KEEP_LAST,
    5,
    QosReliability.BEST_EFFORT,
    QosDurability.VOLATILE,
    ZERO,
    ZERO,
    QosLiveliness.AUTOMATIC,
    ZERO,
    False,
)
LATCHED_QOS = SENSOR_QOS._replace(
    depth=1, reliability=QosReliability.RELIABLE, durability=QosDurability.TRANSIENT_LOCAL
)
STATE_DATA = serialize_message(ActuatorState(travel_mm=1.0))
COMMAND_DATA = serialize_message(Float64(data=50.0))
# The last state is the bag's last message: the bag spans its states.
DURATION_NS = (STATES - 1) * STATE_PERIOD_NS


def write_cell_bag(path: Path, storage: str, states: range = range(STATES), **options) -> Path:
    """A bag of 400 Hz states (best effort) and a few commands (latched), as the recorder
    writes them."""
    with BagWriter(path, storage=storage, **options) as writer:
        writer.add_topic(STATE, 'positioner_msgs/msg/ActuatorState', [SENSOR_QOS])
        writer.add_topic(COMMAND, 'std_msgs/msg/Float64', [LATCHED_QOS])
        for index in states:
            stamp_ns = START_NS + index * STATE_PERIOD_NS
            writer.write(STATE, STATE_DATA, stamp_ns)
            if index % (STATES // COMMANDS) == 0:
                writer.write(COMMAND, COMMAND_DATA, stamp_ns + 1000)
    return path


def write_split_bag(path: Path) -> Path:
    """A bag of two MCAP files, the first second in one and the next in the other, as the writer
    splits a recording by duration."""
    return write_cell_bag(path, 'mcap', max_file_duration_s=STATES // 2 * STATE_PERIOD_NS * 1e-9)


def check_cell_facts(info, storage: str) -> None:
    assert info.storage == storage
    assert info.message_count == STATES + COMMANDS
    assert info.start_ns == START_NS and info.duration_ns == DURATION_NS
    assert info.end_ns == START_NS + DURATION_NS
    topics = {topic.name: topic for topic in info.topics}
    assert {name: (t.msgtype, t.message_count) for name, t in topics.items()} == {
        STATE: ('positioner_msgs/msg/ActuatorState', STATES),
        COMMAND: ('std_msgs/msg/Float64', COMMANDS),
    }
    # 800 states over 1.9975 s: the mean rate over the bag, to the count's resolution.
    assert topics[STATE].rate_hz == pytest.approx(STATES / (DURATION_NS * 1e-9), rel=1e-9)
    assert topics[STATE].rate_hz == pytest.approx(400.0, rel=0.01)
    assert all(t.serialization_format == 'cdr' for t in topics.values())
    (state_qos,) = topics[STATE].offered_qos_profiles
    (command_qos,) = topics[COMMAND].offered_qos_profiles
    assert (state_qos['reliability'], state_qos['durability'], state_qos['depth']) == (
        'best_effort',
        'volatile',
        5,
    )
    assert (command_qos['reliability'], command_qos['durability'], command_qos['depth']) == (
        'reliable',
        'transient_local',
        1,
    )
    assert info.size_bytes == sum(f.path.stat().st_size for f in info.files) > 0


@pytest.mark.parametrize(('storage', 'compress'), [('mcap', False), ('sqlite3', True)])
def test_info_of_a_bag_gives_its_content(tmp_path, storage, compress):
    bag = write_cell_bag(tmp_path / 'cell', storage, compress=compress)
    info = bag_info(bag)
    check_cell_facts(info, storage)
    (file,) = info.files
    assert file.path == bag / f'cell.{"mcap" if storage == "mcap" else "db3"}'
    assert (file.message_count, file.start_ns, file.duration_ns) == (
        STATES + COMMANDS,
        START_NS,
        DURATION_NS,
    )
    assert info.compression_mode == ('message' if storage == 'sqlite3' else '')
    assert info.ros_distro == 'jazzy'
    # Its storage file alone tells the same (from the metadata inside it).
    check_cell_facts(bag_info(file.path), storage)


def test_info_of_a_split_bag_lists_both_files_and_adds_them_up(tmp_path):
    info = bag_info(write_split_bag(tmp_path / 'split'))
    check_cell_facts(info, 'mcap')
    assert [f.path.name for f in info.files] == ['split_0.mcap', 'split_1.mcap']
    assert [f.message_count for f in info.files] == [STATES // 2 + 2, STATES // 2 + 2]
    assert info.files[1].start_ns == START_NS + STATES // 2 * STATE_PERIOD_NS


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_info_of_a_killed_recording_points_to_repair_and_of_the_repaired_bag_gives_it_all(
    tmp_path, storage
):
    bag = tmp_path / 'killed'
    writer = BagWriter(bag, storage=storage)
    writer.add_topic(STATE, 'positioner_msgs/msg/ActuatorState', [SENSOR_QOS])
    writer.add_topic(COMMAND, 'std_msgs/msg/Float64', [LATCHED_QOS])
    for index in range(STATES):
        writer.write(STATE, STATE_DATA, START_NS + index * STATE_PERIOD_NS)
        if index % (STATES // COMMANDS) == 0:
            writer.write(COMMAND, COMMAND_DATA, START_NS + index * STATE_PERIOD_NS + 1000)
    writer.flush()
    writer.abort()  # as a kill leaves it: no metadata.yaml
    before = sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in bag.iterdir())
    with pytest.raises(BagError, match=f'`positioner bag repair {bag}`'):
        bag_info(bag)
    assert sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in bag.iterdir()) == (
        before
    )  # info wrote nothing
    repair_bag(bag)
    check_cell_facts(bag_info(bag), storage)


def test_info_prints_a_table_and_json(tmp_path, capsys):
    bag = write_cell_bag(tmp_path / 'cell', 'mcap')
    assert main(['bag', 'info', str(bag)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ['Files:', 'cell.mcap', *lines[0].split()[2:4], '(804', 'messages)']
    fields = {line.split(':', 1)[0]: line.split(':', 1)[1].strip() for line in lines[:9]}
    assert fields['Storage id'] == 'mcap' and fields['Messages'] == str(STATES + COMMANDS)
    assert fields['Duration'] == '1.998 s'
    assert fields['Start'].endswith(f'({START_NS // 10**9}.000000000)')
    state_row = next(line.split() for line in lines if line.split()[:1] == [STATE])
    assert state_row[1:6] == [
        'positioner_msgs/msg/ActuatorState',
        '800',
        '400.5',
        'cdr',
        'best_effort',
    ]
    assert main(['bag', 'info', str(bag), '--json']) == 0
    document = json.loads(capsys.readouterr().out)
    assert document['message_count'] == STATES + COMMANDS and document['storage'] == 'mcap'
    assert document['start_ns'] == START_NS and document['end_ns'] == START_NS + DURATION_NS
    assert {t['name']: t['message_count'] for t in document['topics']} == {
        STATE: STATES,
        COMMAND: COMMANDS,
    }
    assert document['files'][0]['size_bytes'] == (bag / 'cell.mcap').stat().st_size


SECRET = 'do-not-echo-me'


def bad_bags(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Paths that are no readable bag, each with what its one-line error must say."""
    not_a_bag = tmp_path / 'folder'
    not_a_bag.mkdir()
    (not_a_bag / 'notes.txt').write_text(SECRET)
    text = tmp_path / 'notes.txt'
    text.write_text(SECRET)
    garbage = tmp_path / 'garbage'
    garbage.mkdir()
    (garbage / 'garbage.mcap').write_text(SECRET * 100)
    (garbage / METADATA_FILE).write_text(f'rosbag2_bagfile_information: {{{SECRET}: [\n')
    foreign_metadata = write_cell_bag(tmp_path / 'foreign', 'mcap')
    (foreign_metadata / METADATA_FILE).write_text(f'{SECRET}: 1\n')
    cases = {
        'missing': (tmp_path / 'nothing', 'no bag at'),
        'folder': (not_a_bag, 'is not a rosbag2 bag'),
        'text file': (text, 'is neither a rosbag2 bag directory nor a storage file'),
        'garbage': (garbage, 'was not closed'),  # no MCAP end magic: as a kill leaves it
        'foreign metadata': (foreign_metadata, 'metadata.yaml or a storage file is malformed'),
    }
    if os.geteuid() != 0:  # root reads a file of mode 0
        unreadable = write_cell_bag(tmp_path / 'unreadable', 'mcap')
        (unreadable / 'unreadable.mcap').chmod(0)
        cases['unreadable'] = (unreadable, 'cannot read it: Permission denied')
    return cases


def test_info_refuses_what_is_no_readable_bag_in_one_line_never_quoting_it(tmp_path, capsys):
    for case, (path, expected) in bad_bags(tmp_path).items():
        assert main(['bag', 'info', str(path)]) == 2, case
        captured = capsys.readouterr()
        assert captured.out == '', case
        assert captured.err.startswith('positioner bag info: ') and expected in captured.err, (
            case,
            captured.err,
        )
        assert captured.err.count('\n') == 1 and SECRET not in captured.err, (case, captured.err)
