"""A cell split over two hosts: its probe and simulators here, its controllers and autotunes in
``--control-ns``.

Started by ``bench_two_hosts.sh`` inside the simulators' network namespace. It starts the plant's
simulator host here and its controller and autotune hosts in the other namespace (``ip netns
exec``), waits for the graph to join across the link, then measures for ``--window`` seconds while
every cell is autotuned across the link: each controller's cycles/s and missed cycles (its
/diagnostics), the simulators' late drives, and the state-to-drive latency seen by the simulators'
host (a drive's arrival here minus the stamp of the newest state then: the state's trip to the
controller, its cycle, the drive's trip back). It also checks that no process uses Fast DDS shared
memory (no ``dds.shm`` thread).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64

from positioner_bringup.cell import die_with_parent, plant_nodes
from positioner_msgs.action import Autotune
from positioner_msgs.msg import ActuatorState
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    AUTOTUNE,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
)
from positioner_runtime.processes import stop_processes
from positioner_runtime.timestamps import stamp_s
from positioner_sim.presets import preset_table


def start(command: list[str], netns: str | None) -> subprocess.Popen:
    prefix = ['ip', 'netns', 'exec', netns] if netns else []
    return subprocess.Popen(
        prefix + command,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=die_with_parent(),
    )


def shm_threads(pids: list[int]) -> int:
    """Threads named dds.shm.* (Fast DDS's shared-memory transport) in these processes."""
    count = 0
    for pid in pids:
        for comm in Path(f'/proc/{pid}/task').glob('*/comm'):
            try:
                count += comm.read_text().startswith('dds.shm')
            except OSError:
                pass
    return count


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--control-ns', required=True, help='network namespace of the controllers and autotunes'
    )
    parser.add_argument('--cells', type=int, default=1)
    parser.add_argument('--actuator', default='R250 Polna')
    parser.add_argument('--window', type=float, default=20.0)
    args = parser.parse_args()
    tag = uuid.uuid4().hex[:4]
    namespaces = [f'/link_{tag}_{k:02d}' for k in range(1, args.cells + 1)]
    sim_host, controller_host, autotune_host = plant_nodes(
        {ns: {'actuator': args.actuator} for ns in namespaces}, by_kind=True
    )  # a host per node kind, in the network namespace its kind runs in
    processes = [
        start(sim_host.command(None, False), None),
        start(controller_host.command(None, False), args.control_ns),
        start(autotune_host.command(None, False), args.control_ns),
    ]
    rclpy.init()
    node = rclpy.create_node(f'two_hosts_probe_{tag}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    newest_stamp_s: dict[str, float] = {}
    latencies_s: dict[str, list[float]] = {ns: [] for ns in namespaces}
    windows: dict[str, list[dict[str, str]]] = {}
    recording = [False]

    def on_state(ns):
        def callback(msg: ActuatorState) -> None:
            newest_stamp_s[ns] = stamp_s(msg.header.stamp)

        return callback

    def on_drive(ns):
        def callback(_msg: Float64) -> None:
            if recording[0] and ns in newest_stamp_s:
                latencies_s[ns].append(time.time() - newest_stamp_s[ns])

        return callback

    def on_diagnostics(msg: DiagnosticArray) -> None:
        if recording[0]:
            for status in (
                msg.status
            ):  # '<node>: control loop' of a controller, '<node>: actuator' of a simulator
                node_name, _, part = status.name.partition(': ')
                if part in ('control loop', 'actuator'):
                    windows.setdefault(node_name, []).append(values_of(status))

    for ns in namespaces:
        node.create_subscription(
            ActuatorState, f'{ns}/{STATE_TOPIC}', on_state(ns), qos_profile_sensor_data
        )
        node.create_subscription(
            Float64, f'{ns}/{DRIVE_TOPIC}', on_drive(ns), qos_profile_sensor_data
        )
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 100)
    actions = [ActionClient(node, Autotune, f'{ns}/{AUTOTUNE}') for ns in namespaces]

    def spin_until(predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    try:
        if not spin_until(lambda: all(a.server_is_ready() for a in actions), 60.0):
            print(
                'the autotune servers across the link were not discovered within 60 s',
                file=sys.stderr,
            )
            return 1
        spin_until(lambda: False, 3.0)
        shm = shm_threads([os.getpid(), *(p.pid for p in processes)])
        recording[0] = True
        started = time.monotonic()
        sent = [a.send_goal_async(Autotune.Goal(apply=True)) for a in actions]
        spin_until(lambda: all(f.done() for f in sent), 20.0)
        results = [f.result().get_result_async() for f in sent if f.done() and f.result().accepted]
        spin_until(
            lambda: all(r.done() for r in results) and time.monotonic() - started > args.window,
            180.0,
        )
        recording[0] = False
    finally:
        stop_processes(processes, signal.SIGTERM)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()

    table2 = next(p.t_up_s for p in preset_table() if p.name == args.actuator)
    print(
        f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}; "
        "FASTDDS_BUILTIN_TRANSPORTS="
        f"{os.environ.get('FASTDDS_BUILTIN_TRANSPORTS', '(unset)')}; Fast DDS shared-memory "
        "threads in the probe "
        f'and the three hosts: {shm}'
    )
    ok = True
    for ns, result in zip(namespaces, results):
        r = result.result().result if result.done() else None
        ok &= bool(r and r.success)
        print(
            f'{ns}: autotune across the link '
            + (
                f'succeeded: T_up {r.t_up_s:.3f} s (Table 2 {table2:.2f} s, '
                f'{100 * (r.t_up_s / table2 - 1):+.1f} %), T_down {r.t_down_s:.3f} s, kp '
                f'{r.kp:.3g}, {r.duration_s:.1f} s'
                if r and r.success
                else f"FAILED: {r.message if r else 'no result'}"
            )
        )
        controller = windows.get(f'{ns}/{CONTROLLER_NODE}', [])[1:-1]
        cycles = sum(int(w['cycles']) for w in controller)
        missed = sum(int(w['missed_cycles']) for w in controller)
        sim = windows.get(f'{ns}/{SIM_NODE}', [])[1:-1]
        steps, late = (
            sum(int(w['steps']) for w in sim),
            sum(int(w['late_drive_steps']) for w in sim),
        )
        lat = np.array(latencies_s[ns]) * 1e3
        print(
            f'  controller {cycles / max(1, len(controller)):.1f} cycles/s, missed '
            f'{100 * missed / max(1, cycles + missed):.2f} %'
            f' over {len(controller)} s; simulator late drives {100 * late / max(1, steps):.2f} '
            f'% of {steps} steps'
        )
        if lat.size:
            print(
                '  state-to-drive latency (at the simulators\' host) median '
                f'{np.median(lat):.2f} ms, '
                f'p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms over {lat.size} '
                'drives'
            )
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
