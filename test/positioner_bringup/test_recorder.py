"""The recorder keeps every message it received: stopped by SIGINT or SIGTERM, or closed in a
shared executor."""

from __future__ import annotations

import ast
import functools
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from std_msgs.msg import Float64
import polling

from positioner_bags import TopicStats
from positioner_bringup.recorder_node import BagRecorder
from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import COMMAND_TOPIC, STATE_TOPIC

pytestmark = pytest.mark.ros

PUBLISH_PERIOD_S = 0.005


def unique_namespace() -> str:
    return f'/recorder_test_{uuid.uuid4().hex[:8]}'


# The recorder discovers and subscribes more slowly than a node publishes on a loaded machine.
wait_for = functools.partial(polling.wait_for, timeout_s=20.0)


def recorded_values(bag: Path) -> dict[str, list[float]]:
    """Per topic, the number each message carries (travel_mm of a state, data of a Float64), in bag
    order."""
    values: dict[str, list[float]] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            values.setdefault(connection.topic, []).append(
                getattr(message, 'travel_mm', getattr(message, 'data', None))
            )
    return values


class NumberedPublisher:
    """Publishes 0, 1, 2, ... every 5 ms from a thread, as the cell does: actuator/state (sensor
    QoS, the number in travel_mm) and positioner/command (reliable)."""

    def __init__(self, context: rclpy.Context, namespace: str) -> None:
        self.node = rclpy.create_node('numbers', namespace=namespace, context=context)
        self.publishers = [
            self.node.create_publisher(ActuatorState, STATE_TOPIC, qos_profile_sensor_data),
            self.node.create_publisher(Float64, COMMAND_TOPIC, 10),
        ]
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)

    def subscribed(self, count: int) -> bool:
        return all(publisher.get_subscription_count() == count for publisher in self.publishers)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:  # started
            self._thread.join()
        self.node.destroy_node()

    def _publish(self) -> None:
        state, command = self.publishers
        while not self._stop.is_set():
            state.publish(ActuatorState(travel_mm=float(self.sent)))
            command.publish(Float64(data=float(self.sent)))
            self.sent += 1
            time.sleep(PUBLISH_PERIOD_S)


def installed(executable: str) -> str:
    """An executable of positioner_bringup as `ros2 run` finds it."""
    return str(
        Path(get_package_prefix('positioner_bringup')) / 'lib' / 'positioner_bringup' / executable
    )


def recorder_command(entry: str, namespace: str, bag: Path) -> list[str]:
    if entry == 'positioner record':
        return [
            installed('positioner'),
            'record',
            '-o',
            str(bag),
            '-n',
            namespace,
            STATE_TOPIC,
            COMMAND_TOPIC,
        ]
    return [
        installed('bag_recorder'),
        '--ros-args',
        '-r',
        f'__ns:={namespace}',
        '-p',
        f'output:={bag}',
        '-p',
        'topics:=[actuator/state, positioner/command]',
        '-p',
        'storage:=sqlite3',
    ]


@pytest.mark.parametrize(
    ('entry', 'stop_signal'),
    [('positioner record', signal.SIGINT), ('bag_recorder', signal.SIGTERM)],
)
def test_a_signalled_recorder_closes_a_bag_holding_every_message_up_to_the_signal(
    tmp_path, context, entry, stop_signal, recorder_reports
):
    namespace, bag = unique_namespace(), tmp_path / 'bag'
    topics = {f'{namespace}/{STATE_TOPIC}', f'{namespace}/{COMMAND_TOPIC}'}
    publisher = NumberedPublisher(context, namespace)
    # What the recorder reports received (its /diagnostics, once a second), not what a listener
    # beside it heard: on a loaded machine a message another reader has may still be on its way
    # to the recorder when the signal comes.
    listener = rclpy.create_node('listener', namespace=namespace, context=context)
    reports = recorder_reports(listener, bag, topics)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    process = subprocess.Popen(
        recorder_command(entry, namespace, bag),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(lambda: publisher.subscribed(1)), (
            'the recorder never subscribed to both topics'
        )
        publisher.start()
        assert wait_for(
            lambda: (
                topics <= reports.received.keys()
                and min(reports.received[topic] for topic in topics) >= 200
            )
        ), f'the recorder reported {reports.received} received'
        # Publishing goes on through the signal; what the recorder received before it is kept.
        received_before_signal = dict(reports.received)
        process.send_signal(stop_signal)
        out, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:  # first: nothing after may leave it running
            process.kill()
            process.wait()
        publisher.stop()
        executor.shutdown()
        spinner.join()
        listener.destroy_node()
    assert process.returncode == 0, err

    values = recorded_values(bag)
    assert set(values) == topics
    printed = {
        line.split()[0]: [int(count) for count in line.split()[2:]]
        for line in out.splitlines()[1:]
    }
    for topic, numbers in values.items():
        assert len(numbers) >= received_before_signal[topic] >= 200
        assert numbers == [float(number) for number in range(len(numbers))], f'{topic} has gaps'
        assert printed[topic] == [len(numbers), len(numbers), 0]


def test_a_composed_recorder_records_given_and_later_published_topics_until_closed(
    tmp_path, context
):
    namespace = unique_namespace()
    recorder = BagRecorder(
        output=str(tmp_path / 'bag'),
        namespace=namespace,
        context=context,
        topics=['chatter:std_msgs/msg/Float64', 'sensor:std_msgs/msg/Float64', 'late'],
    )
    talker = rclpy.create_node('talker', namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    executor.add_node(talker)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        # Given types are subscribed at once, reliably: a reliable publisher matches before any
        # discovery.
        chatter = talker.create_publisher(Float64, 'chatter', 10)
        assert wait_for(lambda: chatter.get_subscription_count() == 1)
        # A best-effort publisher cannot serve that subscription: the recorder subscribes again,
        # best effort.
        sensor = talker.create_publisher(Float64, 'sensor', qos_profile_sensor_data)
        assert wait_for(lambda: sensor.get_subscription_count() == 1)
        # A topic without a type is subscribed once its publisher appears.
        late = talker.create_publisher(ActuatorState, 'late', 10)
        assert wait_for(lambda: late.get_subscription_count() == 1)
        for number in range(20):
            chatter.publish(Float64(data=float(number)))
            sensor.publish(Float64(data=float(-number)))
            late.publish(ActuatorState(travel_mm=float(number)))
        assert wait_for(lambda: recorder.received == 60)
    finally:
        executor.shutdown()
        spinner.join()
    stats = recorder.close()
    recorder.destroy_node()
    talker.destroy_node()

    assert stats == (
        TopicStats(f'{namespace}/chatter', 'std_msgs/msg/Float64', 20, 20, 0),
        TopicStats(f'{namespace}/sensor', 'std_msgs/msg/Float64', 20, 20, 0),
        TopicStats(f'{namespace}/late', 'positioner_msgs/msg/ActuatorState', 20, 20, 0),
    )
    assert recorded_values(tmp_path / 'bag') == {
        f'{namespace}/chatter': [float(number) for number in range(20)],
        f'{namespace}/sensor': [float(-number) for number in range(20)],
        f'{namespace}/late': [float(number) for number in range(20)],
    }
    with AnyReader([tmp_path / 'bag']) as reader:
        offered = {
            connection.topic: connection.ext.offered_qos_profiles
            for connection in reader.connections
        }
    # Subscribed at once, entered in the bag with the QoS of the publishers found later, as a
    # replay needs it.
    assert [qos.reliability for qos in offered[f'{namespace}/chatter']] == [
        QosReliability.RELIABLE
    ]
    assert [qos.reliability for qos in offered[f'{namespace}/sensor']] == [
        QosReliability.BEST_EFFORT
    ]
    assert [qos.reliability for qos in offered[f'{namespace}/late']] == [QosReliability.RELIABLE]


def test_record_refuses_to_overwrite_an_existing_bag(tmp_path):
    (tmp_path / 'bag').mkdir()
    result = subprocess.run(
        [installed('positioner'), 'record', '-o', str(tmp_path / 'bag'), '-n', unique_namespace()],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert 'bag exists already; not overwriting it unless told to (--overwrite)' in result.stderr


def test_the_recorder_node_imports_without_the_offline_lab():
    """bag_recorder writes through positioner_bags alone: its import closure holds no
    positioner_lab (whose package.xml brings matplotlib), nor matplotlib or numpy."""
    code = (
        "import sys\n"
        "sys.modules['positioner_lab'] = None  # any import of it raises ImportError\n"
        "import positioner_bringup.recorder_node\n"
        "print(sorted({name.split('.')[0] for name in sys.modules}))\n"
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    loaded = set(ast.literal_eval(result.stdout))
    assert 'positioner_bags' in loaded
    assert not {'matplotlib', 'numpy', 'scipy'} & loaded
