"""Cost of recording the cell: bag_recorder at 400 Hz ActuatorState + 400 Hz PositionerStatus.

One publisher process sends both topics at 400 Hz (state with sensor QoS, status reliable, as the
cell does) to two subscriber processes at once: the installed ``bag_recorder`` (writing a bag) and,
as the baseline measured in the same run, a plain subscriber that only counts the same serialized
messages with the same QoS. Prints messages/s, the CPU of each process (from /proc, over the
publishing window) and their ratio, and the messages dropped: sent but missing from the bag. Run:
``source ./env.sh && python benchmarks/bench_recorder.py [--duration 300] [--storage sqlite3]
[--compress]``

``--plant N`` measures instead ``positioner record --compression zstd --max-bag-duration S`` of
a whole plant, ``positioner plant --cells N`` (every cell's topics, as ``plant --record`` takes
them), on ROS domain PLANT_DOMAIN (above the tests' 1..201, so that a suite running beside it
sees none of it): the recorder's own counts (dropped by sequence gaps, discarded by a full queue,
received but not written), the states missing in the bag counted by their stamps (each cell's
simulator stamps on a 2.5 ms grid), the files, the recorder's CPU and the bag's size.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from figures import Figure, add_json_option, write_json
from positioner_runtime.names import STATE_TOPIC, STATUS_TOPIC

RATE_HZ = 400.0
TOPICS = (STATE_TOPIC, STATUS_TOPIC)
PLANT_DOMAIN = 215
STATE_PERIOD_NS = 2_500_000
# --plant: the plant's start-up (a process per node kind, discovery) before the recording starts.
PLANT_START_TIMEOUT_S = 120.0


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f'no VmRSS for process {pid}')


def publish(namespace: str, duration_s: float, subscribers: int) -> None:
    """Role `publisher`: wait for the subscribers, send both topics at RATE_HZ on a fixed schedule,
    print what was sent."""
    import rclpy
    from positioner_msgs.msg import ActuatorState, PositionerStatus
    from rclpy.qos import QoSProfile, qos_profile_sensor_data

    rclpy.init()
    node = rclpy.create_node('bench_publisher', namespace=namespace)
    state_pub = node.create_publisher(ActuatorState, TOPICS[0], qos_profile_sensor_data)
    status_pub = node.create_publisher(PositionerStatus, TOPICS[1], QoSProfile(depth=10))
    while (
        min(state_pub.get_subscription_count(), status_pub.get_subscription_count()) < subscribers
    ):
        time.sleep(0.05)
    time.sleep(0.5)
    state, status = (
        ActuatorState(supply_pressure_kpa=400.0),
        PositionerStatus(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2),
    )
    print('publishing', flush=True)
    period_s, sent = 1.0 / RATE_HZ, 0
    started = time.perf_counter()
    while (next_s := sent * period_s) < duration_s:
        delay_s = started + next_s - time.perf_counter()
        if delay_s > 0:
            time.sleep(delay_s)
        stamp = node.get_clock().now().to_msg()
        state.header.stamp = status.header.stamp = stamp
        state.travel_mm, status.travel_pct = 0.001 * sent, 0.01 * (sent % 10000)
        state_pub.publish(state)
        status_pub.publish(status)
        sent += 1
    print(json.dumps({'sent': sent, 'elapsed_s': time.perf_counter() - started}), flush=True)
    time.sleep(0.5)  # let the last reliable samples go out
    node.destroy_node()
    rclpy.shutdown()


def count(namespace: str) -> None:
    """Role `counter` (the baseline): count serialized messages with the recorder's QoS until
    SIGINT."""
    import rclpy
    from positioner_msgs.msg import ActuatorState, PositionerStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from positioner_bringup.recorder_node import BEST_EFFORT_RECORDING, RELIABLE_RECORDING

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_counter', namespace=namespace)
    counts = dict.fromkeys(TOPICS, 0)

    def counter(topic: str):
        def on_message(_data: bytes) -> None:
            counts[topic] += 1

        return on_message

    node.create_subscription(
        ActuatorState, TOPICS[0], counter(TOPICS[0]), BEST_EFFORT_RECORDING, raw=True
    )
    node.create_subscription(
        PositionerStatus, TOPICS[1], counter(TOPICS[1]), RELIABLE_RECORDING, raw=True
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def bag_counts(bag: Path) -> dict[str, int]:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        return {connection.topic: connection.msgcount for connection in reader.connections}


def run(duration_s: float, storage: str, compress: bool) -> list[Figure]:
    """Print the measurements; return the headline figures."""
    from ament_index_python.packages import get_package_prefix

    namespace = f'/bench_{uuid.uuid4().hex[:8]}'
    workdir = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    bag = workdir / 'bag'
    recorder_cmd = [
        str(
            Path(get_package_prefix('positioner_bringup'))
            / 'lib'
            / 'positioner_bringup'
            / 'bag_recorder'
        ),
        '--ros-args',
        '-r',
        f'__ns:={namespace}',
        '-p',
        f'output:={bag}',
        '-p',
        f'storage:={storage}',
        '-p',
        f'compress:={str(compress).lower()}',
        '-p',
        f'topics:=[{", ".join(TOPICS)}]',
    ]
    me = [sys.executable, __file__, '--namespace', namespace]
    recorder = subprocess.Popen(
        recorder_cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    counter = subprocess.Popen(me + ['--role', 'counter'], stdout=subprocess.PIPE, text=True)
    publisher = subprocess.Popen(
        me + ['--role', 'publisher', '--duration', str(duration_s), '--subscribers', '2'],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert publisher.stdout.readline().strip() == 'publishing'
    processes = {'recorder': recorder, 'baseline': counter, 'publisher': publisher}
    cpu_start = {name: cpu_s(process.pid) for name, process in processes.items()}
    rss_start = rss_mb(recorder.pid)
    wall_start = time.perf_counter()
    sent = json.loads(publisher.stdout.readline())
    wall_s = time.perf_counter() - wall_start
    cpu = {name: cpu_s(process.pid) - cpu_start[name] for name, process in processes.items()}
    rss_end = rss_mb(recorder.pid)
    publisher.wait()

    closing = time.perf_counter()
    recorder.send_signal(signal.SIGINT)
    counter.send_signal(signal.SIGINT)
    recorder_out, _ = recorder.communicate(timeout=120)
    close_s = time.perf_counter() - closing
    counted = json.loads(counter.communicate(timeout=30)[0])
    in_bag = bag_counts(bag)
    bag_mb = sum(path.stat().st_size for path in bag.iterdir()) / 1e6

    print(
        f'bench_recorder: {sent["elapsed_s"]:.1f} s at {RATE_HZ:.0f} Hz per topic, storage '
        f'{storage}'
        f'{" + zstd" if compress else ""}, {sent["sent"] / sent["elapsed_s"]:.1f} Hz achieved'
    )
    print(f'{"topic":<20}{"sent":>9}{"in bag":>9}{"dropped":>9}{"baseline":>10}')
    for topic in TOPICS:
        recorded = in_bag.get(f'{namespace}/{topic}', 0)
        print(
            f'{topic:<20}{sent["sent"]:>9}{recorded:>9}'
            f'{sent["sent"] - recorded:>9}{counted[topic]:>10}'
        )
    print('recorder\'s own counts (received, written, dropped by sequence gaps):')
    print('\n'.join('  ' + line for line in recorder_out.strip().splitlines()))
    recorded_total = sum(in_bag.values())
    print(
        f'messages/s: recorder {recorded_total / wall_s:.0f}, baseline '
        f'{sum(counted.values()) / wall_s:.0f}'
    )
    print(
        f'CPU over {wall_s:.1f} s (% of one core): recorder {100 * cpu["recorder"] / wall_s:.1f}, '
        f'baseline {100 * cpu["baseline"] / wall_s:.1f}, ratio '
        f'{cpu["recorder"] / cpu["baseline"]:.2f}; '
        f'publisher {100 * cpu["publisher"] / wall_s:.1f}'
    )
    print(
        f'recorder: {1e6 * cpu["recorder"] / max(recorded_total, 1):.0f} us CPU per message; RSS '
        f'{rss_start:.0f} -> '
        f'{rss_end:.0f} MB; bag {bag_mb:.1f} MB ({1e3 * bag_mb / max(recorded_total, 1):.2f} '
        'kB/message); '
        f'close after SIGINT {close_s:.2f} s'
    )
    for path in bag.iterdir():
        path.unlink()
    bag.rmdir()
    workdir.rmdir()
    dropped = 2 * sent['sent'] - sum(in_bag.get(f'{namespace}/{topic}', 0) for topic in TOPICS)
    return [
        Figure('recorder: messages dropped (sent, not in the bag)', dropped, '== 0'),
        Figure(
            'recorder: CPU, % of one core',
            100 * cpu['recorder'] / wall_s,
            baseline=100 * cpu['baseline'] / wall_s,
        ),
    ]


def stamp_gaps(bag: Path) -> tuple[int, int, int]:
    """(states, states missing by their stamps, cells) of a plant's bag: per cell, every 2.5 ms
    step from its first recorded state to its last that has no state."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        states = [c for c in reader.connections if c.topic.endswith(f'/{STATE_TOPIC}')]
        stamps: dict[str, list[int]] = {c.topic: [] for c in states}
        for connection, _, raw in reader.messages(connections=states):
            stamp = reader.deserialize(raw, connection.msgtype).header.stamp
            stamps[connection.topic].append(stamp.sec * 10**9 + stamp.nanosec)
    missing = 0
    for cell in stamps.values():
        cell.sort()
        missing += sum(
            round((after - before) / STATE_PERIOD_NS) - 1 for before, after in zip(cell, cell[1:])
        )
    return sum(len(cell) for cell in stamps.values()), missing, len(stamps)


def run_plant(duration_s: float, cells: int, storage: str, split_s: float) -> list[Figure]:
    """Record an N-cell plant with zstd for ``duration_s``; print the counts; the figures."""
    from positioner_bringup.recorder_node import DEFAULT_TOPICS

    env = {**os.environ, 'ROS_DOMAIN_ID': str(PLANT_DOMAIN)}
    workdir = Path(tempfile.mkdtemp(prefix='bench_plant_recorder_'))
    bag = workdir / 'plant'
    names = [f'/valve_{number:02d}' for number in range(1, cells + 1)]
    topics = list(
        dict.fromkeys(
            topic if topic.startswith('/') else f'{name}/{topic}'
            for name in names
            for topic in DEFAULT_TOPICS
        )
    )
    plant = subprocess.Popen(
        ['positioner', 'plant', '--cells', str(cells)],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    recorder = None
    try:
        recorder = subprocess.Popen(
            [
                'positioner',
                'record',
                '-o',
                str(bag),
                '--storage',
                storage,
                '--compression',
                'zstd',
                '--max-bag-duration',
                str(split_s),
                *topics,
            ],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Measured from when every cell's state stream is in the bag (the recorder logs it).
        logged: list[str] = []
        reading = threading.Thread(target=lambda: logged.extend(recorder.stderr), daemon=True)
        reading.start()
        streams = {f'recording {name}/{STATE_TOPIC} ' for name in names}
        started = time.monotonic()
        while not all(any(stream in line for line in list(logged)) for stream in streams):
            if time.monotonic() - started > PLANT_START_TIMEOUT_S or recorder.poll() is not None:
                raise RuntimeError(f'the plant or the recorder did not start: {logged[-3:]}')
            time.sleep(0.2)
        cpu_start, wall_start = cpu_s(recorder.pid), time.perf_counter()
        time.sleep(duration_s)
        wall_s = time.perf_counter() - wall_start
        cpu = cpu_s(recorder.pid) - cpu_start
        rss = rss_mb(recorder.pid)
        recorder.send_signal(signal.SIGINT)
        out = recorder.stdout.read()
        recorder.wait(timeout=120)
        reading.join(timeout=10)
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        plant.send_signal(signal.SIGINT)
        try:
            plant.wait(timeout=60)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()
    if recorder.returncode != 0:
        raise RuntimeError(f'the recorder failed: {"".join(logged[-5:])}')
    rows = [line.split() for line in out.strip().splitlines()[1:] if not line.startswith('disc')]
    received = sum(int(row[2]) for row in rows)
    written = sum(int(row[3]) for row in rows)
    sequence_gaps = sum(int(row[4]) for row in rows)
    discarded_line = [line for line in out.splitlines() if line.startswith('discarded')]
    states, missing, recorded_cells = stamp_gaps(bag)
    files = sorted(path for path in bag.iterdir() if path.name != 'metadata.yaml')
    bag_mb = sum(path.stat().st_size for path in files) / 1e6
    dropped = sequence_gaps + (received - written) + missing
    print(
        f'bench_recorder --plant {cells}: {storage} + zstd, split every {split_s:g} s, '
        f'{wall_s:.1f} s measured, {written} messages in {len(files)} files'
    )
    print(
        f'recorder: received {received}, written {written}, dropped by sequence gaps '
        f'{sequence_gaps}, {discarded_line[0] if discarded_line else "none discarded"}'
    )
    print(
        f'states: {states} of {recorded_cells} cells, {missing} missing by their stamps; '
        f'recorder CPU {100 * cpu / wall_s:.1f} % of one core, RSS {rss:.0f} MB; bag '
        f'{bag_mb:.1f} MB ({1e3 * bag_mb / max(written, 1):.3f} kB/message)'
    )
    for path in files:
        path.unlink()
    (bag / 'metadata.yaml').unlink()
    bag.rmdir()
    workdir.rmdir()
    return [
        Figure(f'recorder, {cells}-cell plant, zstd, split: messages dropped', dropped, '== 0'),
        Figure(
            f'recorder, {cells}-cell plant, zstd, split: CPU, % of one core', 100 * cpu / wall_s
        ),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--duration', type=float, default=60.0, help='seconds of publishing (default 60)'
    )
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--compress', action='store_true')
    parser.add_argument(
        '--plant',
        type=int,
        default=0,
        metavar='N',
        help='record `positioner plant --cells N` with zstd instead (see above)',
    )
    parser.add_argument(
        '--split', type=float, default=10.0, metavar='S', help='--plant: --max-bag-duration S'
    )
    parser.add_argument('--role', choices=('publisher', 'counter'), help=argparse.SUPPRESS)
    parser.add_argument('--namespace', help=argparse.SUPPRESS)
    parser.add_argument('--subscribers', type=int, default=2, help=argparse.SUPPRESS)
    add_json_option(parser)
    args = parser.parse_args()
    if args.role == 'publisher':
        publish(args.namespace, args.duration, args.subscribers)
    elif args.role == 'counter':
        count(args.namespace)
    elif args.plant:
        write_json(args.json, run_plant(args.duration, args.plant, args.storage, args.split))
    else:
        write_json(args.json, run(args.duration, args.storage, args.compress))


if __name__ == '__main__':
    main()
