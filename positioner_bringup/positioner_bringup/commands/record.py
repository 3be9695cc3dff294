"""``positioner record``: record the cell's topics into a rosbag2 bag until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse

from positioner_bags import STORAGES, BagError, format_stats
from positioner_bringup.cell import namespace_path
from positioner_bringup.errors import CellError
from positioner_bringup.errors import CommandError
from positioner_bringup.recorder_node import DEFAULT_TOPICS, record


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'record',
        help='record topics into a rosbag2 bag until Ctrl-C',
        description='Record topics, as serialized messages, into a rosbag2 bag (MCAP by default) '
        'that opens '
        'in ros2 bag, Foxglove and any rosbag2 reader. Stops on Ctrl-C or SIGTERM, closing the '
        'bag with everything received, and prints the messages received, written and dropped per '
        'topic.',
    )
    parser.add_argument(
        'topics',
        nargs='*',
        metavar='TOPIC[:TYPE]',
        help='topics to record, relative ones in the namespace; without a type, it is taken from '
        f'the publishers once they appear (default: {" ".join(DEFAULT_TOPICS)})',
    )
    parser.add_argument(
        '-o',
        '--output',
        metavar='BAG',
        default='',
        help='bag directory to create (default: rosbag2_<date>-<time>)',
    )
    add_storage_option(parser)
    parser.add_argument(
        '--compress',
        action='store_true',
        help='zstd: compressed MCAP chunks, or each message in sqlite3',
    )
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag at BAG')
    parser.add_argument(
        '-n', '--namespace', default='', help='namespace of the cell (default: the root)'
    )
    parser.set_defaults(run=run)


def add_storage_option(parser: argparse.ArgumentParser) -> None:
    """``--storage``, for every command that records."""
    parser.add_argument(
        '--storage',
        choices=tuple(STORAGES),
        default='mcap',
        help='storage format of the bag (default: mcap)',
    )


def run(args: argparse.Namespace) -> int:
    try:
        namespace_path(args.namespace)  # refused here, before rclpy would raise it
    except CellError as err:
        raise CommandError(str(err)) from err
    try:
        stats = record(
            output=args.output,
            topics=args.topics or DEFAULT_TOPICS,
            storage=args.storage,
            compress=args.compress,
            overwrite=args.overwrite,
            namespace=args.namespace,
        )
    except BagError as err:
        raise CommandError(str(err)) from err
    print(format_stats(stats))
    return 0
