"""The cell as a ROS user drives it: the upstream `ros2 launch` and `ros2` command line
(../shared/ros2cli).

One cell is launched for the module in each layout (a process per node; ``one_process:=true``),
with the arguments users type (``real_time_factor:=2``, an integer, for a double parameter), on
simulated time, recording and served to Foxglove; the last test stops it as a terminal's Ctrl-C
does.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import socket
import subprocess
import uuid

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from foxglove_client import Client, listening
from polling import wait_for
from rclpy.qos import QoSProfile

from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    FOXGLOVE_NODE,
    RECORDER_NODE,
    SIM_NODE,
    STATE_TOPIC,
    STATUS_TOPIC,
)

pytestmark = pytest.mark.ros

NODES = (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE, RECORDER_NODE)
LAUNCH = ('launch', 'positioner_bringup', 'cell.launch.py')
#: Each layout's launch arguments and the processes it starts (the recorder and the Foxglove bridge
#: are processes of their own in both).
LAYOUTS = {
    'a process per node': ((), len(NODES) + 1),
    'one process': (('one_process:=true',), 3),
}


def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe_socket:
        probe_socket.bind(('127.0.0.1', 0))
        return probe_socket.getsockname()[1]


@pytest.fixture(scope='module', params=list(LAYOUTS))
def launched(request, ros2cli, tmp_path_factory):
    """`ros2 launch ... real_time_factor:=2 use_sim_time:=true record:=BAG foxglove:=true
    foxglove_port:=PORT` in a namespace of its own, in each layout; (namespace, the launch
    process, its output, the bag, how many processes it starts, the Foxglove port)."""
    arguments, processes = LAYOUTS[request.param]
    folder, port = tmp_path_factory.mktemp('launched'), free_port()
    namespace, log = f'/t_{uuid.uuid4().hex[:8]}', folder / 'launch.txt'
    with log.open('w') as output:
        process = ros2cli.start(
            *LAUNCH,
            f'namespace:={namespace}',
            'real_time_factor:=2',
            'use_sim_time:=true',
            f'record:={folder / "bag"}',
            'foxglove:=true',
            f'foxglove_port:={port}',
            *arguments,
            output=output,
        )
    yield namespace, process, log, folder / 'bag', processes, port
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def test_every_launch_argument_has_a_description(ros2cli):
    done = ros2cli.run(*LAUNCH, '--show-args')
    assert done.returncode == 0, done.stdout + done.stderr
    arguments = re.findall(r"^    '(\w+)':$", done.stdout, re.MULTILINE)
    assert set(arguments) >= {
        'namespace',
        'actuator',
        'real_time_factor',
        'use_sim_time',
        'record',
        'one_process',
        'foxglove',
        'foxglove_port',
        'sim_params_file',
        'controller_params_file',
        'autotune_params_file',
    }, done.stdout
    assert 'no description given' not in done.stdout, done.stdout


def test_typed_launch_arguments_bring_up_a_working_cell_on_sim_time(
    launched, ros2cli, probe, wait
):
    namespace, process, log, *_ = launched
    spin = (*ros2cli.NO_DAEMON, '--timeout', '10')
    rate, *sim_times = ros2cli.until_each(
        [('param', 'get', f'{namespace}/{SIM_NODE}', 'real_time_factor', *spin)]
        + [
            ('param', 'get', f'{namespace}/{name}', 'use_sim_time', *spin)
            for name in (CONTROLLER_NODE, AUTOTUNE_NODE)
        ],
        expect='value is',
    )
    assert 'Double value is: 2.0' in rate, rate
    assert all('Boolean value is: True' in got for got in sim_times), sim_times
    echoed = ros2cli.until(
        'topic',
        'echo',
        '--once',
        '--no-daemon',
        f'{namespace}/{STATUS_TOPIC}',
        'positioner_msgs/msg/PositionerStatus',
        expect='stale_input: false',
    )
    assert yaml.safe_load(echoed.split('---')[0])['header']['frame_id'] == 'stem', echoed

    seen: set[str] = set()
    probe.create_subscription(
        DiagnosticArray,
        DIAGNOSTICS_TOPIC,
        lambda msg: seen.update(s.name.split(':')[0] for s in msg.status),
        QoSProfile(depth=50),
    )
    # 60 s: on a loaded machine (a clean clone's suite, one worker building the upstream CLI) the
    # controller's first diagnostics after this subscription were not seen within 20 s once
    assert wait(lambda: {f'{namespace}/{name}' for name in NODES} <= seen, 60.0), seen

    done = ros2cli.run(
        'service',
        'call',
        f'{namespace}/{AUTOTUNE}',
        'positioner_msgs/srv/Autotune',
        '{apply: true}',
        timeout_s=180.0,
    )
    assert 'success=True' in done.stdout, done.stdout + done.stderr
    assert process.poll() is None, log.read_text()


def test_param_describe_shows_a_range_for_every_numeric_parameter_of_every_node(launched, ros2cli):
    namespace = launched[0]
    spin = ros2cli.NO_DAEMON
    nodes = [f'{namespace}/{name}' for name in NODES]
    listed = ros2cli.until_each(
        [('param', 'list', node, *spin) for node in nodes], expect='use_sim_time'
    )
    parameters = [
        [line.strip() for line in output.splitlines() if line.startswith('  ')]
        for output in listed
    ]
    described = ros2cli.until_each(
        [
            ('param', 'describe', node, *names, *spin, '--timeout', '10')
            for node, names in zip(nodes, parameters)
        ],
        expect='Parameter name: ',
    )
    for name, node, names, output in zip(NODES, nodes, parameters, described):
        blocks = output.split('Parameter name: ')[1:]
        assert sorted(block.split('\n')[0] for block in blocks) == sorted(names), output
        numeric = [block for block in blocks if re.search(r'Type: (integer|double)', block)]
        assert numeric or name == RECORDER_NODE, output
        for block in numeric:
            assert 'Min value:' in block and 'Max value:' in block, f'{node}: {block}'


def test_a_late_topic_echo_of_the_status_keeps_up_and_reports_no_lost_message(
    launched, ros2cli, wait, tmp_path
):
    namespace = launched[0]
    log = tmp_path / 'echo.txt'
    with log.open('w') as output:  # long after the cell came up, as a user looks in
        echo = ros2cli.start(
            'topic',
            'echo',
            '--no-daemon',
            f'{namespace}/{STATUS_TOPIC}',
            'positioner_msgs/msg/PositionerStatus',
            output=output,
        )
    try:
        assert wait(lambda: log.read_text().count('stale_input:') >= 100, 90.0, poll_s=0.5), (
            log.read_text()[-3000:]
        )
    finally:
        os.killpg(echo.pid, signal.SIGINT)
        echo.wait(timeout=30.0)
    assert 'A message was lost' not in log.read_text(), log.read_text()[-3000:]


def test_param_set_refuses_a_bad_diagnostics_threshold_with_the_reason_and_keeps_the_old(
    launched, ros2cli
):
    node = f'{launched[0]}/{CONTROLLER_NODE}'
    spin = (*ros2cli.NO_DAEMON, '--timeout', '10')
    refused = ros2cli.until(
        'param',
        'set',
        node,
        'diagnostics.supply_low_fraction',
        '0.2',
        *spin,
        expect='Setting parameter failed',
    )
    assert 'supply_lost_fraction < supply_low_fraction' in refused, refused
    kept = ros2cli.until(
        'param', 'get', node, 'diagnostics.supply_low_fraction', *spin, expect='value is'
    )
    assert 'Double value is: 0.85' in kept, kept


def test_foxglove_true_serves_the_cells_state_with_its_schema_on_the_port_given(launched, ros2cli):
    namespace, *_, port = launched
    state_topic = f'{namespace}/{STATE_TOPIC}'

    async def advertised() -> dict:
        async with Client(port) as client:
            await client.until(lambda _message: state_topic in client.channels, 60.0)
            return client.channels[state_topic]

    assert wait_for(lambda: listening(port), 60.0, poll_s=0.2), f'nothing listens on {port}'
    channel = asyncio.run(advertised())
    assert channel['schemaName'] == 'positioner_msgs/msg/ActuatorState', channel
    assert channel['encoding'] == 'cdr', channel
    node = f'{namespace}/{FOXGLOVE_NODE}'
    spin = (*ros2cli.NO_DAEMON, '--timeout', '10')
    value, described = ros2cli.until_each(
        [('param', 'get', node, 'port', *spin), ('param', 'describe', node, 'port', *spin)],
        expect='value',  # 'Integer value is: ...', 'Min value: ...'; not 'Node not found'
    )
    assert f'Integer value is: {port}' in value, value
    assert 'Min value: 0' in described and 'Max value: 65535' in described, described


def test_ctrl_c_ends_every_process_of_the_launch_cleanly_and_the_bag_is_finished(launched, wait):
    namespace, process, log, bag, processes, _ = launched
    assert process.poll() is None, log.read_text()
    os.killpg(
        process.pid, signal.SIGINT
    )  # as a terminal does: every process of the group, and launch forwards one
    try:
        process.wait(timeout=60.0)
    except subprocess.TimeoutExpired:
        pytest.fail(log.read_text())
    output = log.read_text()
    assert (
        'process has died' not in output
        and output.count('process has finished cleanly') == processes
    ), output
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    topics = {
        t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']
    }
    assert topics.get(f'{namespace}/{STATE_TOPIC}', 0) > 0, topics
    assert topics.get(f'{namespace}/{STATUS_TOPIC}', 0) > 0, topics
    # recorded on the cell's sim time (its <namespace>/clock): seconds since the simulator started,
    # not all 0 as on a clock that never came (no duration), nor the epoch
    start_s = info['starting_time']['nanoseconds_since_epoch'] * 1e-9
    assert 0.0 <= start_s < 3600.0 and info['duration']['nanoseconds'] > 0, info['starting_time']
