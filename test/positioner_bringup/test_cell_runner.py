"""The cell runner starts what `ros2 run` would start, with the arguments `ros2 run` would take."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from positioner_bringup.cell import CellError, NodeSpec, cell_nodes, namespace_path, ros_arg_value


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
    command = NodeSpec('positioner_sim', 'actuator_sim', {'actuator': 'AT63SR5 Air Torque'}, 'actuator_sim.yaml') \
        .command('valve_01', use_sim_time=False)
    executable = Path(command[0])
    assert executable.parts[-3:] == ('lib', 'positioner_sim', 'actuator_sim') and os.access(executable, os.X_OK)
    assert command[1:4] == ['--ros-args', '-r', '__ns:=/valve_01']
    params_file = Path(command[command.index('--params-file') + 1])
    assert params_file.name == 'actuator_sim.yaml' and params_file.is_file()
    assert command[-2:] == ['-p', "actuator:='AT63SR5 Air Torque'"]


def test_sim_time_makes_the_simulator_publish_the_clock_and_the_others_follow_it():
    nodes = cell_nodes({'actuator': 'R250 Polna'}, real_time_factor=2.0, use_sim_time=True)
    assert [n.executable for n in nodes] == ['actuator_sim', 'positioner_controller', 'positioner_autotune']
    assert nodes[0].parameters == {'actuator': 'R250 Polna', 'real_time_factor': 2.0, 'publish_clock': True}
    assert '-p' in (cmd := nodes[1].command('', use_sim_time=True)) and 'use_sim_time:=true' in cmd


def test_a_missing_executable_is_reported_with_its_path():
    with pytest.raises(CellError, match='not installed'):
        NodeSpec('positioner_sim', 'no_such_node').command('', use_sim_time=False)
