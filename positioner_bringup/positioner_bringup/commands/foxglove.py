"""``positioner foxglove``: a Foxglove WebSocket server of the cell's topics until Ctrl-C, or with
``--layout FILE`` the Foxglove layout of one valve written to FILE."""

from __future__ import annotations

import argparse

from positioner_bringup.cell import namespace_path, parameter_args
from positioner_bringup.commands.outputs import add_force_option, command_error
from positioner_bringup.commands import check_port
from positioner_bringup.errors import BridgeError, CellError, CommandError
from positioner_bringup.foxglove_bridge import DEFAULT_HOST, DEFAULT_PORT, exposure_warning
from positioner_runtime.errors import FileError
from positioner_runtime.names import FOXGLOVE_NODE


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'foxglove',
        help='show the cell live in the Foxglove app (a WebSocket server) until Ctrl-C',
        description='Serve the topics of the domain (or of one cell) to the Foxglove app: open '
        'a connection to ws://HOST:PORT. Each topic is a channel with its ROS 2 schema, '
        'subscribed only while a client watches it; the nodes\' parameters are shown. '
        '--allow-writes also lets clients set parameters and call the autotune and signature.',
    )
    add_foxglove_options(parser)
    parser.add_argument(
        '-n', '--namespace', default='', help='show only this cell (default: the whole domain)'
    )
    parser.add_argument(
        '--layout',
        metavar='FILE',
        help="write the Foxglove layout of the cell's valve to FILE (JSON) and exit",
    )
    add_force_option(parser)
    parser.set_defaults(run=run)


def add_foxglove_options(parser: argparse.ArgumentParser) -> None:
    """``--host``, ``--port``, ``--allow-writes``: as ``positioner foxglove`` and ``positioner cell
    --foxglove`` take them."""
    parser.add_argument(
        '--host',
        default=DEFAULT_HOST,
        help=f'address the Foxglove server binds to (default {DEFAULT_HOST}: this machine only; '
        'any other address lets anyone who reaches it see the plant)',
    )
    parser.add_argument(
        '--port', type=int, default=DEFAULT_PORT, help=f'its port (default {DEFAULT_PORT})'
    )
    parser.add_argument(
        '--allow-writes',
        action='store_true',
        help="let Foxglove clients set the nodes' parameters and run the autotune and signature "
        '(write protection still applies); off by default',
    )


def foxglove_parameters(args: argparse.Namespace, namespace: str) -> dict[str, object]:
    """The foxglove_bridge node's parameters from the options; CommandError for a host that is no
    address."""
    try:
        exposure_warning(args.host, args.allow_writes)
    except BridgeError as err:
        raise CommandError(str(err)) from err
    check_port(args.port)
    return {
        'host': args.host,
        'port': args.port,
        'namespace': namespace,
        'allow_writes': args.allow_writes,
    }


def run(args: argparse.Namespace) -> int:
    try:
        namespace = namespace_path(args.namespace) if args.namespace.strip('/') else ''
    except CellError as err:
        raise CommandError(str(err)) from err
    if args.layout:
        from positioner_bringup.foxglove_layout import write_layout

        try:
            write_layout(args.layout, namespace, force=args.force)
        except FileError as err:
            raise command_error(err) from None
        print(f'wrote the Foxglove layout of {namespace or "/"} to {args.layout}')
        return 0
    parameters = foxglove_parameters(args, namespace)
    from positioner_bringup.foxglove_node import main

    return main([FOXGLOVE_NODE, '--ros-args', *parameter_args(parameters)])
