"""`positioner foxglove`: the cell in the Foxglove app, through the Foxglove SDK's server.

The ROS tests speak the Foxglove WebSocket protocol themselves (``websockets``, the subprotocol the
SDK serves) to a ``positioner foxglove`` beside a ``positioner cell``, as the app would.
"""

from __future__ import annotations

import asyncio
import json
import re
import struct
import subprocess
import time

import pytest

from positioner_bringup.errors import BridgeError
from positioner_bringup.foxglove_bridge import (
    ChannelBook,
    SchemaBook,
    coerce_parameter_value,
    exposure_warning,
    in_namespace,
    is_stream,
    services_to_bridge,
    split_parameter_name,
    topics_to_advertise,
)
from positioner_bringup.foxglove_layout import (
    LAYOUT_KIND,
    cell_layout,
    layout_json,
    shipped_layout,
    write_layout,
)
from positioner_runtime.errors import NotOursError
from positioner_runtime.files import mark, owner_kind
from positioner_runtime.names import (
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    FOXGLOVE_NODE,
    STATE_TOPIC,
)

SUBPROTOCOL = 'foxglove.sdk.v1'
#: The opcode of a binary message-data frame (server to client).
MESSAGE_DATA = 1
LISTENING = re.compile(r'Foxglove server on ws://[\d.]+:(\d+)')


# --- the core, without ROS ---------------------------------------------------------------------
def test_only_a_loopback_address_binds_without_a_warning_and_a_name_is_refused():
    assert exposure_warning('127.0.0.1', allow_writes=True) == ''
    assert exposure_warning('::1', allow_writes=False) == ''
    warning = exposure_warning('0.0.0.0', allow_writes=False)
    assert 'anyone who can reach' in warning and 'set its parameters' not in warning
    assert 'set its parameters' in exposure_warning('192.168.1.7', allow_writes=True)
    with pytest.raises(BridgeError, match='not an IP address'):
        exposure_warning('localhost', allow_writes=False)


def test_a_namespace_shows_its_topics_and_the_global_diagnostics():
    graph = [
        ('/v1/actuator/state', ['positioner_msgs/msg/ActuatorState']),
        ('/v10/actuator/state', ['positioner_msgs/msg/ActuatorState']),
        (DIAGNOSTICS_TOPIC, ['diagnostic_msgs/msg/DiagnosticArray']),
        ('/v1/mixed', ['std_msgs/msg/Float64', 'std_msgs/msg/String']),
    ]
    assert topics_to_advertise(graph, 'v1') == {
        '/v1/actuator/state': 'positioner_msgs/msg/ActuatorState',
        DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    }
    assert len(topics_to_advertise(graph, '')) == 3  # a topic of two types has no one schema
    assert in_namespace('/a/b/x', '/a/') and not in_namespace('/ab/x', 'a')
    assert is_stream(f'/v1/{STATE_TOPIC}', [STATE_TOPIC, DRIVE_TOPIC])
    assert not is_stream('/v1/positioner/status', [STATE_TOPIC, DRIVE_TOPIC])


def test_only_the_cells_services_of_their_own_types_are_bridged():
    graph = [
        ('/v1/autotune', ['positioner_msgs/srv/Autotune']),
        ('/v1/autotune/_action/send_goal', ['positioner_msgs/action/Autotune_SendGoal']),
        ('/v1/signature/cancel', ['std_srvs/srv/Trigger']),
        ('/v2/autotune', ['positioner_msgs/srv/Autotune']),
        ('/v1/other/autotune', ['std_srvs/srv/Trigger']),
    ]
    wanted = {
        'autotune': 'positioner_msgs/srv/Autotune',
        'signature/cancel': 'std_srvs/srv/Trigger',
    }
    assert services_to_bridge(graph, 'v1', wanted) == {
        '/v1/autotune': 'positioner_msgs/srv/Autotune',
        '/v1/signature/cancel': 'std_srvs/srv/Trigger',
    }


def test_parameter_names_and_values_as_a_ros_node_takes_them():
    assert split_parameter_name('/v1/positioner_controller.kp') == (
        '/v1/positioner_controller',
        'kp',
    )
    assert split_parameter_name('/n.qos.depth') == ('/n', 'qos.depth')
    with pytest.raises(BridgeError):
        split_parameter_name('kp')
    assert coerce_parameter_value(2, 1.5) == 2.0 and isinstance(
        coerce_parameter_value(2, 1.5), float
    )
    assert coerce_parameter_value([1, 2.5], [0.0]) == [1.0, 2.5]
    assert coerce_parameter_value(True, 0.5) is True
    assert coerce_parameter_value(3, 1) == 3


class _Channel:
    count = 0

    def __init__(self, topic, schema):
        _Channel.count += 1
        self.topic, self.schema, self._id, self.closed = topic, schema, _Channel.count, False

    def id(self):
        return self._id

    def close(self):
        self.closed = True


def test_the_book_subscribes_while_a_client_watches_and_closes_channels_of_topics_gone():
    from positioner_bags import jazzy_typestore

    schemas = SchemaBook(jazzy_typestore())
    book = ChannelBook(schemas, _Channel)
    state = f'/v1/{STATE_TOPIC}'
    book.update({state: 'positioner_msgs/msg/ActuatorState', '/v1/x': 'nosuch_msgs/msg/X'})
    assert book.advertised() == {state: 'positioner_msgs/msg/ActuatorState'}
    assert 'nosuch_msgs/msg/X' in schemas.undefined
    channel = book.channel(state)
    assert channel.schema.name == 'positioner_msgs/msg/ActuatorState'
    assert channel.schema.encoding == 'ros2msg'
    assert (
        b'float64 travel_mm' in channel.schema.data
        and b'MSG: std_msgs/Header' in channel.schema.data
    )
    assert book.watched() == {}
    book.subscribe(1, channel.id())
    book.subscribe(2, channel.id())
    book.unsubscribe(1, channel.id())
    assert book.watched() == {state: 'positioner_msgs/msg/ActuatorState'}
    book.unsubscribe(2, channel.id())
    assert book.watched() == {}
    book.update({})
    assert channel.closed and book.advertised() == {}


# --- the layout --------------------------------------------------------------------------------
def test_the_layout_is_the_sdks_json_with_the_plots_of_one_valve():
    text = mark(layout_json('/valve_01'), LAYOUT_KIND)
    layout = json.loads(text)
    assert owner_kind(text) == LAYOUT_KIND
    # the SDK's own serialisation of its types, the marker's hash filled in
    assert len(text) == len(cell_layout('/valve_01').to_json().encode())
    panels = json.dumps(layout['content'])
    for path in (
        '/valve_01/positioner/status.setpoint_pct',
        '/valve_01/positioner/status.command_pct',
        '/valve_01/actuator/state.travel_mm',
        '/valve_01/actuator/drive.data',
        '/valve_01/actuator/state.chamber_pressure_kpa',
        '/valve_01/actuator/state.supply_pressure_kpa',
        '/valve_01/positioner/status.alarms',
        '/valve_01/positioner_autotune: autotune',
    ):
        assert path in panels, path
    assert '"DiagnosticsSummary"' in panels


def test_the_layout_is_written_new_or_over_its_own_never_over_a_foreign_file(tmp_path):
    path = tmp_path / 'cell.json'
    write_layout(path, 'valve_01')
    assert json.loads(path.read_text())['version'] == 1
    write_layout(path, 'valve_02')  # its own file: replaced
    assert '/valve_02/actuator/state' in path.read_text()
    path.write_text(path.read_text().replace('Pressures', 'My pressures'))  # edited: the user's
    with pytest.raises(NotOursError):
        write_layout(path, 'valve_01')
    write_layout(path, 'valve_01', force=True)


def test_the_shipped_layout_is_the_root_cells():
    assert shipped_layout().read_bytes() == mark(layout_json(''), LAYOUT_KIND)


def test_the_layout_command_refuses_a_foreign_file_in_one_line(tmp_path):
    path = tmp_path / 'mine.json'
    path.write_text('{}')
    result = subprocess.run(
        ['positioner', 'foxglove', '--layout', str(path)], capture_output=True, text=True
    )
    assert result.returncode == 2, result.stderr
    assert '--force' in result.stderr and 'Traceback' not in result.stderr
    assert path.read_text() == '{}'


# --- live, beside a cell -----------------------------------------------------------------------
@pytest.fixture
def processes():
    """``start(*argv)``: a ``positioner`` command whose output goes to a list the test reads; all
    are interrupted (then killed) at the end."""
    import threading

    from positioner_runtime.processes import stop_processes

    started: list[subprocess.Popen] = []

    def start(*argv: str) -> tuple[subprocess.Popen, list[str]]:
        process = subprocess.Popen(
            ['positioner', *argv], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True).start()
        started.append(process)
        return process, lines

    yield start
    stop_processes(started)


def listening_port(lines: list[str], wait) -> int:
    assert wait(lambda: any(LISTENING.search(line) for line in lines), 30.0), ''.join(lines)
    return int(next(LISTENING.search(line) for line in lines if LISTENING.search(line))[1])


class Client:
    """A Foxglove WebSocket client: the JSON and binary messages as the protocol has them."""

    def __init__(self, port: int) -> None:
        self.port = port

    async def __aenter__(self):
        import websockets

        self.ws = await websockets.connect(
            f'ws://127.0.0.1:{self.port}', subprotocols=[SUBPROTOCOL], max_size=2**24
        )
        assert self.ws.subprotocol == SUBPROTOCOL
        self.channels: dict[str, dict] = {}
        self.statuses: list[str] = []
        return self

    async def __aexit__(self, *_exc):
        await self.ws.close()

    async def receive(self, timeout_s: float):
        """The next message (JSON decoded, or bytes); advertisements and statuses are kept."""
        message = await asyncio.wait_for(self.ws.recv(), timeout_s)
        if isinstance(message, str):
            message = json.loads(message)
            if message['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in message['channels']})
            elif message['op'] == 'status':
                self.statuses.append(message['message'])
        return message

    async def until(self, predicate, timeout_s: float = 30.0):
        """Receive until ``predicate(message)``; that message."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining_s = deadline - time.monotonic()
            assert remaining_s > 0, 'not received in time'
            try:
                message = await self.receive(remaining_s)
            except TimeoutError:
                continue
            if predicate(message):
                return message

    async def send(self, **message) -> None:
        await self.ws.send(json.dumps(message))


def bridge_subscribes(probe, topic: str) -> bool:
    return any(
        info.node_name == FOXGLOVE_NODE for info in probe.get_subscriptions_info_by_topic(topic)
    )


@pytest.mark.ros
# alone: it times a live stream, which failed beside two busy workers and a busy loop
@pytest.mark.alone
def test_the_state_streams_as_cdr_only_while_a_client_subscribes(
    namespace, processes, fast_probe, wait
):
    from rclpy.serialization import deserialize_message

    from positioner_msgs.msg import ActuatorState
    from positioner_runtime.streams import STREAM_QOS
    from positioner_runtime.timestamps import stamp_s

    processes('cell', '-n', namespace)
    _, lines = processes('foxglove', '-n', namespace, '--port', '0')
    port = listening_port(lines, wait)
    topic = f'{namespace}/{STATE_TOPIC}'
    seen: dict[float, float] = {}
    fast_probe.create_subscription(
        ActuatorState,
        topic,
        lambda msg: seen.__setitem__(stamp_s(msg.header.stamp), msg.travel_mm),
        STREAM_QOS,
    )

    async def session():
        async with Client(port) as client:
            await client.until(lambda _m: topic in client.channels)
            channel = client.channels[topic]
            assert channel['schemaName'] == 'positioner_msgs/msg/ActuatorState'
            assert channel['schemaEncoding'] == 'ros2msg' and channel['encoding'] == 'cdr'
            assert 'float64 travel_mm' in channel['schema']
            assert wait(lambda: len(seen) > 40, 30.0), 'the cell publishes no state'
            assert not bridge_subscribes(fast_probe, topic), 'subscribed before any client'
            await client.send(
                op='subscribe', subscriptions=[{'id': 7, 'channelId': channel['id']}]
            )
            states = []
            while len(states) < 200:
                frame = await client.until(
                    lambda m: isinstance(m, bytes) and m[0] == MESSAGE_DATA, 30.0
                )
                (subscription,) = struct.unpack_from('<I', frame, 1)
                assert subscription == 7
                states.append(deserialize_message(frame[13:], ActuatorState))
            assert bridge_subscribes(fast_probe, topic)
            matched = [s for s in states if stamp_s(s.header.stamp) in seen]
            assert len(matched) > 100, f'{len(matched)} of {len(states)} states seen by the probe'
            assert all(seen[stamp_s(s.header.stamp)] == s.travel_mm for s in matched)
            await client.send(op='unsubscribe', subscriptionIds=[7])
            assert wait(lambda: not bridge_subscribes(fast_probe, topic), 10.0)
            print(f'\n{len(states)} states streamed, {len(matched)} matched the cell\'s')

    asyncio.run(session())


@pytest.mark.ros
def test_a_parameter_set_on_a_write_protected_cell_is_refused_with_its_reason(
    namespace, processes, wait
):
    processes('cell', '-n', namespace, '--write-protect')
    _, lines = processes('foxglove', '-n', namespace, '--port', '0', '--allow-writes')
    port = listening_port(lines, wait)
    kp = f'{namespace}/{CONTROLLER_NODE}.kp'

    async def values(client, *names: str) -> dict:
        request = f'get{time.monotonic_ns()}'
        await client.send(op='getParameters', parameterNames=list(names), id=request)
        reply = await client.until(lambda m: isinstance(m, dict) and m.get('id') == request)
        return {p['name']: p.get('value') for p in reply['parameters']}

    async def session():
        async with Client(port) as client:
            await client.until(lambda m: isinstance(m, dict) and m['op'] == 'serverInfo')
            deadline = time.monotonic() + 30.0
            while kp not in (before := await values(client)):  # the nodes' discovery
                assert time.monotonic() < deadline, f'{kp} never shown'
            await client.send(
                op='setParameters', parameters=[{'name': kp, 'value': before[kp] * 2}], id='set'
            )
            reply = await client.until(lambda m: isinstance(m, dict) and m.get('id') == 'set')
            assert {p['name']: p['value'] for p in reply['parameters']} == {kp: before[kp]}
            if not any('write protected' in s for s in client.statuses):  # sent with the reply
                await client.until(lambda _m: any('write protected' in s for s in client.statuses))
            assert any(s.startswith(f'{kp} not set: write protected') for s in client.statuses)

    asyncio.run(session())


@pytest.mark.ros
def test_binding_beyond_this_machine_warns_and_writes_need_their_flag(processes, wait):
    process, lines = processes('foxglove', '--host', '0.0.0.0', '--port', '0')
    listening_port(lines, wait)
    assert any('anyone who can reach that address sees the plant' in line for line in lines)
    assert not any('--allow-writes' in line for line in lines if 'warning' in line)
    result = subprocess.run(
        ['positioner', 'foxglove', '--host', 'example.org'], capture_output=True, text=True
    )
    assert result.returncode == 2 and 'not an IP address' in result.stderr
