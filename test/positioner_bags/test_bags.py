"""Bags written by the bag core read back, field for field, in rosbags and in the mcap reader."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader
from std_msgs.msg import Float64

from polling import wait_for
from positioner_bags import (
    BagError,
    BagWriter,
    TopicStats,
    format_stats,
    jazzy_typestore,
    open_reader,
    repair_bag,
    share_directory,
)
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_msgs.srv import Autotune

STORAGE_OPTIONS = [('mcap', False), ('mcap', True), ('sqlite3', False), ('sqlite3', True)]


def sample_messages() -> dict[str, tuple[str, object]]:
    """One rclpy message of every positioner_msgs type, plus two standard ones, with no field at
    its default."""
    state = ActuatorState(
        travel_mm=12.5,
        chamber_pressure_kpa=143.25,
        supply_pressure_kpa=400.0,
        drive=-0.25,
        drive_source=ActuatorState.HOLD,
    )
    state.header.stamp.sec, state.header.stamp.nanosec, state.header.frame_id = (
        1_700_000_000,
        123_456_789,
        'stem',
    )
    status = PositionerStatus(
        mode=PositionerStatus.MANUAL,
        command_pct=40.0,
        setpoint_pct=39.5,
        travel_pct=38.75,
        error_pct=0.75,
        drive=0.5,
        kp=9.6,
        ti_s=2.4,
        td_s=0.3,
        tr_s=15.2,
        stale_input=True,
    )
    status.header.stamp.sec, status.header.frame_id = 17, 'valve_01'
    response = Autotune.Response(
        success=True,
        message='identified',
        x1_mm=1.5,
        x2_mm=20.25,
        t_up_s=2.4,
        t_down_s=5.13,
        kp=9.6,
        ti_s=2.5,
        td_s=0.4,
        tr_s=15.2,
        duration_s=42.0,
    )
    result = AutotuneAction.Result(
        success=False,
        message='cancelled',
        x1_mm=0.5,
        x2_mm=19.75,
        t_up_s=3.1,
        t_down_s=4.2,
        kp=1.5,
        ti_s=6.5,
        td_s=0.125,
        tr_s=9.0,
        duration_s=12.5,
    )
    diagnostics = DiagnosticArray(
        status=[
            DiagnosticStatus(
                level=DiagnosticStatus.WARN,
                name='actuator_sim',
                message='supply low',
                hardware_id='valve_01',
                values=[KeyValue(key='supply_kpa', value='310.5')],
            ),
            DiagnosticStatus(
                level=DiagnosticStatus.OK, name='positioner_controller', message='auto'
            ),
        ]
    )
    diagnostics.header.stamp.sec = 99
    return {
        '/state': ('positioner_msgs/msg/ActuatorState', state),
        '/status': ('positioner_msgs/msg/PositionerStatus', status),
        '/autotune/request': (
            'positioner_msgs/srv/Autotune_Request',
            Autotune.Request(apply=True, basis='down'),
        ),
        '/autotune/response': ('positioner_msgs/srv/Autotune_Response', response),
        '/autotune/goal': (
            'positioner_msgs/action/Autotune_Goal',
            AutotuneAction.Goal(apply=True, basis='both'),
        ),
        '/autotune/result': ('positioner_msgs/action/Autotune_Result', result),
        '/autotune/feedback': (
            'positioner_msgs/action/Autotune_Feedback',
            AutotuneAction.Feedback(
                step=4, step_name='discharge', travel_pct=62.5, elapsed_s=3.75
            ),
        ),
        '/command': ('std_msgs/msg/Float64', Float64(data=42.125)),
        '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', diagnostics),
    }


def assert_fields_equal(expected: object, got: object, path: str = 'msg') -> None:
    """Every field of the rclpy message ``expected`` equals the same-named field of ``got``,
    recursively."""
    if hasattr(expected, 'get_fields_and_field_types'):
        for name in expected.get_fields_and_field_types():
            assert_fields_equal(getattr(expected, name), getattr(got, name), f'{path}.{name}')
    elif isinstance(expected, list):
        assert len(got) == len(expected), path
        for index, (item, got_item) in enumerate(zip(expected, got)):
            assert_fields_equal(item, got_item, f'{path}[{index}]')
    else:
        # rclpy holds a `byte` field as one byte, the readers as an int.
        expected, got = (
            value[0] if isinstance(value, bytes) else value for value in (expected, got)
        )
        assert got == expected, f'{path}: {got!r} != {expected!r}'


def write_samples(path: Path, **options: object) -> dict[str, bytes]:
    """A bag holding one sample of every type, one topic each; returns the bytes written per topic.

    (rclpy leaves CDR padding uninitialised: serializing twice need not give the same bytes.)
    """
    written = {}
    with BagWriter(path, **options) as writer:
        for stamp_ns, (topic, (msgtype, message)) in enumerate(sample_messages().items(), start=1):
            writer.add_topic(topic, msgtype)
            written[topic] = serialize_message(message)
            writer.write(topic, written[topic], stamp_ns)
    return written


@pytest.fixture(
    scope='module', params=STORAGE_OPTIONS, ids=lambda option: f'{option[0]}{"-zstd" * option[1]}'
)
def bag(request, tmp_path_factory) -> tuple[Path, dict[str, bytes]]:
    storage, compress = request.param
    path = tmp_path_factory.mktemp('bags') / f'samples_{storage}_{compress}'
    return path, write_samples(path, storage=storage, compress=compress)


def test_the_bag_type_hashes_are_those_rosidl_computed_for_the_installed_types():
    """Against the hashes in the installed type descriptions (``share/<pkg>/*/*.json``)."""
    store = jazzy_typestore()
    expected = {}
    for package in ('positioner_msgs', 'std_msgs', 'diagnostic_msgs'):
        for path in share_directory(package).glob('*/*.json'):
            expected.update(
                (entry['type_name'], entry['hash_string'])
                for entry in json.loads(path.read_text())['type_hashes']
            )
    hashed = {name for name in expected if name in store.fielddefs}
    assert {msgtype for msgtype, _ in sample_messages().values()} <= hashed
    # A .msg `char` is uint8 to rosidl but char to rosbags' hash: the two such types differ.
    assert {name for name in hashed if store.hash_rihs01(name) != expected[name]} == {
        'std_msgs/msg/Char',
        'service_msgs/msg/ServiceEventInfo',
    }


def test_every_type_reads_back_equal_with_the_definitions_the_bag_carries(bag):
    path, _ = bag
    samples = sample_messages()
    with AnyReader([path]) as reader:
        got = {
            connection.topic: (connection.msgtype, reader.deserialize(raw, connection.msgtype))
            for connection, _, raw in reader.messages()
        }
    assert set(got) == set(samples)
    for topic, (msgtype, message) in samples.items():
        assert got[topic][0] == msgtype
        assert_fields_equal(message, got[topic][1], topic)


def test_every_type_reads_back_byte_for_byte_and_decodes_with_the_jazzy_typestore(bag):
    """AnyReader ignores a default type store when the bag carries definitions: decode with ours
    directly."""
    path, written = bag
    samples, store = sample_messages(), jazzy_typestore()
    with AnyReader([path], default_typestore=store) as reader:
        raws = {connection.topic: bytes(raw) for connection, _, raw in reader.messages()}
    assert raws == written
    for topic, (msgtype, message) in samples.items():
        assert_fields_equal(message, store.deserialize_cdr(raws[topic], msgtype), topic)


@pytest.mark.parametrize('compress', [False, True], ids=['plain', 'zstd'])
def test_mcap_bags_decode_in_the_mcap_reader(tmp_path, compress):
    """Messages and actions as ros2msg schemas (decoded by mcap_ros2), services as ros2idl (raw
    bytes)."""
    samples, decoders = sample_messages(), DecoderFactory()
    written = write_samples(tmp_path / 'bag', compress=compress)
    with (tmp_path / 'bag' / 'bag.mcap').open('rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        got = {
            channel.topic: (schema, message.data)
            for schema, channel, message in reader.iter_messages()
        }
    assert {chunk.compression for chunk in summary.chunk_indexes} == {'zstd' if compress else ''}
    assert set(got) == set(samples)
    for topic, (msgtype, message) in samples.items():
        schema, data = got[topic]
        assert (schema.name, data) == (msgtype, written[topic])
        if '/srv/' in msgtype:
            assert schema.encoding == 'ros2idl'
        else:
            assert_fields_equal(message, decoders.decoder_for('cdr', schema)(data), topic)


def test_compressed_sqlite3_bags_compress_each_message(tmp_path):
    written = write_samples(tmp_path / 'bag', storage='sqlite3', compress=True)
    with Reader(tmp_path / 'bag') as reader:
        assert (reader.compression_mode, reader.compression_format) == ('message', 'zstd')
        assert {
            connection.topic: bytes(raw) for connection, _, raw in reader.messages()
        } == written


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_left_by_an_exception_keeps_what_was_written(tmp_path, storage):
    with pytest.raises(KeyboardInterrupt), BagWriter(tmp_path / 'bag', storage=storage) as writer:
        writer.add_topic('/command', 'std_msgs/msg/Float64')
        for value in range(3):
            writer.write('/command', serialize_message(Float64(data=float(value))), value + 1)
        raise KeyboardInterrupt
    with AnyReader([tmp_path / 'bag']) as reader:
        assert [
            reader.deserialize(raw, 'std_msgs/msg/Float64').data for _, _, raw in reader.messages()
        ] == [0.0, 1.0, 2.0]


def test_an_existing_bag_is_not_overwritten_unless_asked(tmp_path):
    BagWriter(tmp_path / 'bag').close()
    with pytest.raises(BagError, match=r'bag exists already; not overwriting it unless told to'):
        BagWriter(tmp_path / 'bag')
    with BagWriter(tmp_path / 'bag', storage='sqlite3', overwrite=True):
        pass
    assert sorted(path.name for path in (tmp_path / 'bag').iterdir()) == [
        'bag.db3',
        'metadata.yaml',
    ]


def test_overwrite_leaves_a_directory_that_is_not_a_bag_alone(tmp_path):
    (tmp_path / 'thesis').mkdir()
    (tmp_path / 'thesis' / 'chapter1.tex').write_text('keep me')
    with pytest.raises(BagError, match=r'thesis is not a rosbag2 bag directory.*not removing it'):
        BagWriter(tmp_path / 'thesis', overwrite=True)
    assert (tmp_path / 'thesis' / 'chapter1.tex').read_text() == 'keep me'


def test_a_type_without_definition_is_refused_with_its_name(tmp_path):
    with BagWriter(tmp_path / 'bag') as writer:
        with pytest.raises(
            BagError, match=r"'positioner_msgs/action/Autotune_FeedbackMessage' is neither"
        ):
            writer.add_topic(
                '/autotune/_action/feedback', 'positioner_msgs/action/Autotune_FeedbackMessage'
            )
        with pytest.raises(BagError, match=r"interface package 'no_such_msgs' is not installed"):
            writer.add_topic('/x', 'no_such_msgs/msg/Thing')
        with pytest.raises(BagError, match=r'unknown storage'):
            BagWriter(tmp_path / 'other', storage='rosbag1')


def test_a_types_package_is_registered_on_first_sight(tmp_path):
    store = jazzy_typestore()
    assert 'std_srvs/srv/SetBool_Request' not in store.fielddefs
    with BagWriter(tmp_path / 'bag', typestore=store) as writer:
        writer.add_topic('/enable', 'std_srvs/srv/SetBool_Request')
    assert 'std_srvs/srv/SetBool_Request' in store.fielddefs


def test_stats_print_as_an_aligned_table():
    table = format_stats(
        [
            TopicStats(
                '/valve_01/actuator/state', 'positioner_msgs/msg/ActuatorState', 24000, 24000, 2
            ),
            TopicStats('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 60, 60, 0),
        ]
    )
    # The table as printed, a row a line: its rows are one character wider than the tree's lines.
    assert table.splitlines() == [
        'topic                     type                                 received  written  dropped',  # noqa: E501
        '/valve_01/actuator/state  positioner_msgs/msg/ActuatorState       24000    24000        2',  # noqa: E501
        '/diagnostics              diagnostic_msgs/msg/DiagnosticArray        60       60        0',  # noqa: E501
    ]


# --- rosbag2's metadata, surviving a kill, repair
# ---------------------------------------------------
def rosidl_hash(msgtype: str) -> str:
    """The RIHS01 hash rosidl computed for an installed type (its type description JSON)."""
    package, kind, name = msgtype.split('/')
    document = json.loads((share_directory(package) / kind / f'{name}.json').read_text())
    return next(
        entry['hash_string'] for entry in document['type_hashes'] if entry['type_name'] == msgtype
    )


SENSOR_QOS = Qos(
    QosHistory.KEEP_LAST,
    5,
    QosReliability.BEST_EFFORT,
    QosDurability.VOLATILE,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_the_metadata_is_what_rosbag2_jazzy_writes(tmp_path, storage):
    state = 'positioner_msgs/msg/ActuatorState'
    with BagWriter(tmp_path / 'bag', storage=storage) as writer:
        writer.add_topic('/state', state, [SENSOR_QOS])
        writer.write('/state', serialize_message(ActuatorState()), 2_000, publish_time_ns=1_500)
    information = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information'
    ]
    assert information['ros_distro'] == 'jazzy' and information['version'] == 9
    (topic,) = information['topics_with_message_count']
    assert topic['topic_metadata']['type_description_hash'] == rosidl_hash(state)
    assert topic['topic_metadata']['offered_qos_profiles'] == [
        {
            'history': 'keep_last',
            'depth': 5,
            'reliability': 'best_effort',
            'durability': 'volatile',
            'deadline': {'sec': 0, 'nsec': 0},
            'lifespan': {'sec': 0, 'nsec': 0},
            'liveliness': 'automatic',
            'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
            'avoid_ros_namespace_conventions': False,
        }
    ]
    if storage == 'mcap':
        with (tmp_path / 'bag' / 'bag.mcap').open('rb') as stream:
            reader = make_reader(stream)
            (channel,) = reader.get_summary().channels.values()
            ((_, _, message),) = reader.iter_messages()
            (metadata,) = reader.iter_metadata()
        assert channel.metadata['topic_type_hash'] == rosidl_hash(
            state
        )  # as rosbag2 Jazzy writes and reads
        assert (message.log_time, message.publish_time) == (2_000, 1_500)
        inside = yaml.safe_load(metadata.metadata['serialized_metadata'])
    else:
        database = sqlite3.connect(tmp_path / 'bag' / 'bag.db3')
        assert database.execute('SELECT ros_distro FROM schema').fetchone() == ('jazzy',)
        inside = yaml.safe_load(database.execute('SELECT metadata FROM metadata').fetchone()[0])
        database.close()
    assert inside == information


# A writer that stops in the middle: flushes the first half, writes the second, reports, then waits
# to be killed.
KILLED_WRITER = '''
import sys, time
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64
from positioner_bags import BagWriter, ThreadedBagWriter
path, storage, how = sys.argv[1:]
if how == 'flush':
    writer = BagWriter(path, storage=storage)
    writer.add_topic('/n', 'std_msgs/msg/Float64')
    for number in range(2000):
        writer.write('/n', serialize_message(Float64(data=float(number))), number + 1)
        if number == 999:
            writer.flush()
else:  # a recording flushes by itself, also when nothing more comes
    writer = ThreadedBagWriter(path, storage=storage, flush_period_s=0.2)
    writer.add_topic('/n', 'std_msgs/msg/Float64')
    for number in range(1000):
        writer.receive('/n', serialize_message(Float64(data=float(number))), number + 1)
print('written', flush=True)
time.sleep(600)
'''


def kill_a_writer(tmp_path: Path, storage: str, how: str) -> Path:
    bag = tmp_path / 'bag'
    writer = subprocess.Popen(
        [sys.executable, '-c', KILLED_WRITER, str(bag), storage, how],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert writer.stdout.readline() == 'written\n'
        if how == 'recording':  # until the recording's own flush has brought all of it to the disk
            assert wait_for(lambda: repaired_copy(bag, tmp_path / 'copy') == 1000, 10.0)
    finally:
        writer.kill()
        writer.wait()
    return bag


def repaired_copy(bag: Path, copy: Path) -> int:
    """The messages a repair finds in a copy of the bag as it is now."""
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(bag, copy)
    try:
        return repair_bag(copy).message_count
    except BagError:  # the copy caught sqlite3 between the database file and its log
        return -1


def numbers(bag: Path) -> list[float]:
    with AnyReader([bag]) as reader:
        return [
            reader.deserialize(raw, 'std_msgs/msg/Float64').data for _, _, raw in reader.messages()
        ]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_killed_writer_keeps_what_it_flushed_and_repair_makes_it_a_complete_bag(
    tmp_path, storage
):
    bag = kill_a_writer(tmp_path, storage, 'flush')
    with pytest.raises(
        BagError,
        match=r'has no metadata.yaml, as a recorder that was killed leaves it; '
        r'`positioner bag repair .*bag` completes it',
    ):
        open_reader(bag)
    killed = (bag / 'bag.mcap').read_bytes() if storage == 'mcap' else None
    report = repair_bag(bag)
    assert (report.message_count, report.rewritten) == (1000, storage == 'mcap')
    assert numbers(bag) == [float(number) for number in range(1000)]  # the flushed half, whole
    with Reader(bag) as reader:
        assert reader.message_count == 1000 and reader.ros_distro == 'jazzy'
    if storage == 'mcap':  # written anew beside the file the kill left, which is kept
        assert sorted(path.name for path in bag.iterdir()) == [
            'bag.mcap',
            'bag.mcap.orig',
            'metadata.yaml',
        ]
        assert report.original == bag / 'bag.mcap.orig'
        assert report.original.read_bytes() == killed
    else:  # the log folded in
        assert sorted(path.name for path in bag.iterdir()) == ['bag.db3', 'metadata.yaml']
    metadata = (bag / 'metadata.yaml').read_text()
    assert (
        repair_bag(bag).message_count == 1000 and (bag / 'metadata.yaml').read_text() == metadata
    )  # idempotent


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_recording_flushes_by_itself_while_nothing_comes(tmp_path, storage):
    bag = kill_a_writer(tmp_path, storage, 'recording')
    repair_bag(bag)
    assert numbers(bag) == [float(number) for number in range(1000)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_repair_keeps_a_complete_bag_as_it_was(tmp_path, storage):
    written = write_samples(tmp_path / 'bag', storage=storage, compress=True)
    before = {
        path.name: path.read_bytes()
        for path in (tmp_path / 'bag').iterdir()
        if path.suffix != '.yaml'
    }
    metadata = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    report = repair_bag(tmp_path / 'bag')
    assert (report.message_count, report.rewritten) == (len(written), False)
    assert yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text()) == metadata
    if storage == 'mcap':
        assert {
            path.name: path.read_bytes()
            for path in (tmp_path / 'bag').iterdir()
            if path.suffix != '.yaml'
        } == before


def test_repair_writes_only_inside_a_bag(tmp_path):
    write_samples(tmp_path / 'bag')
    shutil.copy(tmp_path / 'bag' / 'bag.mcap', tmp_path / 'x.mcap')
    (tmp_path / 'notes.txt').write_text('mine')
    with pytest.raises(
        BagError, match=r'x.mcap is not in a bag directory of its own .*notes.txt.*not writing'
    ):
        repair_bag(tmp_path / 'x.mcap')
    assert not (tmp_path / 'metadata.yaml').exists()
    with pytest.raises(BagError, match=r'no rosbag2 bag directory or storage file'):
        repair_bag(tmp_path / 'notes.txt')
