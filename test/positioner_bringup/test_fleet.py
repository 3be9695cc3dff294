"""Fleet commissioning: `positioner autotune --all | --file | -n A -n B`, and the Fleet behind
it."""

from __future__ import annotations

import io
import json
import re
import signal
import subprocess
import uuid

import pytest
from polling import interrupt_when
from rclpy.qos import qos_profile_sensor_data
from table2 import table2_t_up

from positioner_bringup.cell import Cell, cell_nodes
from positioner_bringup.commands.autotune import confirm_stroking
from positioner_bringup.errors import CommandError
from positioner_bringup.fleet import (
    DISCOVERY_SETTLE_S,
    DISCOVERY_TIMEOUT_S,
    CellRun,
    Phase,
    discover_cells,
    table,
    watch_for_cells,
)
from positioner_msgs.msg import ActuatorState
from positioner_msgs.srv import Autotune as AutotuneSrv
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    SIM_NODE,
    STATE_TOPIC,
)

# What a record holds: the cell, then the Autotune response's fields in the interface's order.
RECORD_KEYS = ['namespace', *AutotuneSrv.Response.get_fields_and_field_types()]

FAST = 'AT63SR5 Air Torque'  # T_up 0.11 s: its autotune takes about 3 s
SLOW = 'R1-400 Polna'  # T_up 2.4 s: its autotune about 20 s, time to act in the middle of it
TUNED = ('kp', 'ti_s', 'td_s', 'tr_s', 'x1_mm', 'x2_mm', 'mode')


def test_a_cell_that_never_ran_reports_the_response_defaults_and_its_reason():
    run = CellRun(
        '/valve_09', Phase.DONE, result={'success': False, 'message': 'no autotune action'}
    )
    record = run.record()
    assert list(record) == RECORD_KEYS
    assert (
        record['namespace'] == '/valve_09'
        and record['message'] == 'no autotune action'
        and record['kp'] == 0.0
    )
    lines = table(
        [run, CellRun('/valve_10', Phase.DONE, result={'success': True, 't_up_s': 0.11})]
    ).splitlines()
    assert 'FAILED' in lines[1] and lines[1].endswith('no autotune action')
    assert re.match(r'/valve_10 +ok +0\.110 ', lines[2]) and lines[2].rstrip().endswith('0.0')


def test_discovery_takes_the_namespaces_with_an_autotune_service_of_its_type():
    class Graph:
        def get_service_names_and_types(self):
            return [
                ('/a/autotune', ['positioner_msgs/srv/Autotune']),
                ('/b/c/autotune', ['positioner_msgs/srv/Autotune']),
                ('/a/autotune/_action/send_goal', ['positioner_msgs/action/Autotune_SendGoal']),
                ('/d/autotune', ['std_srvs/srv/Trigger']),
                ('/autotune', ['positioner_msgs/srv/Autotune']),
            ]

    assert discover_cells(Graph()) == ['/', '/a', '/b/c']


class SlowGraph:
    """A graph on a fake clock: cell ``/a``'s autotune service appears at ``a_s``, cell ``/b``'s
    at ``b_s`` (None: never); the cells' nodes at ``nodes_s`` (by default with their services)."""

    def __init__(
        self, a_s: float | None, b_s: float | None, nodes_s: dict[str, float] | None = None
    ) -> None:
        self.now_s, self.services_s = 0.0, {'/a': a_s, '/b': b_s}
        self.nodes_s = nodes_s or self.services_s

    def spin_once(self) -> None:
        self.now_s += 0.1

    def _there(self, appear_s: dict[str, float | None]) -> list[str]:
        return [ns for ns, at_s in appear_s.items() if at_s is not None and self.now_s >= at_s]

    def get_service_names_and_types(self):
        return [
            (f'{ns}/{AUTOTUNE}', ['positioner_msgs/srv/Autotune'])
            for ns in self._there(self.services_s)
        ]

    def get_node_names_and_namespaces(self):
        return [
            (node, ns)
            for ns in self._there(self.nodes_s)
            for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)
        ]


@pytest.mark.parametrize(
    ('a_s', 'b_s', 'found', 'returned_by_s'),
    [
        # nothing for longer than the settle time (a loaded host): still watching, both found
        (
            2 * DISCOVERY_SETTLE_S,
            2 * DISCOVERY_SETTLE_S + 1.0,
            ['/a', '/b'],
            3 * DISCOVERY_SETTLE_S + 1.2,
        ),
        # a second cell within the settle time of the first is waited for
        (0.5, 0.5 + 0.8 * DISCOVERY_SETTLE_S, ['/a', '/b'], 0.5 + 1.8 * DISCOVERY_SETTLE_S + 0.2),
        # a cell later than the settle time is not: the set had settled
        (0.5, 0.5 + 1.5 * DISCOVERY_SETTLE_S, ['/a'], 0.5 + DISCOVERY_SETTLE_S + 0.2),
        # no plant: given up at the timeout
        (None, None, [], DISCOVERY_TIMEOUT_S + 0.2),
    ],
)
def test_all_watches_an_empty_graph_until_its_timeout_and_a_found_one_until_it_settles(
    a_s, b_s, found, returned_by_s
):
    graph = SlowGraph(a_s, b_s)
    assert watch_for_cells(graph, graph.spin_once, clock=lambda: graph.now_s) == found
    assert graph.now_s <= returned_by_s


@pytest.mark.parametrize(
    ('b_s', 'found', 'returned_by_s'),
    [
        # its service discovered long after its nodes: waited for
        (0.5 + 2 * DISCOVERY_SETTLE_S, ['/a', '/b'], 0.5 + 3 * DISCOVERY_SETTLE_S + 0.2),
        # never: the cells found are returned at the timeout
        (None, ['/a'], DISCOVERY_TIMEOUT_S + 0.2),
    ],
)
def test_all_waits_for_the_service_of_a_cell_whose_autotune_node_it_sees(
    b_s, found, returned_by_s
):
    graph = SlowGraph(0.5, b_s, nodes_s={'/a': 0.5, '/b': 0.5})
    assert watch_for_cells(graph, graph.spin_once, clock=lambda: graph.now_s) == found
    assert graph.now_s <= returned_by_s
    assert graph.now_s >= min(returned_by_s - 0.3, DISCOVERY_TIMEOUT_S)


def write_plant(tmp_path, actuators: list[str]) -> tuple[str, list[str]]:
    tag = uuid.uuid4().hex[:6]
    names = [f'f{tag}_{k}' for k in range(1, len(actuators) + 1)]
    plant = tmp_path / 'plant.yaml'
    plant.write_text(
        ''.join(
            f'{ns}: {{actuator: {actuator}, seed: {k}}}\n'
            for k, (ns, actuator) in enumerate(zip(names, actuators))
        )
    )
    return str(plant), names


@pytest.fixture
def plant(tmp_path, probe, wait):
    """``plant(actuators)``: a running plant of these cells (namespaces of the test's own); stopped
    at the end."""
    started = []

    def start(actuators: list[str]) -> tuple[str, list[str]]:
        path, names = write_plant(tmp_path, actuators)
        process = subprocess.Popen(
            ['positioner', 'plant', '--file', path],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        started.append(process)
        expected = {
            (node, f'/{ns}') for ns in names for node in (SIM_NODE, CONTROLLER_NODE, AUTOTUNE_NODE)
        }
        assert wait(lambda: expected <= set(probe.get_node_names_and_namespaces()), 60.0), (
            'the plant did not come up'
        )
        return path, names

    yield start
    for process in started:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)


def autotune(*options: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    """The command as a script runs it: its input not a terminal."""
    return subprocess.run(
        ['positioner', 'autotune', *options],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize(
    ('answer', 'strokes'), [('y\n', True), ('yes\n', True), ('\n', False), ('n\n', False)]
)
def test_all_lists_what_it_found_and_strokes_it_only_on_a_yes_at_the_terminal(answer, strokes):
    stderr = io.StringIO()
    found = ['/valve_1', '/valve_2']
    if strokes:
        confirm_stroking(found, False, Terminal(answer), stderr)
    else:
        with pytest.raises(CommandError, match='not confirmed: no valve was stroked'):
            confirm_stroking(found, False, Terminal(answer), stderr)
    lines = stderr.getvalue().splitlines()
    assert lines[:3] == [
        '--all found 2 cells; each valve strokes over its whole travel:',
        '  /valve_1',
        '  /valve_2',
    ]
    assert lines[3] == 'stroke these 2 valves? [y/N] '


def test_all_at_no_terminal_needs_yes_and_strokes_nothing_without_it(plant, probe, wait):
    _, names = plant([FAST])
    sources: set[int] = set()
    probe.create_subscription(
        ActuatorState,
        f'/{names[0]}/{STATE_TOPIC}',
        lambda msg: sources.add(msg.drive_source),
        qos_profile_sensor_data,
    )
    assert wait(lambda: sources, 10.0), 'no actuator/state'
    done = autotune('--all', '--no-apply')
    assert done.returncode == 2, done.stdout + done.stderr
    assert f'  /{names[0]}\n' in done.stderr
    assert done.stderr.rstrip().endswith('--all strokes every valve it found: confirm with --yes')
    assert 'autotuning' not in done.stdout
    assert sources == {ActuatorState.CONTROLLER}, sources  # the states of the whole command


def test_a_mixed_plant_autotuned_at_once_all_succeed_near_table_2(plant, services, probe):
    path, names = plant([FAST, 'R250 Polna', FAST])
    done = autotune('--file', path, '--json')
    assert done.returncode == 0, done.stdout + done.stderr
    records = json.loads(done.stdout)
    assert [r['namespace'] for r in records] == [f'/{ns}' for ns in names]
    assert all(list(r) == RECORD_KEYS for r in records)
    for record, actuator in zip(records, [FAST, 'R250 Polna', FAST]):
        assert record['success'], record['message']
        assert record['t_up_s'] == table2_t_up(actuator), records
    # applied: each controller has its own cell's settings
    for ns, record in zip(names, records):
        kp, mode = services(probe, f'/{ns}').get_parameters(CONTROLLER_NODE, 'kp', 'mode')
        assert (kp, mode) == (pytest.approx(record['kp']), 'auto')


def test_all_discovers_the_cells_and_concurrency_1_runs_them_one_after_another(plant):
    _, names = plant([FAST, FAST])
    done = autotune('--all', '--yes', '--no-apply', '--concurrency', '1')
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == 'autotuning 2 cells, at most 1 at once', done.stdout
    events = [
        (m.group(1), m.group(2))
        for line in lines
        if (m := re.match(r'  (/\S+) +(waiting for server|done)', line))
    ]
    assert events == [
        (f'/{names[0]}', 'waiting for server'),
        (f'/{names[0]}', 'done'),
        (f'/{names[1]}', 'waiting for server'),
        (f'/{names[1]}', 'done'),
    ], done.stdout
    assert (
        re.search(rf'^/{names[1]} +ok ', done.stdout, re.M) and '2 of 2 succeeded' in done.stdout
    )


@pytest.fixture
def fleet_client():
    """A client node in a context of its own, spun only by the Fleet (in the test's thread)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'fleet_{uuid.uuid4().hex[:6]}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_one_cell_lost_mid_run_and_one_missing_are_reported_failed_and_the_others_succeed(
    plant, fleet_client, probe, services, namespace
):
    from positioner_bringup.fleet import Fleet
    from positioner_msgs.action import Autotune

    _, names = plant([FAST, FAST])
    victim = f'{namespace}_victim'
    with Cell(
        cell_nodes({'actuator': SLOW}), namespace=victim
    ) as cell:  # processes of its own: one to kill
        before = dict(zip(TUNED, services(probe, victim).get_parameters(CONTROLLER_NODE, *TUNED)))
        killed = []

        def on_change(run: CellRun) -> None:
            if run.namespace == victim and run.step >= 3 and not killed:  # mid-run: finding x2
                cell.processes['positioner_sim/actuator_sim'].kill()
                killed.append(run.step)

        ghost = f'{namespace}_ghost'  # no such cell
        node, executor = fleet_client
        runs = Fleet(
            node,
            executor,
            [f'/{ns}' for ns in names] + [victim, ghost],
            goal=Autotune.Goal(apply=True),
            on_change=on_change,
        ).run()
        assert killed, ('the victim never reached step 3', [run.result for run in runs])
        by_namespace = {run.namespace: run for run in runs}
        for ns in names:
            assert by_namespace[f'/{ns}'].success, by_namespace[f'/{ns}'].result
        assert not by_namespace[victim].success
        assert 'no actuator/state' in by_namespace[victim].result['message'], by_namespace[
            victim
        ].result
        assert (
            not by_namespace[ghost].success
            and 'no autotune action' in by_namespace[ghost].result['message']
        )
        # the victim's controller is as it was (the autotune node restored it)
        after = dict(zip(TUNED, services(probe, victim).get_parameters(CONTROLLER_NODE, *TUNED)))
        assert after == before


def test_ctrl_c_cancels_the_running_autotunes_and_their_controllers_are_restored(
    plant, probe, services
):
    _, names = plant([SLOW, SLOW])
    before = {
        ns: services(probe, f'/{ns}').get_parameters(CONTROLLER_NODE, *TUNED) for ns in names
    }
    fleet = subprocess.Popen(  # both at once whatever the host's load: two to cancel
        [
            'positioner',
            'autotune',
            *[a for ns in names for a in ('-n', ns)],
            '--concurrency',
            '2',
            '--json',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    in_manual = lambda: all(  # noqa: E731
        services(probe, f'/{ns}').get_parameters(CONTROLLER_NODE, 'mode') == ['manual']
        for ns in names
    )
    out, err = interrupt_when(fleet, in_manual, 60.0, poll_s=0.2)
    assert fleet.returncode == 130, out + err
    records = json.loads(out)
    assert [r['namespace'] for r in records] == [f'/{ns}' for ns in names]
    assert all(not r['success'] and r['message'].startswith('cancelled') for r in records), records
    for ns in names:
        assert services(probe, f'/{ns}').get_parameters(CONTROLLER_NODE, *TUNED) == before[ns]
