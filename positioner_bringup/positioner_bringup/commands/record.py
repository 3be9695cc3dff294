"""``positioner record``: record the cell's topics into a rosbag2 bag until Ctrl-C or SIGTERM."""

from __future__ import annotations

import argparse

from positioner_bags import STORAGES, BagError, format_stats
from positioner_bringup.cell import namespace_path
from positioner_bringup.commands.bag import positive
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
        'topic_names',
        nargs='*',
        metavar='TOPIC[:TYPE]',
        help='topics to record, exact names, relative ones in the namespace; without a type, it '
        'is taken from the publishers once they appear (default, unless --topics is given: '
        f'{" ".join(DEFAULT_TOPICS)})',
    )
    parser.add_argument(
        '--topics',
        metavar='REGEX',
        default='',
        help='record also every topic whose whole absolute name matches the regular expression '
        "REGEX (Python re; e.g. '/valve_0[1-4]/.*'), found in the graph as it appears",
    )
    parser.add_argument(
        '--exclude',
        metavar='REGEX',
        default='',
        help='record no topic whose whole absolute name matches the regular expression REGEX, '
        "named or matched by --topics (e.g. '.*/actuator/drive')",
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
        '--compression',
        choices=('none', 'zstd'),
        default='none',
        help='zstd: compressed MCAP chunks (as rosbag2\'s zstd storage presets; every MCAP '
        'reader opens them), or each message compressed in sqlite3 (as rosbag2\'s '
        '--compression-mode message) (default: none)',
    )
    parser.add_argument(
        '--max-bag-duration',
        type=positive,
        default=0.0,
        metavar='S',
        help='split the bag: a new storage file (<bag>_0, <bag>_1, ...) once the open one holds '
        'S seconds of messages (default: no split)',
    )
    parser.add_argument(
        '--max-bag-size',
        type=positive,
        default=0.0,
        metavar='MB',
        help='split the bag: a new storage file once the open one reaches MB megabytes (10^6 '
        'bytes; MCAP counts its pending chunk uncompressed) (default: no split)',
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
            topics=args.topic_names or (() if args.topics else DEFAULT_TOPICS),
            regex=args.topics,
            exclude_regex=args.exclude,
            storage=args.storage,
            compress=args.compression == 'zstd',
            max_bag_duration=args.max_bag_duration,
            max_bag_size=round(args.max_bag_size * 1e6),
            overwrite=args.overwrite,
            namespace=args.namespace,
        )
    except BagError as err:
        raise CommandError(str(err)) from err
    print(format_stats(stats))
    return 0
