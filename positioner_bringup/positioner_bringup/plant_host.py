"""plant_host: one process running one node kind (simulators, controllers or autotunes) of many cells.

A cell costs most of its CPU in what each process carries besides its node: a DDS participant with
its discovery and receive threads, an executor, an interpreter. A plant host pays that once for all
its cells. Each hosted node is still the node a cell runs, under the cell's namespace, with the same
name, topics, services, actions and parameters: the kind's params file (given to the process with
``--params-file``) and the cell's own overrides (``--cell NAMESPACE JSON``, passed to that node only).

    plant_host actuator_sim --cell /valve_01 '{"actuator": "R250 Polna"}' --cell /valve_02 '{}' \\
        --ros-args --params-file .../config/actuator_sim.yaml

All nodes share one executor of the kind's own choice (``EXECUTOR`` in its node module: the events
executor for simulators and controllers, a multi-threaded one with a thread per autotune for autotunes),
and what the kind's ``HOST_SHARED`` gives (the simulators: one sensor clock thread for all).
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Iterator, Sequence

from rclpy.node import Node

from positioner_bringup.cell import namespace_path, parameter_args
from positioner_bringup.errors import BringupError
from positioner_runtime.node_main import run_nodes

# The node kinds a host runs: executable name (as a cell runs it) -> its node module.
KINDS = {
    'actuator_sim': 'positioner_sim.actuator_sim_node',
    'positioner_controller': 'positioner_controller.controller_node',
    'positioner_autotune': 'positioner_autotune.autotune_node',
}


class HostError(BringupError, RuntimeError):
    """A hosted node could not be built: its cell named."""


def cell_overrides(text: str) -> dict[str, object]:
    """argparse type of a cell's parameters: a JSON object."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f'not JSON: {err}') from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError('must be a JSON object of parameter names and values')
    return value


def hosted_nodes(kind: str, cells: Sequence[tuple[str, dict[str, object]]]) -> Iterator[Node]:
    """The nodes of ``kind``, one per cell, each given its namespace and overrides as its own ROS arguments."""
    module = importlib.import_module(KINDS[kind])
    shared = getattr(module, 'HOST_SHARED', dict)()  # e.g. the simulators' one sensor clock
    for namespace, parameters in cells:
        try:
            cli_args = ['--ros-args', '-r', f'__ns:={namespace_path(namespace)}', *parameter_args(parameters)]
            yield module.NODE(cli_args=cli_args, **shared)
        except (*module.START_ERRORS, RuntimeError) as err:
            raise HostError(f'cell {namespace}: {err}') from err


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='plant_host', description=__doc__.splitlines()[0])
    parser.add_argument('kind', choices=KINDS, help='the node every cell of this host runs')
    parser.add_argument('--cell', nargs=2, action='append', required=True, metavar=('NAMESPACE', 'JSON'),
                        help="a cell: its namespace and its node's parameter overrides (a JSON object)")

    def make_nodes(parsed: argparse.Namespace) -> Iterator[Node]:
        return hosted_nodes(parsed.kind, [(namespace, cell_overrides(text)) for namespace, text in parsed.cell])

    return run_nodes(make_nodes, argv, errors=(HostError, argparse.ArgumentTypeError), parser=parser,
                     executor=lambda parsed: importlib.import_module(KINDS[parsed.kind]).EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
