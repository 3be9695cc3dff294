"""How long a cell takes to reach a node that waits for it, with Fast DDS's default participant
announcements (every 3 s) and with ``positioner_bringup/config/fast_discovery.xml`` (every 0.25 s).

Each start runs in a process of its own, as the variable must be set before the first participant
is made: a node subscribes to the cell's ``positioner/status``, then a cell of AT63SR5 starts (a
process per node, as ``Cell`` starts it) and the time until the first status without stale input
arrives is printed. The two profiles take turns, ``--starts`` each, on a ROS domain of their own
(``--domain``), localhost only. Run: ``source ./env.sh && python benchmarks/bench_discovery.py
[--starts 10] [--domain 96]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import Figure, add_json_option, write_json

from positioner_bringup.cell import FAST_DISCOVERY_PROFILE, config_path

#: Fast DDS's defaults, as a profile: ``FASTRTPS_DEFAULT_PROFILES_FILE`` names a file either way,
#: so that a value already in the environment is never used.
DEFAULT_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="defaults" is_default_profile="true"><rtps/></participant>
</profiles>
"""
TIMEOUT_S = 30.0


def one_start() -> None:
    """Role `start`: print the seconds from starting the cell to its first non-stale status."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from positioner_bringup.cell import Cell, cell_nodes
    from positioner_msgs.msg import PositionerStatus
    from positioner_runtime.names import STATUS_TOPIC

    rclpy.init()
    node = rclpy.create_node('bench_discovery')
    arrived = threading.Event()
    node.create_subscription(
        PositionerStatus,
        f'/bench_discovery/{STATUS_TOPIC}',
        lambda msg: None if msg.stale_input else arrived.set(),
        10,
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    started = time.monotonic()
    with Cell(cell_nodes({'actuator': 'AT63SR5 Air Torque'}), namespace='/bench_discovery'):
        took_s = time.monotonic() - started if arrived.wait(TIMEOUT_S) else float('nan')
    print(json.dumps({'took_s': took_s}), flush=True)


def start(profile: Path, domain: int) -> float:
    env = {
        **os.environ,
        'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile),
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    }
    done = subprocess.run(
        [sys.executable, __file__, '--role', 'start'],
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S + 30.0,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith('{')]
    if done.returncode != 0 or not lines:
        raise SystemExit(f'a start failed (exit {done.returncode}): {done.stderr[-2000:]}')
    return json.loads(lines[-1])['took_s']


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--role', choices=['start'], help=argparse.SUPPRESS)
    parser.add_argument('--starts', type=int, default=10, help='starts of each profile (10)')
    parser.add_argument('--domain', type=int, default=96, help='ROS domain of the runs (96)')
    add_json_option(parser)
    args = parser.parse_args()
    if args.role == 'start':
        one_start()
        return
    with tempfile.TemporaryDirectory() as folder:
        default_profile = Path(folder) / 'defaults.xml'
        default_profile.write_text(DEFAULT_PROFILE)
        profiles = {
            'default (3 s)': default_profile,
            f'{FAST_DISCOVERY_PROFILE} (0.25 s)': config_path(FAST_DISCOVERY_PROFILE),
        }
        took: dict[str, list[float]] = {name: [] for name in profiles}
        for _ in range(args.starts):
            for name, profile in profiles.items():
                took[name].append(start(profile, args.domain))
    print(f'{"announcements":<30} {"median s":>9} {"min s":>7} {"max s":>7} {"over 2 s":>9}')
    for name, values in took.items():
        slow = sum(value > 2.0 or math.isnan(value) for value in values)
        print(
            f'{name:<30} {statistics.median(values):9.2f} {min(values):7.2f} {max(values):7.2f}'
            f' {slow:>5d}/{len(values)}'
        )
    default, fast = (statistics.median(values) for values in took.values())
    print(f'median ratio fast / default: {fast / default:.2f}')
    write_json(
        args.json,
        [
            Figure('cell reached, fast discovery, median (s)', fast, '<= 2', default),
        ],
    )


if __name__ == '__main__':
    main()
