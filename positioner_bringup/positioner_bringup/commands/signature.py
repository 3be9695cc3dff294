"""``positioner signature``: the valve signature test of a running cell (its autotune node's 'signature' service)."""
from __future__ import annotations

import argparse
import json
import math
import signal

import numpy as np

from positioner_autotune.signature import Branch, SignatureReport
from positioner_bringup.cell import CellError, namespace_path
from positioner_bringup.cli import CommandError

#: The response's scalar fields, in the order they print; the JSON keys.
FIELDS = ('success', 'message', 'duration_s', 'x1_mm', 'x2_mm', 'ramp_kpa_s', 'hysteresis_pct', 'friction_kpa',
          'friction_n', 'bench_low_kpa', 'bench_high_kpa', 'travel_start_kpa', 'travel_end_kpa', 'absent_reason')


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'signature', help='valve signature test of a running cell: friction, hysteresis band, bench range',
        description='Take the cell to MANUAL, ramp the chamber pressure slowly over the whole travel and back '
                    '(open loop), restore the controller; print the loop\'s figures.')
    parser.add_argument('-n', '--namespace', default='', help='namespace of the cell')
    parser.add_argument('--ramp-kpa-s', type=non_negative, default=0.0,
                        help='pressure ramp rate, kPa/s (default 0: the supply pressure over 60 s)')
    parser.add_argument('--area-cm2', type=non_negative, default=0.0,
                        help='diaphragm area, for the friction in N (default 0: unknown)')
    parser.add_argument('--json', action='store_true', help='print one JSON object (keys = response fields; NaN = null)')
    parser.add_argument('--plot', metavar='FILE.png', help='draw the loop (travel vs chamber pressure) here')
    parser.add_argument('--timeout', type=non_negative, default=900.0, help='give up after this many seconds')
    parser.set_defaults(run=run)


def non_negative(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = float(text)
    if not 0.0 <= value < math.inf:
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text}')
    return value


def report_of(response) -> SignatureReport:
    """The response as the core's report (for the plot): NaN fields become absent."""
    def present(value: float) -> float | None:
        return None if math.isnan(value) else value

    def branch(prefix: str) -> Branch:
        return Branch(*(np.asarray(getattr(response, f'{prefix}_{name}'), dtype=float)
                        for name in ('t_s', 'travel_pct', 'pressure_kpa')))
    bench = (response.bench_low_kpa, response.bench_high_kpa)
    spring = (bench[1] - bench[0]) / 100.0
    return SignatureReport(
        x1_mm=response.x1_mm, x2_mm=response.x2_mm, duration_s=response.duration_s, ramp_kpa_s=response.ramp_kpa_s,
        hysteresis_pct=present(response.hysteresis_pct), friction_kpa=present(response.friction_kpa),
        friction_n=present(response.friction_n), bench_kpa=None if math.isnan(bench[0]) else bench,
        travel_start_kpa=present(response.travel_start_kpa), travel_end_kpa=present(response.travel_end_kpa),
        spring_kpa_per_pct=present(spring), absent_reason=response.absent_reason,
        rising=branch('rising'), falling=branch('falling'))


def run(args: argparse.Namespace) -> int:
    """Call the service; Ctrl-C (or SIGTERM) asks the node to cancel, which restores the cell."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    from positioner_msgs.srv import Signature

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.default_int_handler)
    try:
        namespace = namespace_path(args.namespace)
    except CellError as err:
        raise CommandError(str(err)) from err
    rclpy.init(args=['--ros-args', '-r', f'__ns:={namespace}'], signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('signature_client')
        client = node.create_client(Signature, 'signature')
        if not client.wait_for_service(timeout_sec=10.0):
            raise CommandError(f"no signature service at {namespace.rstrip('/')}/signature: is the cell running?")
        future = client.call_async(Signature.Request(ramp_kpa_s=args.ramp_kpa_s, area_cm2=args.area_cm2))
        try:
            rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
        except KeyboardInterrupt:
            cancel = node.create_client(Trigger, 'signature/cancel')
            if cancel.wait_for_service(timeout_sec=5.0):
                rclpy.spin_until_future_complete(node, cancel.call_async(Trigger.Request()), timeout_sec=5.0)
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        if not future.done():
            raise CommandError(f'no signature result within {args.timeout:g} s')
        response = future.result()
    finally:
        rclpy.try_shutdown()
    fields = {name: getattr(response, name) for name in FIELDS}
    if args.json:
        print(json.dumps({k: None if isinstance(v, float) and math.isnan(v) else v for k, v in fields.items()}))
    else:
        for name, value in fields.items():
            print(f'{name:16} {value:.4f}' if isinstance(value, float) else f'{name:16} {value}')
    if args.plot and response.success:
        from positioner_lab.plots import plot_signature
        plot_signature(report_of(response), args.plot, title=f'valve signature {namespace}')
    return 0 if response.success else 1
