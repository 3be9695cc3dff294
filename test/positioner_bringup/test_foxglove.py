"""`positioner foxglove`: the cell in the Foxglove app, through the Foxglove SDK's server.

The ROS tests speak the Foxglove WebSocket protocol themselves (``websockets``, the subprotocol the
SDK serves) to a ``positioner foxglove`` beside a ``positioner cell``, as the app would.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import struct
import subprocess
import time

import pytest
from foxglove_client import MESSAGE_DATA, Client
from table2 import table2_t_up

from positioner_bringup.errors import BridgeError
from positioner_bringup.foxglove_bridge import (
    TOO_MANY_CALLS,
    CallSlots,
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
from positioner_bringup.foxglove_node import (
    BRIDGED_SERVICES,
    MAX_CONCURRENT_CALLS,
    READ_ONLY_REASON,
)
from positioner_msgs.srv import Autotune, Signature
from positioner_runtime.errors import NotOursError
from positioner_runtime.files import mark, owner_kind
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    FOXGLOVE_NODE,
    SIGNATURE_CANCEL_SERVICE,
    SIGNATURE_SERVICE,
    STATE_TOPIC,
    STATUS_TOPIC,
)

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


def test_calls_over_the_bound_are_refused_at_once_and_every_slot_comes_back():
    slots = CallSlots(MAX_CONCURRENT_CALLS)

    def all_slots() -> contextlib.ExitStack:
        held = contextlib.ExitStack()
        for _ in range(MAX_CONCURRENT_CALLS):
            held.enter_context(slots.slot())
        return held

    with all_slots():
        with pytest.raises(BridgeError, match=TOO_MANY_CALLS), slots.slot():
            pass
    with pytest.raises(ValueError), slots.slot():
        raise ValueError('the call failed')
    with all_slots():  # every one back: after an answer, a refusal and a failure
        pass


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
            await client.subscribe(topic, 7)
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
@pytest.mark.parametrize(
    'cell_options, bridge_options, refusal',
    [
        (['--write-protect'], ['--allow-writes'], '{kp} not set: write protected'),
        ([], [], READ_ONLY_REASON),
    ],
    ids=['write-protected cell', 'read-only bridge'],
)
def test_a_parameter_set_is_refused_with_its_reason_and_a_read_only_bridge_offers_no_service(
    namespace, processes, wait, cell_options, bridge_options, refusal
):
    processes('cell', '-n', namespace, *cell_options)
    _, lines = processes('foxglove', '-n', namespace, '--port', '0', *bridge_options)
    port = listening_port(lines, wait)
    kp = f'{namespace}/{CONTROLLER_NODE}.kp'
    refusal = refusal.format(kp=kp)
    writes = bool(bridge_options)

    async def session():
        async with Client(port) as client:
            await client.until(lambda m: isinstance(m, dict) and m['op'] == 'serverInfo')
            assert ('services' in client.server_info['capabilities']) == writes
            deadline = time.monotonic() + 30.0
            while kp not in (before := await client.parameters()):  # the nodes' discovery
                assert time.monotonic() < deadline, f'{kp} never shown'
            await client.send(
                op='setParameters', parameters=[{'name': kp, 'value': before[kp] * 2}], id='set'
            )
            reply = await client.until(lambda m: isinstance(m, dict) and m.get('id') == 'set')
            answered = {p['name']: p['value'] for p in reply['parameters']}
            assert answered.get(kp, before[kp]) == before[kp]  # read only: no values answered
            if not any(s.startswith(refusal) for s in client.statuses):  # sent with the reply
                await client.until(lambda _m: any(s.startswith(refusal) for s in client.statuses))
            assert (await client.parameters(kp)) == {kp: before[kp]}
            if not writes:  # the cell's services, seen by the bridge, neither offered nor called
                basis, deadline = f'{namespace}/{AUTOTUNE_NODE}.basis', time.monotonic() + 30.0
                while not await client.parameters(basis):  # found apart from the controller
                    assert time.monotonic() < deadline, f'{basis} never shown'
                assert client.services == {}
                await client.call(1, Autotune.Request(apply=True), 1)
                refused = await client.answer(1, Autotune.Response, 30.0)
                assert isinstance(refused, str) and refused, refused
                print(f'\nread only, a service call refused: {refused!r}')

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


# --- the cell's services through the bridge ----------------------------------------------------
FAST = 'AT63SR5 Air Torque'  # Table 2: T_up 0.11 s; its autotune takes seconds
#: The longest gap between two states at the client that still counts as flowing: 400 of the
#: state's 2.5 ms spacing. The test asserts that the autotune call lasts more than twice as long,
#: so that a stream stalled for the call would fail it.
STALL_BOUND_S = 1.0


def largest_gap_s(times: list[float]) -> float:
    return max(later - earlier for earlier, later in zip(times, times[1:]))


@pytest.mark.ros
# alone: it times a live stream, which failed beside two busy workers and a busy loop
@pytest.mark.alone
def test_the_autotune_and_the_signature_answer_through_the_bridge_while_the_state_streams(
    namespace, processes, wait
):
    from std_srvs.srv import Trigger

    processes('cell', '-n', namespace, '--actuator', FAST)
    _, lines = processes('foxglove', '-n', namespace, '--port', '0', '--allow-writes')
    port = listening_port(lines, wait)
    state = f'{namespace}/{STATE_TOPIC}'
    bridged = {f'{namespace}/{name}': srvtype for name, srvtype in BRIDGED_SERVICES.items()}
    autotune, signature, cancel = (
        f'{namespace}/{name}' for name in (AUTOTUNE, SIGNATURE_SERVICE, SIGNATURE_CANCEL_SERVICE)
    )
    mode = f'{namespace}/{CONTROLLER_NODE}.mode'

    async def session():
        async with Client(port) as client:
            await client.until(
                lambda _m: bridged.keys() <= client.services.keys() and state in client.channels,
                60.0,
            )
            for name, srvtype in bridged.items():
                service = client.services[name]
                assert service['type'] == srvtype, service
                for part in ('request', 'response'):
                    schema = service[part]
                    assert schema['encoding'] == 'cdr' and schema['schemaEncoding'] == 'ros2idl'
                    assert schema['schemaName'] == f'{srvtype}_{part.capitalize()}'
            assert 'boolean apply;' in client.services[autotune]['request']['schema']
            response_schema = client.services[signature]['response']['schema']
            assert 'sequence<double> rising_travel_pct;' in response_schema
            await client.subscribe(state, 1)
            await client.until(lambda _m: len(client.arrivals) >= 800, 60.0)  # 2 s of it
            before_s, first = largest_gap_s(client.arrivals), len(client.arrivals)
            started = time.monotonic()
            await client.call(autotune, Autotune.Request(apply=True), 1)
            # While it runs: a parameter request and another call are answered, before it.
            assert mode in await client.parameters(mode), 'no parameters during the call'
            assert 1 not in client.answers, 'the parameters waited for the autotune'
            await client.call(cancel, Trigger.Request(), 2)
            cancelled = await client.answer(2, Trigger.Response, 30.0)
            assert cancelled.message == 'no signature test running', cancelled
            assert 1 not in client.answers, 'the cancel waited for the autotune'
            tuned = await client.answer(1, Autotune.Response, 120.0)
            call_s = time.monotonic() - started
            during = client.arrivals[first - 1 :]
            during_s = largest_gap_s(during)
            assert tuned.success, tuned.message
            assert tuned.t_up_s == table2_t_up(FAST), tuned.message
            assert tuned.controller_mode == 'auto'
            assert call_s > 2 * STALL_BOUND_S, f'the autotune took {call_s:.2f} s only'
            assert during_s < STALL_BOUND_S, f'a gap of {during_s:.3f} s in the stream'
            rate_hz = (len(during) - 1) / call_s
            print(
                f'\nautotune through the bridge: {call_s:.2f} s (its own {tuned.duration_s:.2f} s)'
                f', T_up {tuned.t_up_s:.3f} s; largest gap between states {before_s * 1e3:.1f} '
                f'ms before, {during_s * 1e3:.1f} ms during ({rate_hz:.0f} states/s)'
            )
            first = len(client.arrivals)
            await client.call(signature, Signature.Request(ramp_kpa_s=200.0), 3)
            swept = await client.answer(3, Signature.Response, 120.0)
            assert swept.success, swept.message
            assert swept.controller_mode == 'auto'
            for travel_pct in (swept.rising_travel_pct, swept.falling_travel_pct):
                assert min(travel_pct) < 5.0 and max(travel_pct) > 95.0, list(travel_pct)
            assert len(swept.rising_t_s) == len(swept.rising_pressure_kpa) > 100
            gap_s = largest_gap_s(client.arrivals[first - 1 :])
            assert gap_s < STALL_BOUND_S, f'a gap of {gap_s:.3f} s in the stream'
            print(
                f'signature through the bridge: {swept.duration_s:.2f} s, hysteresis '
                f'{swept.hysteresis_pct:.2f} %; largest gap between states {gap_s * 1e3:.1f} ms'
            )

    asyncio.run(session())


@pytest.mark.ros
def test_a_client_gone_mid_autotune_leaves_it_to_end_and_the_bridge_serves_the_next(
    namespace, processes, probe, diagnostic_counts, wait
):
    from positioner_msgs.msg import PositionerStatus

    processes('cell', '-n', namespace, '--actuator', FAST)
    bridge, lines = processes('foxglove', '-n', namespace, '--port', '0', '--allow-writes')
    port = listening_port(lines, wait)
    autotune = f'{namespace}/{AUTOTUNE}'
    modes: list[int] = []
    probe.create_subscription(
        PositionerStatus, f'{namespace}/{STATUS_TOPIC}', lambda msg: modes.append(msg.mode), 10
    )
    results = diagnostic_counts(
        probe, f'{namespace}/{AUTOTUNE_NODE}: autotune', 'last_result', convert=str
    )

    async def call(leave_mid_call: bool):
        async with Client(port) as client:
            await client.until(lambda _m: autotune in client.services, 60.0)
            await client.call(autotune, Autotune.Request(apply=True), 1)
            if leave_mid_call:  # once the controller is in the experiment's MANUAL
                started = await asyncio.to_thread(
                    wait, lambda: PositionerStatus.MANUAL in modes, 60.0
                )
                assert started and 1 not in client.answers, 'not left mid-call'
                return None
            return await client.answer(1, Autotune.Response, 120.0)

    asyncio.run(call(leave_mid_call=True))
    # The autotune ran to its end (its outcome in its diagnostics, once it let go of the cell).
    assert wait(lambda: any(r.startswith('identified') for _t, r in results), 60.0), results[-1:]
    assert bridge.poll() is None, ''.join(lines)
    tuned = asyncio.run(call(leave_mid_call=False))
    assert tuned.success, tuned.message
    assert tuned.t_up_s == table2_t_up(FAST), tuned.message
    assert not any('panicked' in line or 'Traceback' in line for line in lines), ''.join(lines)
