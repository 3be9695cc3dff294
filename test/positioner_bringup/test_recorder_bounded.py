"""The recorder is bounded: a message its full queue cannot take is discarded, counted and
reported WARN on /diagnostics; a disk that fills up (a 2 MiB tmpfs) is reported ERROR within 2 s
of the failing write and the recorder exits non-zero by itself; what it wrote before reads back
once repaired."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
import rclpy
from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mcap.exceptions import McapError
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rclpy.executors import SingleThreadedExecutor
from rosbags.highlevel import AnyReader

from polling import wait_for
from rclpy.serialization import serialize_message

from positioner_bags import repair_bag
from positioner_bags.threaded_writer import QUEUE_ITEM_OVERHEAD_BYTES
from positioner_bringup.recorder_node import (
    HISTORY_DEPTH,
    QUEUE_BYTES_RANGE,
    BagRecorder,
    count_key,
)
from positioner_msgs.msg import ActuatorState
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import DIAGNOSTICS_TOPIC, RECORDER_NODE

pytestmark = pytest.mark.ros

TMPFS = '2m'
FRAME_ID = 'x' * 4000  # about 4 kB a message: the 2 MiB are full within seconds
ERROR_WITHIN_S = 2.0
FULL_BELOW_BYTES = 16 * 1024  # free space of a file system that a write has just filled
#: At most 200 messages a second, 0.8 MB/s: the disk fills in seconds, over several of the writer's
#: flushes (threaded_writer.FLUSH_PERIOD_S), so what was flushed before the failing write is most
#: of the disk.
PUBLISH_PERIOD_S = 0.005
#: At least a quarter of the disk's 2 MiB reads back: the writes since the last flush may be lost
#: (up to a fifth of the disk at this rate), and sqlite3 may store a 4 kB message on two pages.
KEPT_AT_LEAST_BYTES = 2**19


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs, unmounted after the test (mounting needs root)."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    mount = tmp_path / 'tmpfs'
    mount.mkdir()
    done = subprocess.run(
        ['mount', '-t', 'tmpfs', '-o', f'size={TMPFS}', 'tmpfs', str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here: {done.stderr.strip()}')
    try:
        yield mount
    finally:
        subprocess.run(['umount', '--lazy', str(mount)], check=False)


def free_bytes(path: Path) -> int:
    stats = os.statvfs(path)
    return stats.f_bavail * stats.f_frsize


class Bench:
    """Publishes numbered 4 kB states on ``big`` (reliable) from a thread, and listens to the
    recorder's /diagnostics statuses, each with its arrival time."""

    def __init__(self, context: rclpy.Context, namespace: str) -> None:
        self.node = rclpy.create_node('bench', namespace=namespace, context=context)
        self.publisher = self.node.create_publisher(ActuatorState, 'big', HISTORY_DEPTH)
        self.statuses: list[tuple[float, DiagnosticStatus]] = []
        self.node.create_subscription(
            DiagnosticArray,
            DIAGNOSTICS_TOPIC,
            lambda array: self.statuses.extend(
                (time.monotonic(), status)
                for status in array.status
                if status.name == f'{namespace}/{RECORDER_NODE}: recording'
            ),
            10,
        )
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self.spinner.start()

    def first(self, level: bytes) -> tuple[float, DiagnosticStatus] | None:
        return next(((t, s) for t, s in self.statuses if s.level == level), None)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.executor.shutdown()
        self.spinner.join()
        self.node.destroy_node()

    def _publish(self) -> None:
        while not self._stop.is_set():
            message = ActuatorState(travel_mm=float(self.sent))
            message.header.frame_id = FRAME_ID
            self.publisher.publish(message)
            self.sent += 1
            time.sleep(PUBLISH_PERIOD_S)


def messages_in_complete_chunks(file: Path) -> int:
    """The messages of the chunks the file holds whole, read by Foxglove's stream reader."""
    count = 0
    with file.open('rb') as stream:
        try:
            for record in StreamReader(stream).records:
                count += isinstance(record, Message)
        except (McapError, EOFError, ValueError):
            pass  # the chunk the full disk cut short
    return count


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_recorder_on_a_full_disk_reports_error_within_2_s_and_exits_non_zero(
    small_disk, context, tmp_path, storage
):
    namespace = f'/full_disk_{uuid.uuid4().hex[:8]}'
    bag = small_disk / 'bag'
    bench = Bench(context, namespace)
    recorder = subprocess.Popen(
        [
            str(
                Path(get_package_prefix('positioner_bringup'))
                / 'lib/positioner_bringup/bag_recorder'
            ),
            '--ros-args',
            '-r',
            f'__ns:={namespace}',
            '-p',
            f'output:={bag}',
            '-p',
            f'storage:={storage}',
            '-p',
            "topics:=['big:positioner_msgs/msg/ActuatorState']",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(lambda: bench.publisher.get_subscription_count() == 1, 30.0)
        assert wait_for(lambda: bench.first(DiagnosticStatus.OK) is not None, 30.0)
        bench.start()
        assert wait_for(lambda: free_bytes(small_disk) < FULL_BELOW_BYTES, 120.0, 0.005), (
            f'the tmpfs never filled up ({free_bytes(small_disk)} bytes free)'
        )
        full_at = time.monotonic()
        assert wait_for(lambda: bench.first(DiagnosticStatus.ERROR) is not None, 30.0)
        _, err = recorder.communicate(timeout=30.0)
    finally:
        bench.stop()
        if recorder.poll() is None:
            recorder.kill()
            recorder.communicate()
    error_at, status = bench.first(DiagnosticStatus.ERROR)
    print(f'\n{storage}: ERROR on /diagnostics {error_at - full_at:.3f} s after the disk filled')
    assert error_at - full_at <= ERROR_WITHIN_S
    assert status.message.startswith('writing the bag failed, recording stopped: ')
    # By itself, with one line naming the failure and the way back.
    assert recorder.returncode == 1
    (line,) = [line for line in err.splitlines() if line.startswith('bag_recorder: ')]
    assert 'full' in line or 'No space left on device' in line, line
    assert f'`positioner bag repair {bag}` completes it' in line
    assert 'Traceback' not in err

    copy = tmp_path / 'copy'  # the disk is full: repaired where there is room
    shutil.copytree(bag, copy)
    flushed = messages_in_complete_chunks(bag / 'bag.mcap') if storage == 'mcap' else None
    repair_bag(copy)
    with AnyReader([copy]) as reader:
        numbers = [reader.deserialize(raw, c.msgtype).travel_mm for c, _, raw in reader.messages()]
    # Every message from the first on, none missing, and most of what the disk held.
    assert numbers == [float(number) for number in range(len(numbers))]
    assert len(numbers) * len(FRAME_ID) > KEPT_AT_LEAST_BYTES, len(numbers)
    if flushed is not None:
        assert len(numbers) >= flushed  # every chunk the file holds whole, and more


def test_a_full_queue_discards_counts_and_warns(tmp_path, context):
    """The recorder's writer is held in its first write: of the states that keep coming, those
    beyond max_queue_bytes are discarded, counted, and reported WARN; the others written."""
    namespace = f'/full_queue_{uuid.uuid4().hex[:8]}'
    recorder = BagRecorder(
        output=str(tmp_path / 'bag'),
        namespace=namespace,
        context=context,
        topics=['big:positioner_msgs/msg/ActuatorState'],
        max_queue_bytes=QUEUE_BYTES_RANGE[0],
    )
    recording = recorder._recording  # noqa: SLF001 - the test holds its writer thread
    release, writing = threading.Event(), threading.Event()
    write = recording.writer.write

    def held_write(*args):
        writing.set()
        release.wait()
        write(*args)

    recording.writer.write = held_write
    bench = Bench(context, namespace)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    message = ActuatorState()
    message.header.frame_id = FRAME_ID
    cost = len(serialize_message(message)) + QUEUE_ITEM_OVERHEAD_BYTES
    sent = 2 * QUEUE_BYTES_RANGE[0] // cost
    assert sent < HISTORY_DEPTH
    try:
        assert wait_for(lambda: bench.publisher.get_subscription_count() == 1, 30.0)
        for _ in range(sent):  # within the histories of the publisher and the subscription
            bench.publisher.publish(message)
        assert wait_for(lambda: recorder.received == sent, 30.0)
        assert wait_for(writing.is_set, 10.0)  # the writer thread took the first one, and holds
        fits = QUEUE_BYTES_RANGE[0] // cost
        warning = (
            f'{sent - fits} messages discarded: the queue to the writer '
            f'({QUEUE_BYTES_RANGE[0]} bytes) was full'
        )
        # Published once a second: the status after the last message came.
        assert wait_for(lambda: any(s.message == warning for _, s in bench.statuses), 10.0)
        status = next(s for _, s in bench.statuses if s.message == warning)
        assert status.level == DiagnosticStatus.WARN
        assert values_of(status)[count_key(f'{namespace}/big', 'discarded')] == str(sent - fits)
    finally:
        release.set()
        executor.shutdown()
        spinner.join()
        bench.stop()
    (stats,) = recorder.close()
    recorder.destroy_node()
    assert (stats.received, stats.written, stats.discarded) == (sent, fits, sent - fits)
