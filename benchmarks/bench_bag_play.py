"""How faithfully ``positioner bag play`` repeats a cell's 400 Hz spacing, and how fast it can go.

The bag: 60 s of one cell as the recorder writes it (``actuator/state`` and ``actuator/drive`` at
400 Hz with the sensor QoS, ``positioner/status`` at 25 Hz, ``/diagnostics`` at 1 Hz), written by
``positioner_bags.BagWriter``; each state's header stamp is its number on the 2.5 ms grid, its
receive (log) time that plus a recorder's jitter (normal, 0.2 ms; seeded), so the recorded spacing
is not a constant a player could get right by accident. Then, for each ``--rates`` (1 5 10 20),
``positioner bag play BAG --rate R`` runs as a child process while a subscriber in this process
(single-threaded executor, as the recorder: the events executor passes no message info; best
effort, a history of 10 000 so that it is not the one that drops) takes
each state's middleware receive time. Printed per rate: states received and lost (between the
first and the last received: what a subscriber matched late never saw is discovery, not replay),
the speed reached (bag time over wall time between the first and last state), and the difference
between each received spacing and the recorded one divided by the rate (p50 and p99 of its
absolute value, ms); then the highest rate that lost no state. Not a test: it prints. Run:

    source ./env.sh && python benchmarks/bench_bag_play.py [--rates 1 5 10 20] [--keep BAG]
"""

from __future__ import annotations

import argparse
import random
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from positioner_bags import BagWriter
from positioner_bringup.recorder_node import bag_qos
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.names import DIAGNOSTICS_TOPIC, DRIVE_TOPIC, STATE_TOPIC, STATUS_TOPIC
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped
from positioner_runtime.streams import STREAM_QOS

NAMESPACE = '/bench_play'
DURATION_S = 60.0
PERIOD_NS = 2_500_000  # 400 Hz
START_NS = 1_800_000_000_000_000_000
JITTER_S = 0.2e-3
SUBSCRIBER_QOS = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.BEST_EFFORT)
#: How long the player may take beyond the bag's time at that rate (start-up and discovery).
PLAY_MARGIN_S = 60.0


def bag_topic(topic: str) -> str:
    """A cell topic as the bag names it: relative ones in NAMESPACE, /diagnostics as it is."""
    return topic if topic.startswith('/') else f'{NAMESPACE}/{topic}'


def write_bag(path: Path) -> np.ndarray:
    """The 60 s cell bag at ``path``; the log time of each state, ns."""
    rng = random.Random(29)
    reliable = bag_qos(QoSProfile(depth=10))
    states = int(DURATION_S * 1e9 / PERIOD_NS)
    log_ns = np.empty(states, dtype=np.int64)
    with BagWriter(path) as writer:
        for topic, msgtype, qos in (
            (STATE_TOPIC, 'positioner_msgs/msg/ActuatorState', bag_qos(STREAM_QOS)),
            (DRIVE_TOPIC, 'std_msgs/msg/Float64', bag_qos(STREAM_QOS)),
            (STATUS_TOPIC, 'positioner_msgs/msg/PositionerStatus', reliable),
            (DIAGNOSTICS_TOPIC, 'diagnostic_msgs/msg/DiagnosticArray', reliable),
        ):
            writer.add_topic(bag_topic(topic), msgtype, [qos])
        diagnostics = serialize_message(DiagnosticArray(status=[DiagnosticStatus(name='bench')]))
        for index in range(states):
            stamp_ns = START_NS + index * PERIOD_NS
            state = ActuatorState(travel_mm=10.0, drive=0.5)
            state.header.stamp.sec, state.header.stamp.nanosec = divmod(stamp_ns, 10**9)
            log_ns[index] = stamp_ns + 1_000_000 + round(rng.gauss(0.0, JITTER_S) * 1e9)
            writer.write(bag_topic(STATE_TOPIC), serialize_message(state), int(log_ns[index]))
            drive = serialize_message(Float64(data=0.5))
            writer.write(bag_topic(DRIVE_TOPIC), drive, int(log_ns[index]) + 200_000)
            if index % 16 == 0:
                status = serialize_message(PositionerStatus(travel_pct=50.0))
                writer.write(bag_topic(STATUS_TOPIC), status, int(log_ns[index]) + 300_000)
            if index % 400 == 0:
                writer.write(DIAGNOSTICS_TOPIC, diagnostics, int(log_ns[index]) + 400_000)
    return log_ns


class StateListener:
    """(number, middleware receive time ns) of each state, taken from its raw bytes: the header
    stamp is at CDR bytes 4..12."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_listener', context=self.context)
        self.received: list[tuple[int, int]] = []
        self.node.create_subscription(
            ActuatorState, bag_topic(STATE_TOPIC), self._receive, SUBSCRIBER_QOS, raw=True
        )
        self.executor = EXECUTORS['single'](self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=spin_until_stopped, args=(self.executor, self.context, self._stop), daemon=True
        )
        self._thread.start()

    def _receive(self, data: bytes, info: dict) -> None:
        sec, nanosec = struct.unpack_from('<iI', data, 4)
        number = (sec * 10**9 + nanosec - START_NS) // PERIOD_NS
        self.received.append((number, info['received_timestamp']))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)  # before the context it spins on shuts down
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def measure(bag: Path, log_ns: np.ndarray, rate: float, listener: StateListener) -> dict:
    listener.received.clear()
    done = subprocess.run(
        ['positioner', 'bag', 'play', str(bag), '--rate', f'{rate:g}'],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=DURATION_S / rate + PLAY_MARGIN_S,
    )
    if done.returncode != 0:
        sys.exit(f'bag play failed: {done.stderr.strip()}')
    time.sleep(0.5)  # what the middleware still delivers after the player left
    received = np.array(listener.received, dtype=np.int64).reshape(-1, 2)
    numbers, arrival_ns = received[:, 0], received[:, 1]
    span = int(numbers.max() - numbers.min() + 1) if len(numbers) else 0
    consecutive = np.flatnonzero(np.diff(numbers) == 1)
    played = np.diff(arrival_ns)[consecutive] * 1e-6
    recorded = np.diff(log_ns)[numbers[consecutive]] * 1e-6 / rate
    error_ms = np.abs(played - recorded)
    return {
        'rate': rate,
        'received': len(numbers),
        'lost': span - len(np.unique(numbers)),
        'missed_at_start': int(numbers.min()) if len(numbers) else None,
        'speed': (log_ns[numbers.max()] - log_ns[numbers.min()])
        / max(1, arrival_ns.max() - arrival_ns.min()),
        'p50_ms': float(np.percentile(error_ms, 50)),
        'p99_ms': float(np.percentile(error_ms, 99)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 5.0, 10.0, 20.0])
    parser.add_argument('--keep', type=Path, help='write the bag here and keep it')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as workdir:
        bag = args.keep or Path(workdir) / 'cell_60s'
        log_ns = write_bag(bag)
        listener = StateListener()
        try:
            rows = [measure(bag, log_ns, rate, listener) for rate in args.rates]
        finally:
            listener.close()
    print(f'{len(log_ns)} states in {DURATION_S:g} s (400 Hz), drive 400 Hz, status, diagnostics')
    print('rate  received  lost  missed at start  speed reached  |spacing error| p50 ms  p99 ms')
    for row in rows:
        print(
            f'{row["rate"]:>4g}  {row["received"]:>8}  {row["lost"]:>4}  '
            f'{row["missed_at_start"]:>15}  {row["speed"]:>13.2f}  '
            f'{row["p50_ms"]:>22.3f}  {row["p99_ms"]:>6.3f}'
        )
    lossless = [row['rate'] for row in rows if row['lost'] == 0]
    print(f'highest rate without a lost state: {max(lossless) if lossless else "none"}')


if __name__ == '__main__':
    main()
