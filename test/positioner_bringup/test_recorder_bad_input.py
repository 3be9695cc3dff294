"""bag_recorder under bad parameters: one line naming the problem, exit status 1, no bag left
behind; its parameters are read-only while it records."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter

from positioner_runtime.names import RECORDER_NODE

pytestmark = pytest.mark.ros


@pytest.mark.parametrize(
    ('arguments', 'named'),
    [
        (['-p', 'storage:=tape'], "unknown storage 'tape'"),
        (['-p', 'compress:=maybe'], "'compress'"),
        (['-p', 'topics:=5'], "'topics'"),
        (
            ['-p', "topics:=['state:positioner_msgs/ActuatorState']"],
            'is not NAME or NAME:package/msg/Type',
        ),
        (['-p', "topics:=['bad topic!']"], "topic 'bad topic!' is not a valid topic name"),
        (['-p', 'max_queue_bytes:=10'], 'Parameter max_queue_bytes out of range. Min: 1048576'),
        (['-p', 'max_bag_duration:=-1.0'], 'Parameter max_bag_duration out of range Min: 0.0'),
        (['-p', 'max_bag_size:=-5'], 'Parameter max_bag_size out of range. Min: 0'),
        (['-p', 'exclude_regex:=('], "the exclude regex '(' is not a regular expression"),
    ],
)
def test_a_bad_start_up_parameter_exits_1_with_one_line_naming_it(
    launch, namespace, one_line_exit, tmp_path, arguments, named
):
    bag = tmp_path / 'bag'
    process = launch(
        'positioner_bringup',
        'bag_recorder',
        '-p',
        f'output:={bag}',
        *arguments,
        namespace=namespace,
    )
    assert named in one_line_exit(process)
    assert not bag.exists()


def test_the_parameters_of_a_running_recorder_are_read_only(
    launch, probe, namespace, services, tmp_path
):
    process = launch(
        'positioner_bringup',
        'bag_recorder',
        '-p',
        f'output:={tmp_path / "bag"}',
        namespace=namespace,
    )
    changes = [
        Parameter('output', value=str(tmp_path / 'other')),
        Parameter('storage', value='sqlite3'),
        Parameter('compress', value=True),
        Parameter('topics', value=['/chatter']),
    ]
    # sent again until answered: a first answer can be lost (Services.call; seen with the other
    # core busy)
    results = services(probe, namespace).set_parameters(RECORDER_NODE, *changes)
    assert [(r.successful, 'read-only' in r.reason) for r in results] == [(False, True)] * 4
    assert process.poll() is None and not (tmp_path / 'other').exists()
