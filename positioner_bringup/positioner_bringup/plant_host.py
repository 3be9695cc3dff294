"""plant_host: one process running some node kinds (simulator, controller, autotune) of many cells.

A cell costs most of its CPU in what each process carries besides its node: a DDS participant with
its discovery and receive threads, an executor, an interpreter, and a wake-up of a receive thread
for every message that crosses from one process to another. A plant host pays the first once for
all its cells; hosting whole cells also saves the last, as the 400 Hz state and drive never leave
the process, and each simulator hands its states to its cell's controller directly, one wake-up
of the executor for all the host's cells a period (:mod:`positioner_runtime.handover`). Each
hosted node is still the node a cell runs, under the cell's namespace, with the same
name, topics, services, actions and parameters: its kind's params file (config/'s, or the one
``--params KIND FILE`` names) and the cell's own overrides (``--cell NAMESPACE JSON``, the JSON an
object of kind -> that node's parameters).

    plant_host actuator_sim positioner_controller positioner_autotune \\
        --cell /valve_01 '{"actuator_sim": {"actuator": "R250 Polna"}}' --cell /valve_02 '{}'

Each node spins on its kind's executor (``EXECUTOR`` in its node module: the events executor for
simulators and controllers, a multi-threaded one with a thread per autotune for autotunes), one per
kind of executor, and the nodes of a kind share what its ``HOST_SHARED`` gives (the simulators
one sensor clock thread, with the controllers the handover of the states).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from rclpy.node import Node

from positioner_bringup.cell import config_path, namespace_path, parameter_args, params_file
from positioner_bringup.errors import HostError
from positioner_runtime.handover import CellHandover
from positioner_runtime.node_main import run_nodes

# The node kinds a host runs: executable name (as a cell runs it) -> its node module.
KINDS = {
    'actuator_sim': 'positioner_sim.actuator_sim_node',
    'positioner_controller': 'positioner_controller.controller_node',
    'positioner_autotune': 'positioner_autotune.autotune_node',
}


#: The kinds whose nodes, hosted together, take the state stream in-process
#: (:mod:`positioner_runtime.handover`).
WHOLE_LOOP = frozenset({'actuator_sim', 'positioner_controller'})


def cell_overrides(text: str) -> dict[str, dict[str, object]]:
    """argparse type of a cell's parameters: a JSON object of node kind -> that node's
    parameters."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f'not JSON: {err}') from err
    if not (
        isinstance(value, dict)
        and all(
            kind in KINDS and isinstance(parameters, dict) for kind, parameters in value.items()
        )
    ):
        raise argparse.ArgumentTypeError(
            f'must be a JSON object of node kinds ({", ".join(KINDS)}) and, '
            'for each, an object of parameter names and values'
        )
    return value


def executor_of(_options: argparse.Namespace, node: Node) -> str:
    """The executor a hosted node spins on: its kind's own."""
    return sys.modules[type(node).__module__].EXECUTOR


def params_path(kind: str, text: str, kinds: Sequence[str]) -> Path:
    """``--params KIND FILE`` checked: a kind this host runs, and a file that exists (a node would
    say less)."""
    if kind not in kinds:
        raise argparse.ArgumentTypeError(
            f'--params {kind}: not a kind this host runs ({", ".join(kinds)})'
        )
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f'--params {kind}: no params file {text}')
    return Path(text)


def hosted_nodes(
    kinds: Sequence[str],
    cells: Sequence[tuple[str, dict[str, dict[str, object]]]],
    params_files: Mapping[str, Path] | None = None,
) -> Iterator[Node]:
    """The nodes of ``kinds`` for each cell, each given its namespace, params file (its kind's in
    ``params_files``, else config/'s) and overrides as its own ROS arguments; cell by cell, so that
    a cell's simulator is up before its controller."""
    modules = {kind: importlib.import_module(KINDS[kind]) for kind in kinds}
    handover = CellHandover() if WHOLE_LOOP <= set(kinds) else None
    shared = {
        kind: module.HOST_SHARED(handover) if hasattr(module, 'HOST_SHARED') else {}
        for kind, module in modules.items()
    }  # one sensor clock; each cell's states handed to its controller in-process
    files = {
        kind: (params_files or {}).get(kind) or config_path(params_file(kind)) for kind in kinds
    }
    for namespace, overrides in cells:
        for kind, module in modules.items():
            try:
                cli_args = [
                    '--ros-args',
                    '--params-file',
                    str(files[kind]),
                    '-r',
                    f'__ns:={namespace_path(namespace)}',
                    *parameter_args(overrides.get(kind, {})),
                ]
                yield module.NODE(cli_args=cli_args, **shared[kind])
            except (*module.START_ERRORS, RuntimeError) as err:
                raise HostError(f'cell {namespace}: {kind}: {err}') from err


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='plant_host', description=__doc__.split('\n\n')[0])
    parser.add_argument(
        'kinds',
        nargs='+',
        choices=KINDS,
        metavar='KIND',
        help=f"the nodes every cell of this host runs: {', '.join(KINDS)}",
    )
    parser.add_argument(
        '--cell',
        nargs=2,
        action='append',
        required=True,
        metavar=('NAMESPACE', 'JSON'),
        help="a cell: its namespace and its nodes' parameter overrides (JSON: kind -> object)",
    )
    parser.add_argument(
        '--params',
        nargs=2,
        action='append',
        default=[],
        metavar=('KIND', 'FILE'),
        help="the params file of KIND's nodes instead of config/'s",
    )

    def make_nodes(parsed: argparse.Namespace) -> Iterator[Node]:
        files = {kind: params_path(kind, text, parsed.kinds) for kind, text in parsed.params}
        return hosted_nodes(
            parsed.kinds,
            [(namespace, cell_overrides(text)) for namespace, text in parsed.cell],
            files,
        )

    return run_nodes(
        make_nodes,
        argv,
        errors=(HostError, argparse.ArgumentTypeError),
        parser=parser,
        executor=executor_of,
    )


if __name__ == '__main__':
    sys.exit(main())
