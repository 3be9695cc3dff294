"""A recorder killed mid-recording (SIGKILL: nothing of it runs any more) loses at most its last
flush: `positioner bag repair` completes the bag, which opens in rosbags and in Foxglove's mcap
reader (outside oracles), holds the 400 Hz state stream up to about half a second before the kill,
and carries the metadata rosbag2 Jazzy writes."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import time

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from positioner_bags import BagError, open_reader
from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import STATE_TOPIC

pytestmark = pytest.mark.ros

RECORDED_S = 6.0
# What the issue allows a kill to lose; the recorder flushes every 0.5 s.
ALLOWED_LOSS_S = 1.5
STATE_HZ = 400


def stamp_ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_recorder_killed_mid_recording_leaves_a_bag_repair_completes_to_within_its_last_second(
    launch, fast_probe, namespace, wait, tmp_path, storage, recorder_reports
):
    launch('positioner_sim', 'actuator_sim', '-p', 'actuator:=R1-400 Polna', namespace=namespace)
    state_topic = f'{namespace}/{STATE_TOPIC}'
    seen: list[
        tuple[int, int]
    ] = []  # (header stamp, arrival) of every state the test received, ns
    fast_probe.create_subscription(
        ActuatorState,
        state_topic,
        lambda msg: seen.append((stamp_ns(msg.header.stamp), time.time_ns())),
        qos_profile_sensor_data,
    )
    assert wait(lambda: len(seen) > 10, 20.0), 'actuator_sim published nothing'
    bag = tmp_path / 'run.bag'  # rosbags would take this name for a ROS 1 bag
    reported = recorder_reports(fast_probe, bag, [state_topic]).first_ns
    recorder = subprocess.Popen(
        ['positioner', 'record', '-o', str(bag), '-n', namespace, '--storage', storage],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Its subscription in the graph is not enough: the publisher may match it seconds later.
        assert wait(lambda: state_topic in reported, 60.0), (
            'the recorder never reported a state received'
        )
        recording_from = len(seen)
        assert wait(lambda: len(seen) >= recording_from + RECORDED_S * STATE_HZ, 60.0)
        killed_ns = time.time_ns()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    assert recorder.returncode == -signal.SIGKILL
    publisher_hash = str(fast_probe.get_publishers_info_by_topic(state_topic)[0].topic_type_hash)

    with pytest.raises(BagError, match=r'`positioner bag repair .*run\.bag` completes it'):
        open_reader(bag)
    done = subprocess.run(
        ['positioner', 'bag', 'repair', str(bag)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    storage_file = bag / f'run.bag.{"mcap" if storage == "mcap" else "db3"}'
    # No log, no leftovers; the MCAP file the kill left is kept beside the repaired one.
    assert sorted(path.name for path in bag.iterdir()) == sorted(
        ['metadata.yaml', storage_file.name]
        + ([f'{storage_file.name}.orig'] if storage == 'mcap' else [])
    )

    # rosbags: the bag directory, its metadata.yaml, the messages.
    with Reader(bag) as reader:
        assert (
            reader.message_count
            == sum(connection.msgcount for connection in reader.connections)
            > 0
        )
        state = next(
            connection for connection in reader.connections if connection.topic == state_topic
        )
        logged = [timestamp for _, timestamp, _ in reader.messages(connections=[state])]
        assert reader.ros_distro == 'jazzy'
    with AnyReader([storage_file]) as reader:
        stamps = [
            stamp_ns(reader.deserialize(raw, connection.msgtype).header.stamp)
            for connection, _, raw in reader.messages(
                connections=[c for c in reader.connections if c.topic == state_topic]
            )
        ]
    assert len(stamps) == len(logged) == state.msgcount

    # At most ALLOWED_LOSS_S lost: every state the test saw arrive from the recording's first one
    # up
    # to ALLOWED_LOSS_S before the kill is in the bag (but for best-effort samples the recorder
    # missed).
    recorded_s = (killed_ns - logged[0]) * 1e-9
    lost_s = (killed_ns - logged[-1]) * 1e-9
    print(
        f'\n{storage}: recorded {recorded_s:.2f} s, the bag ends {lost_s:.3f} s before the kill, '
        f'{len(stamps)} states'
    )
    # The bag begins no later than the recorder reported it had begun, and holds the RECORDED_S
    # the test saw after that, but for what the kill may lose.
    assert logged[0] <= reported[state_topic] and lost_s <= ALLOWED_LOSS_S
    assert recorded_s >= RECORDED_S - ALLOWED_LOSS_S
    expected = {
        stamp
        for stamp, arrived in seen
        if logged[0] <= arrived <= killed_ns - ALLOWED_LOSS_S * 1e9
    }
    assert (
        len(expected) >= (recorded_s - ALLOWED_LOSS_S) * STATE_HZ / 2
    )  # the test saw the stream too
    missing = expected - set(stamps)
    assert len(missing) <= 0.01 * len(expected), (
        f'{len(missing)} of {len(expected)} states missing'
    )

    # rosbag2's metadata: distro, the publishers' QoS (best effort for the sensor stream), type
    # hashes.
    information = yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information'
    ]
    assert information['ros_distro'] == 'jazzy' and information['storage_identifier'] == storage
    topics = {
        entry['topic_metadata']['name']: entry['topic_metadata']
        for entry in information['topics_with_message_count']
    }
    assert [qos['reliability'] for qos in topics[state_topic]['offered_qos_profiles']] == [
        'best_effort'
    ]
    assert topics[state_topic]['type_description_hash'] == publisher_hash

    if storage == 'mcap':
        with storage_file.open('rb') as stream:
            mcap = make_reader(stream, decoder_factories=[DecoderFactory()])
            summary = mcap.get_summary()
            assert summary is not None and summary.chunk_indexes, 'not indexed'
            channel = next(c for c in summary.channels.values() if c.topic == state_topic)
            assert channel.metadata['topic_type_hash'] == publisher_hash
            assert (
                yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['reliability']
                == 'best_effort'
            )
            assert summary.statistics.channel_message_counts[channel.id] == len(stamps)
            decoded = [
                (message.log_time, message.publish_time, stamp_ns(ros_msg.header.stamp))
                for _, _, message, ros_msg in mcap.iter_decoded_messages(topics=[state_topic])
            ]
        assert sorted(stamp for _, _, stamp in decoded) == sorted(stamps)
        # publish_time: the publisher's send time, before the recorder's receive time (log_time).
        assert all(0 <= log - publish < 10**9 for log, publish, _ in decoded)
        assert sum(log != publish for log, publish, _ in decoded) > 0.9 * len(decoded)
    else:
        database = sqlite3.connect(f'file:{storage_file}?mode=ro', uri=True)
        try:
            assert database.execute('PRAGMA integrity_check').fetchone() == ('ok',)
            assert database.execute('PRAGMA journal_mode').fetchone() == ('delete',)
            assert database.execute('SELECT ros_distro FROM schema').fetchone() == ('jazzy',)
            (count,) = database.execute(
                'SELECT count(*) FROM messages JOIN topics ON topics.id = topic_id '
                'WHERE topics.name = ?',
                (state_topic,),
            ).fetchone()
        finally:
            database.close()
        assert count == len(stamps)
