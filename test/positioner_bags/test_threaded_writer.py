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

from positioner_bags import BagError, ThreadedBagWriter, TopicStats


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
