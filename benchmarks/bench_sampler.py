"""The autotune's sampler, per 400 Hz state: its take of ``actuator/state`` and its identifier.

Take: one simulator publishes ``actuator/state`` at 400 Hz, and two reader processes take it at
the same time, each on an events executor as the sampler spins: one as rclpy's message (the
sampler's take before), one as the middleware's bytes read by ``positioner_runtime.cdr`` (the
sampler's take now). Each reader's CPU over the same ``--window`` seconds, per state taken, and
their ratio are the figures; both read the fields the sampler reads.

Identifier: Algorithm 1 on a simulated AT63SR5 in virtual time, the CPU of ``Identifier.update``
per sample, with the trace's look-up and trailing mean as they are (plain Python) and, as the
baseline in the same run, as numpy's ``searchsorted`` and ``mean``, which they replaced. The two
must agree on the result.

    python benchmarks/bench_sampler.py [--window 15] [--settle 5] [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from figures import Figure, add_json_option, write_json

from positioner_autotune.identification import machine
from positioner_autotune.identification.trace import Trace
from positioner_lab.virtual import identify_actuator
from positioner_sim.presets import load_preset

ACTUATOR = 'AT63SR5 Air Torque'
READERS = ('typed', 'bytes')
#: Interleaved rounds of identifications with each trace.
ROUNDS = 3


def read(kind: str, namespace: str, settle_s: float, window_s: float) -> None:
    """A reader process: take the states as ``kind`` for settle + window seconds; print the
    states taken and the CPU seconds of the window."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from positioner_autotune.autotune_node import SAMPLE_QOS
    from positioner_msgs.msg import ActuatorState
    from positioner_runtime.cdr import state_sample
    from positioner_runtime.names import STATE_TOPIC
    from positioner_runtime.timestamps import stamp_s

    rclpy.init()
    node = rclpy.create_node(f'bench_sampler_{kind}', namespace=namespace)
    taken = [0]

    def on_state(msg) -> None:
        sample = state_sample(msg) if kind == 'bytes' else msg
        stamp_s(sample.header.stamp)
        sample.travel_mm, sample.chamber_pressure_kpa, sample.drive_source
        taken[0] += 1

    node.create_subscription(ActuatorState, STATE_TOPIC, on_state, SAMPLE_QOS, raw=kind == 'bytes')
    executor = EventsExecutor()
    executor.add_node(node)
    end_settle = time.monotonic() + settle_s
    while time.monotonic() < end_settle:
        executor.spin_once(timeout_sec=0.1)
    cpu_before, taken_before = cpu_s(), taken[0]
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    print(taken[0] - taken_before, cpu_s() - cpu_before, flush=True)


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def measure_takes(settle_s: float, window_s: float) -> dict[str, tuple[int, float]]:
    """Both readers beside one simulator: {kind: (states taken, CPU seconds)}."""
    from ament_index_python.packages import get_package_prefix

    namespace = f'/bench_sampler_{uuid.uuid4().hex[:8]}'
    sim = subprocess.Popen(
        [
            str(Path(get_package_prefix('positioner_sim')) / 'lib/positioner_sim/actuator_sim'),
            '--ros-args',
            '-r',
            f'__ns:={namespace}',
            '-p',
            f'actuator:={ACTUATOR}',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        readers = {
            kind: subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    '--reader',
                    kind,
                    '--namespace',
                    namespace,
                    '--settle',
                    str(settle_s),
                    '--window',
                    str(window_s),
                ],
                stdout=subprocess.PIPE,
                text=True,
            )
            for kind in READERS
        }
        results = {}
        for kind, reader in readers.items():
            output, _ = reader.communicate(timeout=settle_s + window_s + 60.0)
            taken, cpu = output.split()
            results[kind] = (int(taken), float(cpu))
        return results
    finally:
        sim.send_signal(2)
        sim.wait(timeout=30)


class NumpyTrace(Trace):
    """The baseline: the look-up and trailing mean as numpy calls."""

    def after(self, t_s: float) -> int:
        return int(np.searchsorted(self.t, t_s, side='right'))

    def trailing_mean(self, values: np.ndarray, t_s: float, window_s: float) -> float:
        return float(values[min(self.after(t_s - window_s), self.n - 1) :].mean())


def update_cost_us(trace: type[Trace], runs: int) -> tuple[float, object]:
    """CPU microseconds per ``Identifier.update`` over ``runs`` identifications, and the last
    result; ``trace`` is the trace class the record uses."""
    update, record_trace = machine.Identifier.update, machine.Record.__init__
    spent, calls = [0.0], [0]

    def timed(self, *args):
        started = time.thread_time()
        request = update(self, *args)
        spent[0] += time.thread_time() - started
        calls[0] += 1
        return request

    def with_trace(self, config) -> None:
        record_trace(self, config)
        self.trace = trace()

    machine.Identifier.update, machine.Record.__init__ = timed, with_trace
    try:
        result = None
        for seed in range(runs):
            result = identify_actuator(load_preset(ACTUATOR), seed=seed)
    finally:
        machine.Identifier.update, machine.Record.__init__ = update, record_trace
    return 1e6 * spent[0] / calls[0], result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--window', type=float, default=15.0, help='seconds measured')
    parser.add_argument('--settle', type=float, default=5.0, help='seconds before the window')
    parser.add_argument('--runs', type=int, default=5, help='identifications timed')
    parser.add_argument('--reader', choices=READERS, help=argparse.SUPPRESS)
    parser.add_argument('--namespace', help=argparse.SUPPRESS)
    add_json_option(parser)
    args = parser.parse_args()
    if args.reader is not None:
        read(args.reader, args.namespace, args.settle, args.window)
        return
    print(f'{os.cpu_count()} cores, load average {", ".join(f"{v:.2f}" for v in os.getloadavg())}')
    takes = measure_takes(args.settle, args.window)
    per_state = {kind: 1e6 * cpu / max(taken, 1) for kind, (taken, cpu) in takes.items()}
    for kind, (taken, cpu) in takes.items():
        print(
            f'take as {kind:5s}: {taken} states in {args.window:g} s, '
            f'{per_state[kind]:.1f} us CPU per state (the reader process)'
        )
    take_ratio = per_state['bytes'] / per_state['typed']
    print(
        f'bytes / typed: {take_ratio:.2f}, '
        f'{per_state["typed"] - per_state["bytes"]:.1f} us less per state'
    )
    update_cost_us(Trace, 1)  # warm-up: the first run's first calls cost several times more
    costs: dict[type[Trace], list[float]] = {Trace: [], NumpyTrace: []}
    for _ in range(ROUNDS):  # interleaved
        for trace in costs:
            cost_us, result = update_cost_us(trace, args.runs)
            costs[trace].append(cost_us)
            if trace is Trace:
                ours = result
            else:
                reference = result
    ours_us, numpy_us = (statistics.median(costs[trace]) for trace in (Trace, NumpyTrace))
    if repr(ours) != repr(reference):
        sys.exit(f'the two traces disagree: {ours} against {reference}')
    print(
        f'Identifier.update, {ACTUATOR}, {ROUNDS} x {args.runs} runs, median: '
        f'{ours_us:.1f} us a sample '
        f'(numpy look-ups: {numpy_us:.1f} us; ratio {ours_us / numpy_us:.2f}), same result'
    )
    write_json(
        args.json,
        [
            Figure('sampler take, us per state', per_state['bytes'], '', per_state['typed']),
            Figure('sampler take, bytes / typed', take_ratio, '< 1'),
            Figure('Identifier.update, us per sample', ours_us, '', numpy_us),
            Figure('Identifier.update, ours / numpy', ours_us / numpy_us, '< 1'),
        ],
    )


if __name__ == '__main__':
    main()
