"""``positioner cell``: actuator_sim, positioner_controller and positioner_autotune until Ctrl-C.

The three nodes share one process (a ``plant_host`` of one cell), so the 400 Hz state and drive
never cross a process boundary; ``--process-per-node`` starts each node as its own process instead,
as ``ros2 launch positioner_bringup cell.launch.py`` does. The recorder is a process of its own
either way.
"""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable

from positioner_bringup.cell import Cell, NodeSpec, cell_nodes, namespace_path, plant_nodes
from positioner_bringup.errors import CellError
from positioner_bringup.errors import CommandError
from positioner_bringup.foxglove_bridge import DEFAULT_HOST, DEFAULT_PORT
from positioner_bringup.commands.actuator_options import (
    actuator_node_parameters,
    add_actuator_options,
)
from positioner_bringup.commands.record import add_storage_option


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'cell',
        help='run a simulated cell (simulator, controller, autotune) until Ctrl-C',
        description='Start the nodes of one cell in one process (or, with '
        '--process-per-node, each as its own process as `ros2 launch '
        'positioner_bringup cell.launch.py` would).',
    )
    add_actuator_options(parser)
    parser.add_argument(
        '-n', '--namespace', default='', help='namespace of the cell, e.g. valve_01'
    )
    parser.add_argument(
        '--real-time-factor', type=float, default=1.0, help='simulated seconds per wall second'
    )
    parser.add_argument(
        '--use-sim-time',
        action='store_true',
        help='simulator publishes <ns>/clock; the others follow it',
    )
    parser.add_argument(
        '--record', metavar='BAG', help='also record the cell into this rosbag2 bag directory'
    )
    add_storage_option(parser)
    add_write_protect_option(parser)
    add_foxglove_option(parser, 'the cell', '`positioner foxglove -n NAMESPACE`')
    parser.add_argument(
        '--process-per-node',
        action='store_true',
        help='each node its own process (default: the three nodes in one process)',
    )
    parser.set_defaults(run=run)


def add_foxglove_option(parser: argparse.ArgumentParser, what: str, as_command: str) -> None:
    """``--foxglove`` of ``cell`` and ``plant``: also serve ``what`` to the Foxglove app."""
    parser.add_argument(
        '--foxglove',
        action='store_true',
        help=f'also serve {what} to the Foxglove app on ws://{DEFAULT_HOST}:{DEFAULT_PORT}, read '
        f'only (as {as_command} does)',
    )


def foxglove_nodes(enabled: bool, namespace: str) -> list[NodeSpec]:
    """The Foxglove server of ``--foxglove`` (none without it), showing ``namespace``'s topics
    ('' the domain's): a process of its own, as the recorder is."""
    if not enabled:
        return []
    return [
        NodeSpec(
            'positioner_bringup',
            'foxglove_bridge',
            {'namespace': namespace},
            follows_sim_time=False,
        )
    ]


def add_write_protect_option(parser: argparse.ArgumentParser) -> None:
    """``--write-protect``, as ``positioner cell`` and ``positioner plant`` take it."""
    parser.add_argument(
        '--write-protect',
        action='store_true',
        help='start every node write protected: each parameter write, autotune and signature '
        'request and drive service is refused (the set point stays operable); it cannot be '
        'lifted while the nodes run',
    )


def check_real_time_factor(value: float) -> float:
    """The --real-time-factor if the simulator takes it (0.01..20), else CommandError before
    anything starts."""
    if not 0.01 <= value <= 20.0:
        raise CommandError(f'--real-time-factor must be in [0.01, 20], got {value:g}')
    return value


def run_until_stopped(make_cell: Callable[[], Cell], running: Callable[[Cell], str]) -> int:
    """Start the cell (or plant), print ``running(cell)``, and run until Ctrl-C or SIGTERM (every
    node gets SIGINT and closes cleanly) or a node dies (CommandError). SIGINT is set explicitly
    too, as a shell starting the runner in the background (`&`) leaves it ignored."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.default_int_handler)
    try:
        with make_cell() as cell:
            print(running(cell), flush=True)
            cell.wait()
    except CellError as err:
        raise CommandError(str(err)) from err
    except KeyboardInterrupt:
        pass
    return 0


def run(args: argparse.Namespace) -> int:
    check_real_time_factor(args.real_time_factor)
    options = {
        'real_time_factor': args.real_time_factor,
        'use_sim_time': args.use_sim_time,
        'record': args.record,
        'storage': args.storage,
        'write_protect': args.write_protect,
    }
    actuator = actuator_node_parameters(args)

    def make_cell() -> (
        Cell
    ):  # run_until_stopped reports a namespace ROS refuses (CellError), in either layout
        foxglove = foxglove_nodes(args.foxglove, namespace_path(args.namespace))
        if args.process_per_node:
            return Cell(
                cell_nodes(actuator, **options) + foxglove,
                namespace=args.namespace,
                use_sim_time=args.use_sim_time,
            )
        return Cell(
            plant_nodes({args.namespace: actuator}, hosts=1, **options) + foxglove,
            use_sim_time=args.use_sim_time,
        )

    return run_until_stopped(
        make_cell,
        lambda cell: (
            f"cell /{args.namespace.strip('/')} running: "
            + ', '.join(cell.processes)
            + ' (Ctrl-C stops)'
        ),
    )
