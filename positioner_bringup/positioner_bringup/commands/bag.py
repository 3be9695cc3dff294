"""``positioner bag repair BAG``: complete a bag a killed recorder left, as ``ros2 bag reindex``
does."""

from __future__ import annotations

import argparse

from positioner_bags import BagError, repair_bag
from positioner_bringup.errors import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'bag',
        help='bag tools: repair a bag a killed recorder left',
        description='Tools for rosbag2 bags.',
    )
    tools = parser.add_subparsers(dest='tool', metavar='TOOL', required=True)
    repair = tools.add_parser(
        'repair',
        help='complete a bag a killed recorder left (as `ros2 bag reindex`)',
        description='Turn what a killed recorder (SIGKILL, power loss) or a damaged disk left '
        'into a complete, indexed bag with metadata.yaml: a sqlite3 database gets its write-ahead '
        'log folded in; an MCAP file cut short or damaged is written anew from every record that '
        'checks (a damaged chunk costs only itself; a kill, the last fraction of a second), and '
        'the file as it was is kept beside it as <name>.orig. A complete bag only gets its '
        'metadata.yaml rebuilt.',
    )
    repair.add_argument(
        'bag', metavar='BAG', help='the bag directory, or its storage file (.mcap, .db3)'
    )
    repair.set_defaults(run=run_repair)


def run_repair(args: argparse.Namespace) -> int:
    try:
        report = repair_bag(args.bag)
    except BagError as err:
        raise CommandError(str(err)) from err
    how = (
        f'written anew from its intact records ({report.bytes_dropped} bytes in '
        f'{report.damaged_parts} damaged or cut-short part{"s" * (report.damaged_parts != 1)} '
        f'skipped; the original kept as {report.original.name})'
        if report.rewritten
        else 'kept as it was'
    )
    print(
        f'{report.bag}: {report.message_count} messages; {report.storage_file.name} {how}; '
        'metadata.yaml written'
    )
    return 0
