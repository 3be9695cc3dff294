"""The cell runner starts what `ros2 run` would start, with the arguments `ros2 run` would take."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from positioner_bringup.cell import (
    NodeSpec,
    cell_nodes,
    namespace_path,
    plant_nodes,
    ros_arg_value,
)
from positioner_bringup.errors import CellError
from positioner_runtime.names import AUTOTUNE_NODE, CLOCK_TOPIC, CONTROLLER_NODE, SIM_NODE


def test_parameter_values_are_written_as_ros_args_yaml():
    assert ros_arg_value(True) == 'true'
    assert ros_arg_value(2.5) == '2.5'
    assert ros_arg_value([20.0, 100.0]) == '[20.0,100.0]'
    assert ros_arg_value("R1-400 Polna") == "'R1-400 Polna'"
    assert ros_arg_value("it's") == "'it''s'"


def test_namespaces_are_absolute():
    assert namespace_path('valve_01') == '/valve_01'
    assert namespace_path('/a/b/') == '/a/b'
    assert namespace_path('') == '/'


def test_each_node_is_its_installed_executable_under_lib_package():
    command = NodeSpec(
        'positioner_sim', 'actuator_sim', {'actuator': 'AT63SR5 Air Torque'}, 'actuator_sim.yaml'
    ).command('valve_01', use_sim_time=False)
    executable = Path(command[0])
    assert executable.parts[-3:] == ('lib', 'positioner_sim', 'actuator_sim') and os.access(
        executable, os.X_OK
    )
    assert command[1:4] == ['--ros-args', '-r', '__ns:=/valve_01']
    params_file = Path(command[command.index('--params-file') + 1])
    assert params_file.name == 'actuator_sim.yaml' and params_file.is_file()
    assert command[-2:] == ['-p', "actuator:='AT63SR5 Air Torque'"]


def test_sim_time_makes_the_simulator_publish_the_clock_and_the_others_follow_it():
    nodes = cell_nodes({'actuator': 'R250 Polna'}, real_time_factor=2.0, use_sim_time=True)
    assert [n.executable for n in nodes] == [
        'actuator_sim',
        'positioner_controller',
        'positioner_autotune',
    ]
    assert nodes[0].parameters == {
        'actuator': 'R250 Polna',
        'real_time_factor': 2.0,
        'publish_clock': True,
    }
    assert '-p' in (cmd := nodes[1].command('', use_sim_time=True)) and 'use_sim_time:=true' in cmd


def test_on_sim_time_the_recorder_follows_its_cells_clock_and_one_of_several_cells_is_refused():
    """The suite's nodes follow their cell's clock themselves; the recorder, rosbag2's kind of
    node, by a remap of /clock: its cell's (relative, in its namespace) or, recording one cell of
    a plant from the root, that cell's."""
    recorder = cell_nodes({}, use_sim_time=True, record='run.bag')[-1]
    cmd = recorder.command('valve_01', use_sim_time=True)
    assert cmd[cmd.index('/clock:=clock') - 1] == '-r' and CLOCK_TOPIC == 'clock'
    assert '/clock:=clock' not in recorder.command('valve_01', use_sim_time=False)
    (_, plant_recorder) = plant_nodes({'valve_01': {}}, hosts=1, record='run.bag')
    assert '/clock:=/valve_01/clock' in plant_recorder.command(None, use_sim_time=True)
    with pytest.raises(CellError, match='their own simulator.s clock'):
        plant_nodes({'a': {}, 'b': {}}, use_sim_time=True, record='run.bag')


def test_a_missing_executable_is_reported_with_its_path():
    with pytest.raises(CellError, match='not installed'):
        NodeSpec('positioner_sim', 'no_such_node').command('', use_sim_time=False)


@pytest.mark.ros
@pytest.mark.skipif(
    not sys.platform.startswith('linux'), reason='the nodes die with the runner by Linux prctl'
)
@pytest.mark.parametrize(
    ('layout', 'processes'),
    [((), 2), (('--process-per-node',), 4)],
    ids=['one process and the recorder', 'process per node'],
)
def test_a_cell_killed_by_sigkill_leaves_no_node_running_and_its_recorder_closes_the_bag(
    tmp_path, wait, children_of, running, layout, processes
):
    bag = tmp_path / 'cell.bag'
    cell = subprocess.Popen(
        [
            'positioner',
            'cell',
            '-n',
            f'/kill_{uuid.uuid4().hex[:6]}',
            '--actuator',
            'AT63SR5 Air Torque',
            '--record',
            str(bag),
            '--storage',
            'sqlite3',
            *layout,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert wait(lambda: len(children_of(cell.pid)) == processes, 30.0), (
            f'the cell did not start its {processes} processes'
        )
        nodes = children_of(cell.pid)
        assert wait(lambda: bag.exists(), 30.0), 'the recorder did not start'
        cell.send_signal(signal.SIGKILL)
        cell.wait(timeout=10)
        killed = time.monotonic()
        assert wait(lambda: not any(running(pid) for pid in nodes), 2.0), (
            f'still running 2 s after the kill: {[pid for pid in nodes if running(pid)]}'
        )
        print(
            f'\nall {processes} processes ended {time.monotonic() - killed:.2f} s after the '
            'SIGKILL of the cell'
        )
    finally:
        for pid in [cell.pid, *children_of(cell.pid)]:
            if running(pid):
                os.kill(pid, signal.SIGKILL)
    # SIGTERM from the kernel let the recorder close its bag: complete, with metadata.
    assert wait(lambda: (bag / 'metadata.yaml').exists(), 10.0)


@pytest.mark.ros
@pytest.mark.parametrize(
    'layout', [(), ('--process-per-node',)], ids=['one process', 'process per node']
)
def test_a_cell_on_sim_time_has_the_simulator_make_the_clock_and_the_others_follow_it(
    probe, services, wait, layout
):
    from rosgraph_msgs.msg import Clock

    from positioner_runtime.processes import stop_processes

    namespace = f'/sim_time_{uuid.uuid4().hex[:6]}'
    cell = subprocess.Popen(
        [
            'positioner',
            'cell',
            '-n',
            namespace,
            '--actuator',
            'R250 Polna',
            '--use-sim-time',
            '--real-time-factor',
            '2',
            *layout,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        calls = services(probe, namespace)
        assert calls.get_parameters(
            SIM_NODE, 'use_sim_time', 'publish_clock', 'real_time_factor'
        ) == [False, True, 2.0]
        assert calls.get_parameters(CONTROLLER_NODE, 'use_sim_time') == [True]
        assert calls.get_parameters(AUTOTUNE_NODE, 'use_sim_time') == [True]
        clocks: list[float] = []
        probe.create_subscription(
            Clock,
            f'{namespace}/{CLOCK_TOPIC}',
            lambda m: clocks.append(m.clock.sec + 1e-9 * m.clock.nanosec),
            10,
        )
        assert wait(lambda: len(clocks) > 10, 20.0), f'no {namespace}/{CLOCK_TOPIC}'
        assert probe.count_publishers('/clock') == 0  # the cell's own clock, none on /clock
    finally:
        stop_processes([cell])
    assert cell.returncode == 0, cell.stdout.read()
