"""``positioner bag info|play|repair BAG``: what a bag holds (as ``ros2 bag info``), its replay (as
``ros2 bag play``), and the completion of a bag a killed recorder left (as ``ros2 bag reindex``).

The facts and the timing are positioner_bags' (``info``, ``playback``; no ROS); this module parses
and prints, and ``play`` hands over to the rclpy shell ``positioner_bringup.player_node``, which is
imported only when a replay is asked for.
"""

from __future__ import annotations

import argparse
import json
import math
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from positioner_bags import BagError, repair_bag
from positioner_bags.info import BagInfo, bag_info
from positioner_bags.playback import PlayOptions, parse_remap
from positioner_bringup.errors import CommandError

if TYPE_CHECKING:
    from positioner_bags.info import TopicInfo

#: ``--clock`` given without a value: /clock at rosbag2's default rate.
DEFAULT_CLOCK_HZ = 40.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'bag',
        help='bag tools: info, play, repair',
        description='Tools for rosbag2 bags.',
    )
    tools = parser.add_subparsers(dest='tool', metavar='TOOL', required=True)
    info = tools.add_parser(
        'info',
        help='what a bag holds (as `ros2 bag info`)',
        description='Print what a bag holds, from its metadata.yaml (or, given a storage file, '
        'from the metadata inside it): storage, files and sizes, duration, start and end, message '
        'count, and per topic its type, count, mean rate, serialization format and the QoS its '
        'publishers offered when it was recorded. Reads only: a bag a killed recorder left (no '
        'metadata.yaml) is named as such, with the command that completes it.',
    )
    info.add_argument(
        'bag', metavar='BAG', help='the bag directory, or its storage file (.mcap, .db3)'
    )
    info.add_argument(
        '--json',
        action='store_true',
        help='print the facts as JSON (times in ns since the epoch; QoS profiles in full)',
    )
    info.set_defaults(run=run_info)
    play = tools.add_parser(
        'play',
        help="publish a bag's messages with their recorded timing (as `ros2 bag play`)",
        description="Publish a bag's messages, as the serialized bytes it holds, at the spacing "
        'of their receive times, each topic with its recorded type and the QoS its publishers '
        'offered (the 400 Hz streams best effort, latched topics transient local). Ctrl-C or '
        'SIGTERM stops it (exit 0); when stdin is the terminal, space pauses and resumes.',
    )
    play.add_argument(
        'bag', metavar='BAG', help='the bag directory, or its storage file (.mcap, .db3)'
    )
    play.add_argument(
        '--rate',
        type=positive,
        default=1.0,
        metavar='R',
        help='play R times as fast as recorded (> 0; default 1)',
    )
    play.add_argument('--loop', action='store_true', help='start over at the end, until stopped')
    play.add_argument(
        '--start-offset',
        type=offset,
        default=0.0,
        metavar='S',
        help="start S seconds after the bag's first message (default 0; also where a loop "
        'starts over)',
    )
    play.add_argument(
        '--topics',
        nargs='+',
        metavar='TOPIC',
        help='replay only these topics, named as in the bag (`positioner bag info` lists them; '
        'name BAG first, as this takes every name after it)',
    )
    play.add_argument(
        '--remap',
        nargs='+',
        default=[],
        metavar='FROM:=TO',
        help='publish a topic, or every topic under a namespace, under another name: '
        '/valve_01:=/valve_02 moves a whole cell, /valve_01/actuator/state:=/state one topic '
        '(absolute names; the first rule that matches a topic applies; name BAG first)',
    )
    play.add_argument(
        '--clock',
        nargs='?',
        type=positive,
        const=DEFAULT_CLOCK_HZ,
        metavar='HZ',
        help="publish the bag's time on clock (/clock, or NAMESPACE/clock with -n: where a "
        f'cell on sim time listens) HZ times a second (default {DEFAULT_CLOCK_HZ:g} when given '
        'without HZ), also while paused',
    )
    play.add_argument(
        '-n',
        '--namespace',
        default='',
        help="namespace of the player node and its clock (the bag's topics keep their recorded "
        'names; --remap renames them)',
    )
    play.add_argument(
        '--wait-for-readers',
        type=offset,
        default=0.0,
        metavar='S',
        help='before the first message, wait up to S seconds until every topic played has a '
        "reader matched (a recorder started beside: a new publisher's discovery can take "
        'seconds, and best-effort messages sent before it are lost; default 0: at once)',
    )
    play.set_defaults(run=run_play)
    repair = tools.add_parser(
        'repair',
        help='complete a bag a killed recorder left (as `ros2 bag reindex`)',
        description='Turn what a killed recorder (SIGKILL, power loss) or a damaged disk left '
        'into a complete, indexed bag with metadata.yaml: a sqlite3 database gets its write-ahead '
        'log folded in; an MCAP file cut short or damaged is written anew from every record that '
        'checks (a damaged chunk costs only itself; a kill, the last fraction of a second), and '
        'the file as it was is kept beside it as <name>.orig. A split bag (<bag>_0, <bag>_1, ...) '
        'has each file taken so: its closed files are kept as they are, the one a kill left open '
        'repaired, and metadata.yaml lists them all. A complete bag only gets its metadata.yaml '
        'rebuilt.',
    )
    repair.add_argument(
        'bag', metavar='BAG', help='the bag directory, or its storage file (.mcap, .db3)'
    )
    repair.set_defaults(run=run_repair)


def positive(text: str) -> float:
    """argparse type of --rate and --clock: a finite number > 0."""
    value = float(text)  # a ValueError reads 'invalid positive value'
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'{text} is not a number > 0')
    return value


def offset(text: str) -> float:
    """argparse type of --start-offset and --wait-for-readers: a finite number of seconds >=
    0."""
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f'{text} is not a number of seconds >= 0')
    return value


def run_info(args: argparse.Namespace) -> int:
    try:
        info = bag_info(args.bag)
    except BagError as err:
        raise CommandError(str(err)) from err
    print(json.dumps(info_document(info), indent=2) if args.json else format_info(info))
    return 0


def run_play(args: argparse.Namespace) -> int:
    from positioner_bringup.player_node import play_bag
    from positioner_runtime.node_main import ignore_stop_signals

    # Signals do nothing but while the replay runs (it stops on them): one arriving as it ends,
    # a terminal's second Ctrl-C, must not turn a clean stop into a KeyboardInterrupt.
    ignore_stop_signals()
    try:
        options = PlayOptions(
            rate=args.rate,
            offset_s=args.start_offset,
            loop=args.loop,
            topics=frozenset(args.topics) if args.topics else None,
            remaps=tuple(parse_remap(spec) for spec in args.remap),
        )
        report = play_bag(
            Path(args.bag),
            options,
            clock_hz=args.clock,
            namespace=args.namespace,
            wait_for_readers_s=args.wait_for_readers,
        )
    except BagError as err:
        raise CommandError(str(err)) from err
    loops = f' in {report.loops_completed} passes' if args.loop else ''
    print(
        f'{args.bag}: {report.messages_sent} messages played{loops}'
        + (' (stopped)' if report.stopped else '')
    )
    return 0


def run_repair(args: argparse.Namespace) -> int:
    try:
        report = repair_bag(args.bag)
    except BagError as err:
        raise CommandError(str(err)) from err
    done = [
        f'{file.storage_file.name} '
        + (
            f'written anew from its intact records ({file.bytes_dropped} bytes in '
            f'{file.damaged_parts} damaged or cut-short part{"s" * (file.damaged_parts != 1)} '
            f'skipped; the original kept as {file.original.name})'
            if file.rewritten and file.original is not None
            else 'kept as it was'
        )
        for file in report.files
    ]
    print(
        f'{report.bag}: {report.message_count} messages; {"; ".join(done)}; metadata.yaml written'
    )
    return 0


# --- formatting ----------------------------------------------------------------------------------
def info_document(info: BagInfo) -> dict[str, Any]:
    """The facts as JSON: times in ns since the epoch (and as local dates), sizes in bytes."""
    return {
        'bag': str(info.path),
        'storage': info.storage,
        'files': [
            {
                'path': str(file.path),
                'size_bytes': file.size_bytes,
                'message_count': file.message_count,
                'start_ns': file.start_ns,
                'duration_ns': file.duration_ns,
            }
            for file in info.files
        ],
        'size_bytes': info.size_bytes,
        'duration_s': info.duration_s,
        'start_ns': info.start_ns,
        'end_ns': info.end_ns,
        'start': date(info.start_ns),
        'end': date(info.end_ns),
        'message_count': info.message_count,
        'compression_format': info.compression_format,
        'compression_mode': info.compression_mode,
        'ros_distro': info.ros_distro,
        'topics': [
            {
                'name': topic.name,
                'type': topic.msgtype,
                'message_count': topic.message_count,
                'rate_hz': topic.rate_hz,
                'serialization_format': topic.serialization_format,
                'offered_qos_profiles': topic.offered_qos_profiles,
            }
            for topic in info.topics
        ],
    }


def date(stamp_ns: int) -> str:
    """A receive time as a local date to the nanosecond, as ``ros2 bag info`` shows it."""
    seconds, nanoseconds = divmod(stamp_ns, 10**9)
    return f'{datetime.fromtimestamp(seconds).astimezone():%b %d %Y %H:%M:%S}.{nanoseconds:09d}'


def stamp(stamp_ns: int) -> str:
    seconds, nanoseconds = divmod(stamp_ns, 10**9)
    return f'{seconds}.{nanoseconds:09d}'


def size(size_bytes: int) -> str:
    """Bytes in binary units, as ``ros2 bag info``."""
    value, unit = float(size_bytes), 'B'
    for larger in ('KiB', 'MiB', 'GiB', 'TiB'):
        if value < 1024:
            break
        value, unit = value / 1024, larger
    return f'{value:.0f} B' if unit == 'B' else f'{value:.1f} {unit}'


def qos_summary(topic: TopicInfo) -> str:
    """Each offered profile as reliability, durability and history depth; 'none recorded'."""
    return (
        '; '.join(
            f'{profile["reliability"]} {profile["durability"]} {profile["history"]} '
            f'{profile["depth"]}'
            for profile in topic.offered_qos_profiles
        )
        or 'none recorded'
    )


def format_info(info: BagInfo) -> str:
    """The facts as ``ros2 bag info`` lays them out, plus a table of the topics."""
    label = '{:<19}'.format
    files = [
        f'{file.path.name}  {size(file.size_bytes)}'
        + (f'  ({file.message_count} messages)' if file.message_count is not None else '')
        for file in info.files
    ]
    compression = (
        f'{info.compression_format} ({info.compression_mode})'
        if info.compression_mode
        else 'none (or inside the MCAP chunks)'
        if info.storage == 'mcap'
        else 'none'
    )
    lines = [label('Files:') + files[0], *(label('') + line for line in files[1:])]
    lines += [
        label('Bag size:') + size(info.size_bytes),
        label('Storage id:') + info.storage,
        label('ROS distro:') + (info.ros_distro or 'not recorded'),
        label('Duration:') + f'{info.duration_s:.3f} s',
        label('Start:') + f'{date(info.start_ns)} ({stamp(info.start_ns)})',
        label('End:') + f'{date(info.end_ns)} ({stamp(info.end_ns)})',
        label('Messages:') + str(info.message_count),
        label('Compression:') + compression,
        'Topic information:',
    ]
    rows = [('topic', 'type', 'count', 'rate Hz', 'format', 'offered QoS')]
    rows += [
        (
            topic.name,
            topic.msgtype,
            str(topic.message_count),
            '-' if topic.rate_hz is None else f'{topic.rate_hz:.1f}',
            topic.serialization_format,
            qos_summary(topic),
        )
        for topic in info.topics
    ]
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    lines += [
        '  '
        + '  '.join(
            cell.rjust(width) if column in (2, 3) else cell.ljust(width)
            for column, (cell, width) in enumerate(zip(row, widths))
        ).rstrip()
        for row in rows
    ]
    return '\n'.join(lines)
