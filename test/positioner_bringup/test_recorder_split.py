"""A live cell recorded by ``positioner record --max-bag-duration 1 --compression zstd`` with
topics selected by regular expression: a bag of numbered MCAP files in which no state is lost
across a split (every 400 Hz state's stamp, from the first to the last, counted by the stamps),
read back whole by rosbags, by Foxglove's mcap reader file by file, and by ``positioner analyze``
as one recording."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import uuid

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import qos_profile_sensor_data
from rosbags.highlevel import AnyReader

from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import (
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
)

pytestmark = pytest.mark.ros

STATE_PERIOD_NS = 2_500_000  # 400 Hz
# The simulator stamps each state on one anchor: the spacing is 2.5 ms to within rounding.
STAMP_TOLERANCE_NS = 10_000
RECORDED_S = 4.5  # four files of a second, and a part of a fifth
# A process on a loaded machine: discovery and start-up take seconds.
START_TIMEOUT_S = 60.0


def stamp_ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def test_a_cell_recorded_split_by_duration_reads_back_whole_in_every_reader(
    tmp_path, probe, wait, recorder_reports
):
    namespace, bag = f'/split_{uuid.uuid4().hex[:8]}', tmp_path / 'run'
    state_topic = f'{namespace}/{STATE_TOPIC}'
    reported = recorder_reports(probe, bag, [state_topic]).first_ns
    seen: list[int] = []
    probe.create_subscription(
        ActuatorState,
        state_topic,
        lambda msg: seen.append(stamp_ns(msg.header.stamp)),
        qos_profile_sensor_data,
    )
    cell = subprocess.Popen(
        ['positioner', 'cell', '-n', namespace],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    recorder = None
    try:
        nodes = {(node, namespace) for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)}
        assert wait(lambda: nodes <= set(probe.get_node_names_and_namespaces()), START_TIMEOUT_S)
        # The state stream by the regex (its type from the publisher), the drive left out though
        # the regex matches it, status and diagnostics by name.
        recorder = subprocess.Popen(
            [
                'positioner',
                'record',
                '-o',
                str(bag),
                '-n',
                namespace,
                '--max-bag-duration',
                '1',
                '--compression',
                'zstd',
                '--topics',
                f'{re.escape(namespace)}/actuator/.*',
                '--exclude',
                '.*/actuator/drive',
                STATUS_TOPIC,
                DIAGNOSTICS_TOPIC,
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # What it received, not its subscription in the graph, which the publisher may match
        # seconds later.
        assert wait(lambda: state_topic in reported, START_TIMEOUT_S), (
            'the recorder never reported a state received'
        )
        recording_from = len(seen)
        assert wait(lambda: len(seen) >= recording_from + RECORDED_S * 400, 60.0)
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=60)
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        cell.send_signal(signal.SIGINT)
        cell.communicate(timeout=60)
    assert recorder.returncode == 0, err
    print(out)

    information = yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information'
    ]
    names = information['relative_file_paths']
    assert names == [f'run_{number}.mcap' for number in range(len(names))]
    assert len(names) >= 4
    assert sorted(path.name for path in bag.iterdir()) == sorted(['metadata.yaml', *names])
    assert (information['compression_format'], information['compression_mode']) == ('', '')
    assert {
        entry['topic_metadata']['name'] for entry in information['topics_with_message_count']
    } == {
        state_topic,
        f'{namespace}/{STATUS_TOPIC}',
        DIAGNOSTICS_TOPIC,
    }  # no drive: excluded
    for entry in information['files'][:-1]:  # a file closes at its first message a second on
        assert entry['duration']['nanoseconds'] < 10**9

    # rosbags, the whole bag: every state from the first to the last, none twice.
    with AnyReader([bag]) as reader:
        (state,) = (c for c in reader.connections if c.topic == state_topic)
        stamps = [
            stamp_ns(reader.deserialize(raw, state.msgtype).header.stamp)
            for _, _, raw in reader.messages(connections=[state])
        ]
    assert len(stamps) == len(set(stamps)) == state.msgcount
    stamps.sort()
    gaps = [
        (before, after)
        for before, after in zip(stamps, stamps[1:])
        if abs(after - before - STATE_PERIOD_NS) > STAMP_TOLERANCE_NS
    ]
    assert not gaps, f'{len(gaps)} gaps in {len(stamps)} states, the first {gaps[:3]}'
    assert (stamps[-1] - stamps[0]) * 1e-9 >= RECORDED_S - 1.0

    # Foxglove's reader, file by file: the same states, and each split joins the stream.
    decoders, per_file = DecoderFactory(), []
    for name in names:
        with (bag / name).open('rb') as stream:
            reader = make_reader(stream)
            assert {c.compression for c in reader.get_summary().chunk_indexes} == {'zstd'}
            per_file.append(
                sorted(
                    stamp_ns(decoders.decoder_for('cdr', schema)(message.data).header.stamp)
                    for schema, channel, message in reader.iter_messages()
                    if channel.topic == state_topic
                )
            )
    assert [stamp for part in per_file for stamp in part] == stamps
    # a file can hold no state: one a status or a diagnostic opened just before the stop (a state
    # file missing in between would be a gap, failed above)
    with_states = [part for part in per_file if part]
    for earlier, later in zip(with_states, with_states[1:]):
        assert later[0] - earlier[-1] == pytest.approx(STATE_PERIOD_NS, abs=STAMP_TOLERANCE_NS)

    # The offline analysis: one recording of every message.
    done = subprocess.run(
        ['positioner', 'analyze', str(bag), '--json'], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    document = json.loads(done.stdout)
    assert document['messages'][STATE_TOPIC] == len(stamps)
    assert document['messages'][DRIVE_TOPIC] == 0  # excluded
