"""The live recorder's bag writer: messages from any thread, counted per topic, all written before
it closes.

(That it flushes by itself while nothing comes, so that a kill loses at most a flush period, is
shown with the bag format's repair in test/positioner_bags/test_bags.py.)
"""

from __future__ import annotations

import threading

import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from std_msgs.msg import Float64

from polling import wait_for
from positioner_bags import BagError, ThreadedBagWriter, TopicStats, repair_bag
from positioner_bags.mcap_scan import McapMessage, McapScan
from positioner_bags.threaded_writer import QUEUE_ITEM_OVERHEAD_BYTES


def test_recording_counts_gaps_in_the_publishers_sequence_numbers_as_dropped(tmp_path):
    recording = ThreadedBagWriter(tmp_path / 'bag')
    recording.add_topic('/state', 'std_msgs/msg/Float64')
    recording.add_topic('/diagnostics', 'std_msgs/msg/Float64')
    data = serialize_message(Float64(data=1.0))
    for stamp_ns, sequence in enumerate(
        [1, 2, 5, 6, 1, 2, 4], start=1
    ):  # 3, 4 lost; restart; 3 lost
        recording.receive('/state', data, stamp_ns, sequence)
    for stamp_ns in range(1, 4):  # several publishers: no sequence to judge by
        recording.receive('/diagnostics', data, stamp_ns, None)
    assert recording.close() == (
        TopicStats('/state', 'std_msgs/msg/Float64', 7, 7, 3),
        TopicStats('/diagnostics', 'std_msgs/msg/Float64', 3, 3, 0),
    )
    with Reader(tmp_path / 'bag') as reader:
        assert reader.message_count == 10


def test_recording_writes_everything_queued_from_other_threads_before_closing(tmp_path):
    recording = ThreadedBagWriter(tmp_path / 'bag', storage='sqlite3')
    topics = ('/a', '/b')
    for topic in topics:
        recording.add_topic(topic, 'std_msgs/msg/Float64')

    def publish(topic: str) -> None:
        for value in range(5000):
            recording.receive(
                topic, serialize_message(Float64(data=float(value))), value + 1, value + 1
            )

    threads = [threading.Thread(target=publish, args=(topic,)) for topic in topics]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert [(s.received, s.written, s.dropped) for s in recording.close()] == [(5000, 5000, 0)] * 2
    with AnyReader([tmp_path / 'bag']) as reader:
        values = [
            reader.deserialize(raw, 'std_msgs/msg/Float64').data
            for c, _, raw in reader.messages()
            if c.topic == '/a'
        ]
    assert values == [float(value) for value in range(5000)]


def test_a_failed_write_is_reported_when_the_recording_closes(tmp_path):
    recording = ThreadedBagWriter(tmp_path / 'bag')
    recording.add_topic('/a', 'std_msgs/msg/Float64')
    recording.writer.close()  # an MCAP storage (not bound to a thread) that fails from here on
    recording.receive('/a', serialize_message(Float64()), 1)
    with pytest.raises(BagError, match=r'writing .*bag failed after 0 of 1 messages'):
        recording.close()


def test_a_full_queue_discards_and_counts_what_does_not_fit(tmp_path):
    """The writer thread is held inside its first write: the queue takes what fits in its bound
    (each message counted with its overhead), discards the rest, and writes all it took."""
    recording = ThreadedBagWriter(tmp_path / 'bag', queue_bytes=10_000)
    recording.add_topic('/a', 'std_msgs/msg/Float64')
    release, writing = threading.Event(), threading.Event()
    write = recording.writer.write

    def held_write(*args):
        writing.set()
        release.wait()
        write(*args)

    recording.writer.write = held_write
    data = serialize_message(Float64(data=1.0))
    cost = len(data) + QUEUE_ITEM_OVERHEAD_BYTES
    recording.receive('/a', data, 1)
    assert writing.wait(10.0)  # the first message is in the writer's hands, still counted
    for stamp_ns in range(2, 101):
        recording.receive('/a', data, stamp_ns)
    fits = 10_000 // cost
    assert recording.queued_bytes == fits * cost
    release.set()
    assert recording.close() == (
        TopicStats('/a', 'std_msgs/msg/Float64', 100, fits, 0, 100 - fits),
    )
    assert recording.queued_bytes == 0
    with Reader(tmp_path / 'bag') as reader:
        assert reader.message_count == fits


def on_the_disk(file) -> int:
    """The messages in the file as it is now."""
    scan = McapScan(file)
    return sum(isinstance(item, McapMessage) for item in scan.items())


def test_a_failed_write_stops_the_recording_at_once_and_keeps_what_was_flushed(tmp_path):
    recording = ThreadedBagWriter(tmp_path / 'bag', flush_period_s=0.05)
    recording.add_topic('/a', 'std_msgs/msg/Float64')
    for number in range(50):
        recording.receive('/a', serialize_message(Float64(data=float(number))), number + 1)
    assert wait_for(lambda: on_the_disk(tmp_path / 'bag' / 'bag.mcap') == 50, 10.0)  # flushed
    failing = recording.writer.write

    def full_disk(*args):
        raise OSError(28, 'No space left on device')

    recording.writer.write = full_disk
    recording.receive('/a', serialize_message(Float64(data=50.0)), 51)
    assert wait_for(lambda: recording.error is not None, 10.0)  # known before any close
    assert 'No space left on device' in str(recording.error)
    recording.receive('/a', serialize_message(Float64(data=51.0)), 52)  # not queued any more
    assert recording.queued_bytes == 0
    recording.writer.write = failing
    with pytest.raises(
        BagError,
        match=r'writing .*bag failed after 50 of 52 messages: \[Errno 28\] No space left on '
        r'device; what was written before is kept: `positioner bag repair .*bag` completes it',
    ):
        recording.close()
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()  # left as a kill leaves it
    assert repair_bag(tmp_path / 'bag').message_count == 50
    with AnyReader([tmp_path / 'bag']) as reader:
        assert [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()] == [
            float(number) for number in range(50)
        ]
