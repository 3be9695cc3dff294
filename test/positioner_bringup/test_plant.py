"""`positioner plant`: many cells in one process per node kind, each looking on the graph like a
cell of its own."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import uuid

import numpy as np
import pytest
from foxglove_client import Client, listening
from rclpy.qos import qos_profile_sensor_data

from positioner_bringup.cell import plant_nodes, whole_cell_hosts
from positioner_bringup.errors import CellError
from positioner_bringup.foxglove_bridge import DEFAULT_PORT
from positioner_bringup.errors import PlantError
from positioner_bringup.plant import cells_from_count, cells_from_file
from positioner_msgs.msg import ActuatorState
from positioner_runtime.names import (
    AUTOTUNE_NODE,
    AUTOTUNE_SAMPLER_NODE,
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    FOXGLOVE_NODE,
    SIM_NODE,
    SIM_STATUS,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.timestamps import stamp_s

CELL_NODES = ('actuator_sim', 'positioner_controller', 'positioner_autotune')


def test_a_count_names_the_cells_valve_01_on_and_cycles_the_actuators():
    cells = cells_from_count(5, ['R250 Polna', 'AT63SR5 Air Torque'])
    assert list(cells) == ['valve_01', 'valve_02', 'valve_03', 'valve_04', 'valve_05']
    assert [c['actuator'] for c in cells.values()] == ['R250 Polna', 'AT63SR5 Air Torque'] * 2 + [
        'R250 Polna'
    ]
    assert cells_from_count(2) == {
        'valve_01': {},
        'valve_02': {},
    }  # the params file's default preset
    with pytest.raises(PlantError, match="cell 'valve_02'.*No such"):
        cells_from_count(2, ['R250 Polna', 'No such'])


def test_a_plant_file_mixes_presets_geometry_and_seeds(tmp_path):
    plant = tmp_path / 'plant.yaml'
    plant.write_text(
        'valve_a: R250 Polna\n'
        'valve_b: {actuator: AT63SR5 Air Torque, seed: 7}\n'
        'area/valve_c: {stroke_mm: 25, area_cm2: 150, volume_dm3: 0.3, supply_kpa: 300, '
        'bench_kpa: [20, 100]}\n'
    )
    assert cells_from_file(plant) == {
        'valve_a': {'actuator': 'R250 Polna'},
        'valve_b': {'actuator': 'AT63SR5 Air Torque', 'seed': 7},
        # YAML integers become floats: the node's geometry parameters are doubles
        'area/valve_c': {
            'actuator': '',
            'stroke_mm': 25.0,
            'area_cm2': 150.0,
            'volume_dm3': 0.3,
            'supply_kpa': 300.0,
            'bench_kpa': [20.0, 100.0],
        },
    }


@pytest.mark.parametrize(
    'text, reason',
    [
        ('valve_a: No such preset\n', "cell 'valve_a'.*No such preset"),
        ('valve_a: {actuator: R250 Polna, colour: red}\n', "cell 'valve_a': unknown key.*colour"),
        ('valve_a: {stroke_mm: 25}\n', "cell 'valve_a': .*needs area_cm2"),
        ('valve_a: {actuator: R250 Polna, seed: -1}\n', "cell 'valve_a': seed must be"),
        ('1valve: R250 Polna\n', "cell '1valve': namespace"),
        ('[a, b]\n', 'expected a mapping'),
        ('valve_a: [1, 2]\n', "cell 'valve_a': expected a preset name or a mapping"),
    ],
)
def test_a_bad_plant_file_is_refused_naming_the_cell(tmp_path, text, reason):
    plant = tmp_path / 'plant.yaml'
    plant.write_text(text)
    with pytest.raises(PlantError, match=reason):
        cells_from_file(plant)


def test_a_missing_plant_file_is_one_line(tmp_path):
    with pytest.raises(PlantError, match='cannot read the plant file'):
        cells_from_file(tmp_path / 'none.yaml')


def hosted_cells(host) -> dict[str, dict[str, dict[str, object]]]:
    """A plant_host's cells as its command line gives them: namespace -> node kind ->
    parameters."""
    command = host.command(None, use_sim_time=False)
    assert '__ns:=/' not in ' '.join(
        command
    )  # each hosted node has its own namespace; no process-wide remap
    assert '--params-file' not in command  # each hosted node takes its own kind's params file
    return {
        command[i + 1]: json.loads(command[i + 2])
        for i, arg in enumerate(command)
        if arg == '--cell'
    }


def test_a_plant_by_kind_is_one_host_per_node_kind_each_node_with_its_cells_parameters():
    hosts = plant_nodes(
        {'valve_01': {'actuator': 'R250 Polna'}, 'valve_02': {}}, by_kind=True, record='plant.bag'
    )
    assert [h.name for h in hosts] == [f'plant_host {kind}' for kind in CELL_NODES] + [
        'positioner_bringup/bag_recorder'
    ]
    assert [h.arguments[0] for h in hosts[:3]] == list(CELL_NODES)
    assert hosted_cells(hosts[0]) == {
        '/valve_01': {
            'actuator_sim': {
                'actuator': 'R250 Polna',
                'real_time_factor': 1.0,
                'publish_clock': False,
            }
        },
        '/valve_02': {'actuator_sim': {'real_time_factor': 1.0, 'publish_clock': False}},
    }
    assert hosted_cells(hosts[1]) == {
        '/valve_01': {'positioner_controller': {}},
        '/valve_02': {'positioner_controller': {}},
    }
    topics = hosts[-1].parameters['topics']
    assert '/valve_02/actuator/state:positioner_msgs/msg/ActuatorState' in topics
    assert sum(t.startswith(DIAGNOSTICS_TOPIC) for t in topics) == 1


def test_hosts_of_whole_cells_deal_the_cells_out_and_give_sim_time_to_all_but_the_simulators():
    cells = {f'valve_0{k}': {} for k in range(1, 6)}
    hosts = plant_nodes(cells, hosts=2, use_sim_time=True, real_time_factor=2.0)
    assert [h.name for h in hosts] == ['plant_host 1', 'plant_host 2']
    assert all(h.arguments[:3] == CELL_NODES for h in hosts)
    first, second = hosted_cells(hosts[0]), hosted_cells(hosts[1])
    assert list(first) == ['/valve_01', '/valve_03', '/valve_05'] and list(second) == [
        '/valve_02',
        '/valve_04',
    ]
    assert first['/valve_03'] == {
        'actuator_sim': {'real_time_factor': 2.0, 'publish_clock': True},
        'positioner_controller': {'use_sim_time': True},
        'positioner_autotune': {'use_sim_time': True},
    }
    assert not any(
        h.follows_sim_time for h in hosts
    )  # not process-wide: the simulator makes the clock
    one_cell = plant_nodes({'': {'actuator': 'R250 Polna'}}, hosts=1, record='cell.bag')
    assert list(hosted_cells(one_cell[0])) == ['/']
    assert '/actuator/state:positioner_msgs/msg/ActuatorState' in one_cell[1].parameters['topics']
    with pytest.raises(CellError, match='at least one host'):
        plant_nodes(cells, hosts=0)
    with pytest.raises(CellError, match='not both'):
        plant_nodes(cells, hosts=2, by_kind=True)


def test_a_plant_is_hosted_in_whole_cells_one_host_per_core_by_default(monkeypatch):
    monkeypatch.setattr(os, 'cpu_count', lambda: 2)
    cells = {f'valve_0{k}': {} for k in range(1, 6)}
    assert [h.name for h in plant_nodes(cells)] == ['plant_host 1', 'plant_host 2']
    assert [h.name for h in plant_nodes({'valve_01': {}})] == ['plant_host 1']
    monkeypatch.setattr(os, 'cpu_count', lambda: None)  # unknown: one host
    assert [list(hosted_cells(h)) for h in plant_nodes(cells)] == [[f'/{ns}' for ns in cells]]


def test_only_keeps_the_hosts_of_those_kinds_for_this_machines_share_of_a_plant():
    hosts = plant_nodes({'valve_01': {}}, kinds=('positioner_controller', 'positioner_autotune'))
    assert [h.name for h in hosts] == [
        'plant_host positioner_controller',
        'plant_host positioner_autotune',
    ]


def test_a_kinds_params_file_goes_to_the_hosts_of_that_kind():
    files = {'positioner_controller': '/srv/valves/controller.yaml'}
    by_kind = plant_nodes({'valve_01': {}, 'valve_02': {}}, by_kind=True, params_files=files)
    assert ['--params' in h.arguments for h in by_kind] == [False, True, False]
    assert by_kind[1].arguments[-3:] == (
        '--params',
        'positioner_controller',
        '/srv/valves/controller.yaml',
    )
    (whole,) = plant_nodes({'valve_01': {}}, hosts=1, params_files=files)
    assert (
        whole.arguments.count('--params') == 1
        and whole.arguments[-3:] == by_kind[1].arguments[-3:]
    )


def plant_host(*arguments: str) -> subprocess.Popen:
    from ament_index_python.packages import get_package_prefix

    executable = os.path.join(
        get_package_prefix('positioner_bringup'), 'lib', 'positioner_bringup', 'plant_host'
    )
    return subprocess.Popen(
        [executable, *arguments], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


@pytest.mark.parametrize(
    ('arguments', 'reason'),
    [
        (
            ('--params', 'positioner_controller', '/nonexistent/controller.yaml'),
            'no params file /nonexistent/controller.yaml',
        ),
        (
            ('--params', 'positioner_autotune', __file__),
            'positioner_autotune: not a kind this host runs',
        ),
    ],
)
def test_plant_host_refuses_a_params_file_it_cannot_give_in_one_line(
    one_line_exit, arguments, reason
):
    line = one_line_exit(
        plant_host(
            'positioner_controller', '--cell', f'/h_{uuid.uuid4().hex[:6]}', '{}', *arguments
        )
    )
    assert reason in line, line


def test_plant_host_gives_its_nodes_the_params_file_named_and_their_cells_overrides_on_top(
    tmp_path, probe, services, wait
):
    namespace = f'/h_{uuid.uuid4().hex[:6]}'
    mine = tmp_path / 'controller.yaml'
    mine.write_text('/**:\n  ros__parameters:\n    kp: 3.5\n    ti_s: 12.0\n')
    host = plant_host(
        'positioner_controller',
        '--cell',
        namespace,
        '{"positioner_controller": {"ti_s": 7.0}}',
        '--params',
        'positioner_controller',
        str(mine),
    )
    try:
        assert wait(
            lambda: (CONTROLLER_NODE, namespace) in probe.get_node_names_and_namespaces(), 30.0
        )
        # the file's kp, and the cell's override on top of the file's ti_s
        assert services(probe, namespace).get_parameters(CONTROLLER_NODE, 'kp', 'ti_s') == [
            3.5,
            7.0,
        ]
    finally:
        output = stop_plant(host)
    assert host.returncode == 0, output


def test_a_host_of_whole_cells_hands_states_and_drives_over_in_process(probe, fast_probe, wait):
    """The controller of a hosted cell runs on the states its simulator hands it (one wake-up of
    the host's executor a round, positioner_runtime.handover), and the simulator applies the
    drives its controller hands back, not the topics: the loop runs, both subscriptions are still
    on the graph, and what a peer publishes on the cell's topics never reaches either (a stream
    of out-of-range states or of NaN drives would each be refused and counted), though the
    simulator names the peer as a second drive writer.

    How many of the 400 cycles a second it keeps is the machine's to say (a starved host drops
    the oldest states, as the topic's keep-last reader would; seen: 38 of 400 in a window beside
    the suite's other worker): bench_many_cells.py measures that, and this test asks only that
    the loop runs on the states handed over, a quarter of them at the least."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64

    from positioner_runtime.diagnostics import values_of

    namespace = f'/h_{uuid.uuid4().hex[:6]}'
    loops: list[dict[str, str]] = []
    sims: list[dict[str, str]] = []
    loop_name = f'{namespace}/{CONTROLLER_NODE}: control loop'
    sim_name = f'{namespace}/{SIM_NODE}: {SIM_STATUS}'

    def on_diagnostics(msg: DiagnosticArray) -> None:
        loops.extend(values_of(s) for s in msg.status if s.name == loop_name)
        sims.extend(values_of(s) for s in msg.status if s.name == sim_name)

    fast_probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 50)
    forged = fast_probe.create_publisher(
        ActuatorState, f'{namespace}/{STATE_TOPIC}', qos_profile_sensor_data
    )
    forged_drive = fast_probe.create_publisher(
        Float64, f'{namespace}/{DRIVE_TOPIC}', qos_profile_sensor_data
    )
    host = plant_host('actuator_sim', 'positioner_controller', '--cell', namespace, '{}')
    try:
        assert wait(lambda: len(loops) >= 2, 30.0), 'no control loop diagnostics'
        # The probe's graph may learn of the subscriptions after the diagnostics already flow.
        for topic, node in ((STATE_TOPIC, CONTROLLER_NODE), (DRIVE_TOPIC, SIM_NODE)):
            assert wait(
                lambda: (
                    node
                    in {
                        r.node_name
                        for r in probe.get_subscriptions_info_by_topic(f'{namespace}/{topic}')
                    }
                ),
                30.0,
            ), f'the {node} has no {topic} subscription on the graph'
        assert wait(lambda: forged.get_subscription_count() >= 1, 30.0)
        assert wait(lambda: forged_drive.get_subscription_count() >= 1, 30.0)
        since, sims_since = len(loops), len(sims)
        state = ActuatorState(travel_mm=1e6)  # beyond TRAVEL_LIMITS_MM: refused if it came in
        drive = Float64(data=math.nan)  # refused and counted if the simulator took it

        def two_windows_of_forgery() -> bool:
            for _ in range(20):
                forged.publish(state)
                forged_drive.publish(drive)
            return len(loops) >= since + 2 and len(sims) >= sims_since + 2

        assert wait(two_windows_of_forgery, 30.0), 'the diagnostics stopped'
        for window in loops[since:]:
            assert int(window['rejected_states']) == 0, window
            assert 100 <= int(window['cycles']) <= 404, window
        for window in sims[sims_since:]:
            assert window['bad_drive_messages'] == '0', window
        assert sims[-1]['drive_publishers'] == '2', sims[-1]
    finally:
        output = stop_plant(host)
    assert host.returncode == 0, output


def test_a_host_of_more_than_one_simulator_runs_their_physics_compiled_and_one_alone_does_not(
    fast_probe, wait
):
    """A sensor clock of many simulators compiles their physics (ActuatorSim.compile, the same
    bits: test_float_path), which pays for numba's start-up only where the process steps them for
    long; a cell of its own (a plant_host of one) keeps them in Python."""
    from diagnostic_msgs.msg import DiagnosticArray

    from positioner_runtime.diagnostics import values_of

    tag = uuid.uuid4().hex[:6]
    pair, alone = [f'/c_{tag}_{k}' for k in (1, 2)], f'/c_{tag}_alone'
    physics: dict[str, str] = {}
    fast_probe.create_subscription(
        DiagnosticArray,
        DIAGNOSTICS_TOPIC,
        lambda m: physics.update(
            {s.name: values_of(s).get('physics') for s in m.status if s.name.startswith('/c_')}
        ),
        50,
    )
    hosts = [
        plant_host('actuator_sim', '--cell', pair[0], '{}', '--cell', pair[1], '{}'),
        plant_host('actuator_sim', '--cell', alone, '{}'),
    ]
    names = {ns: f'{ns}/{SIM_NODE}: {SIM_STATUS}' for ns in (*pair, alone)}
    try:
        assert wait(lambda: set(names.values()) <= set(physics), 30.0), physics
        # the pair's second simulator compiles them both as it joins the clock
        assert wait(lambda: all(physics[names[ns]] == 'compiled' for ns in pair), 30.0), physics
        assert physics[names[alone]] == 'python', physics
    finally:
        outputs = [stop_plant(host) for host in hosts]
    assert [host.returncode for host in hosts] == [0, 0], outputs


def test_a_hosted_autotune_samples_the_states_handed_over_not_the_topic(probe, fast_probe, wait):
    """In a host of whole cells the autotune's sampler taps the handover while it strokes
    (positioner_runtime.handover): no subscription of its own joins the graph, and states a peer
    publishes on the cell's topic meanwhile (under the controller's drive source, which through a
    subscription would end the experiment: "the actuator left drive source") never reach it; the
    autotune identifies the actuator as Table 2 does."""
    from table2 import table2_t_up

    actuator = 'AT63SR5 Air Torque'
    namespace = f'/h_{uuid.uuid4().hex[:6]}'
    topic = f'{namespace}/{STATE_TOPIC}'
    forged = fast_probe.create_publisher(ActuatorState, topic, qos_profile_sensor_data)
    host = plant_host(
        'actuator_sim',
        'positioner_controller',
        'positioner_autotune',
        '--cell',
        namespace,
        json.dumps({'actuator_sim': {'actuator': actuator}}),
    )
    try:
        assert wait(
            lambda: (
                {SIM_NODE, CONTROLLER_NODE}
                <= {r.node_name for r in probe.get_publishers_info_by_topic(topic)}
                | {r.node_name for r in probe.get_subscriptions_info_by_topic(topic)}
            ),
            30.0,
        ), 'the cell did not come up'
        assert wait(lambda: forged.get_subscription_count() >= 1, 30.0)
        autotune = subprocess.Popen(
            ['positioner', 'autotune', '-n', namespace, '--no-apply', '--json'],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        readers: set[str] = set()
        while autotune.poll() is None:
            # from the very start of the command, states of a peer under CONTROLLER
            forged.publish(ActuatorState(travel_mm=5.0, drive_source=ActuatorState.CONTROLLER))
            readers |= {r.node_name for r in probe.get_subscriptions_info_by_topic(topic)}
            wait(lambda: autotune.poll() is not None, 0.01)
        out, err = autotune.communicate()
        assert autotune.returncode == 0, out + err
        result = json.loads(out)
        assert result['success'], result['message']
        assert result['t_up_s'] == table2_t_up(actuator)
        assert AUTOTUNE_SAMPLER_NODE not in readers, readers
    finally:
        output = stop_plant(host)
    assert host.returncode == 0, output


@pytest.fixture
def plant_file(tmp_path):
    """A mixed three-cell plant file in namespaces of the test's own."""
    tag = uuid.uuid4().hex[:6]
    names = [f'p{tag}_{k}' for k in (1, 2, 3)]
    plant = tmp_path / 'plant.yaml'
    plant.write_text(
        f'{names[0]}: AT63SR5 Air Torque\n'
        f'{names[1]}: {{actuator: R250 Polna, seed: 5}}\n'
        f'{names[2]}: {{stroke_mm: 25, area_cm2: 150, volume_dm3: 0.3, supply_kpa: 300}}\n'
    )
    return plant, names


def start_plant(*options: str) -> subprocess.Popen:
    return subprocess.Popen(
        ['positioner', 'plant', *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop_plant(process: subprocess.Popen) -> str:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=30)
    return output


@pytest.mark.parametrize(
    ('layout', 'processes'),
    [(('--by-kind',), 3), (('--hosts', '2'), 2)],
    ids=['a process per node kind', 'two hosts of whole cells'],
)
def test_a_mixed_plant_comes_up_as_its_cells_with_their_parameters(
    plant_file, probe, fast_probe, services, wait, children_of, layout, processes
):
    plant, names = plant_file
    process = start_plant('--file', str(plant), *layout)
    try:
        expected = {(node, f'/{ns}') for ns in names for node in CELL_NODES}
        samplers = {(AUTOTUNE_SAMPLER_NODE, f'/{ns}') for ns in names}
        assert wait(
            lambda: expected | samplers <= set(probe.get_node_names_and_namespaces()), 60.0
        ), sorted(probe.get_node_names_and_namespaces())
        # ros2 node list (which leaves hidden nodes out) shows exactly the cells' nodes; each
        # autotune's
        # hidden sampler is in its own cell's namespace
        ours = {
            (n, ns) for n, ns in probe.get_node_names_and_namespaces() if ns.lstrip('/') in names
        }
        assert {(n, ns) for n, ns in ours if not n.startswith('_')} == expected
        assert {(n, ns) for n, ns in ours if n.startswith('_')} == samplers
        wanted = {
            f'/{ns}/{t}'
            for ns in names
            for t in (STATE_TOPIC, DRIVE_TOPIC, STATUS_TOPIC, COMMAND_TOPIC)
        }
        # a node is discovered before its topics: under load the last controller's come a moment
        # later
        assert wait(lambda: wanted <= {t for t, _ in probe.get_topic_names_and_types()}, 30.0), (
            sorted(wanted - {t for t, _ in probe.get_topic_names_and_types()})
        )
        assert len(children_of(process.pid)) == processes
        # the simulators of a host (one sensor clock thread) each stream at 400 Hz of their own
        # stamps
        stamps = {ns: [] for ns in names}
        for ns in names:
            fast_probe.create_subscription(
                ActuatorState,
                f'/{ns}/{STATE_TOPIC}',
                lambda m, ns=ns: stamps[ns].append(stamp_s(m.header.stamp)),
                qos_profile_sensor_data,
            )
        assert wait(lambda: all(len(s) > 400 for s in stamps.values()), 30.0), {
            ns: len(s) for ns, s in stamps.items()
        }
        for ns, series in stamps.items():
            assert float(np.median(np.diff(series[-400:]))) == pytest.approx(0.0025, abs=1e-6), ns
        sims = [
            services(probe, f'/{ns}').get_parameters(
                SIM_NODE, 'actuator', 'seed', 'stroke_mm', 'area_cm2'
            )
            for ns in names
        ]
        assert sims == [
            ['AT63SR5 Air Torque', 0, 0.0, 0.0],
            ['R250 Polna', 5, 0.0, 0.0],
            ['', 0, 25.0, 150.0],
        ]
        # the params files of config/ reach every hosted node
        assert services(probe, f'/{names[1]}').get_parameters(
            CONTROLLER_NODE, 'kp', 'status_rate_hz'
        ) == [9.6, 25.0]
        assert services(probe, f'/{names[2]}').get_parameters(AUTOTUNE_NODE, 'basis') == ['both']
    finally:
        output = stop_plant(process)
    assert process.returncode == 0, output
    assert f'plant of 3 cells running: {", ".join(names)}' in output


def test_plant_cells_n_names_them_valve_01_to_n_and_foxglove_serves_them_all(probe, wait):
    process = start_plant('--cells', '2', '--actuators', 'AT63SR5 Air Torque', '--foxglove')
    try:
        expected = {(node, f'/valve_0{k}') for k in (1, 2) for node in CELL_NODES}
        expected.add((FOXGLOVE_NODE, '/'))  # one server for the plant, on the default port
        assert wait(lambda: expected <= set(probe.get_node_names_and_namespaces()), 60.0)
        topics = {f'/valve_0{k}/{STATE_TOPIC}' for k in (1, 2)}

        async def advertised() -> dict:
            async with Client(DEFAULT_PORT) as client:
                await client.until(lambda _message: topics <= client.channels.keys(), 60.0)
                return client.channels

        assert wait(lambda: listening(DEFAULT_PORT), 30.0), f'nothing listens on {DEFAULT_PORT}'
        channels = asyncio.run(advertised())
        assert {channels[t]['schemaName'] for t in topics} == {'positioner_msgs/msg/ActuatorState'}
    finally:
        output = stop_plant(process)
    assert process.returncode == 0, output


@pytest.mark.parametrize(
    'options, message',
    [
        ((), 'give either --cells N or --file PLANT.yaml'),
        (('--cells', '0'), 'at least one cell'),
        (('--cells', '2', '--actuators', 'R250 Polna,Nope'), "cell 'valve_02'"),
        (('--cells', '2', '--only', 'actuator_sim,bag_recorder'), 'node kinds are actuator_sim'),
        (('--cells', '2', '--hosts', '0'), '--hosts must be at least 1, got 0'),
        (('--cells', '2', '--hosts', '2', '--by-kind'), '--by-kind and --hosts are two layouts'),
    ],
)
def test_a_bad_plant_is_refused_before_anything_starts(options, message):
    done = subprocess.run(
        ['positioner', 'plant', *options], capture_output=True, text=True, timeout=60
    )
    assert (
        done.returncode == 2
        and done.stderr.startswith('positioner plant: ')
        and message in done.stderr
    ), done.stderr
    assert 'Traceback' not in done.stderr


def test_a_plant_killed_by_sigkill_leaves_no_host_running(plant_file, wait, children_of, running):
    plant, _ = plant_file
    process = start_plant('--file', str(plant))
    count = whole_cell_hosts(3)  # one a core
    try:
        assert wait(lambda: len(children_of(process.pid)) == count, 30.0), (
            f'the plant did not start its {count} hosts'
        )
        hosts = children_of(process.pid)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
        assert wait(lambda: not any(running(pid) for pid in hosts), 5.0), (
            f'still running 5 s after the kill: {[pid for pid in hosts if running(pid)]}'
        )
    finally:
        for pid in [process.pid, *children_of(process.pid)]:
            if running(pid):
                os.kill(pid, signal.SIGKILL)
        process.communicate(timeout=10)


def test_plant_record_takes_every_cells_topics_into_one_bag(
    plant_file, tmp_path, wait, probe, recorder_reports
):
    import yaml

    plant, names = plant_file
    bag = tmp_path / 'plant.bag'
    recorded = {f'/{ns}/{topic}' for ns in names for topic in (STATE_TOPIC, STATUS_TOPIC)}
    reported = recorder_reports(probe, bag, recorded).first_ns
    process = start_plant('--file', str(plant), '--record', str(bag))
    try:
        # Until the recorder has every cell's streams: one host may come up seconds after another.
        assert wait(lambda: recorded <= reported.keys(), 90.0), (
            f'the recorder reported none of {sorted(recorded - reported.keys())}'
        )
        # the recorder flushes every 0.5 s: its streams are on the disk while it records
        assert wait(lambda: sum(f.stat().st_size for f in bag.iterdir()) > 200_000, 60.0), (
            'nothing recorded'
        )
        metadata = bag / 'metadata.yaml'
        assert not metadata.exists()  # written when the recorder closes the bag
    finally:
        output = stop_plant(process)
    assert process.returncode == 0, output
    info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    for ns in names:
        assert f'/{ns}/{STATE_TOPIC}' in topics and f'/{ns}/{STATUS_TOPIC}' in topics, sorted(
            topics
        )
        offered = topics[f'/{ns}/{STATE_TOPIC}']['topic_metadata']['offered_qos_profiles']
        assert offered and all(q['reliability'] == 'best_effort' for q in offered)
