"""``positioner signature``: the valve signature test of a running cell (its autotune node's
'signature' service)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import time

import numpy as np

from positioner_autotune.signature import Branch, SignatureReport
from positioner_bringup.cell import namespace_path
from positioner_bringup.errors import CellError
from positioner_bringup.errors import CommandError
from positioner_bringup.commands.actuator_options import actuator_from_args, add_actuator_options
from positioner_bringup.commands.outputs import add_force_option, check_outputs, command_error
from positioner_bringup.commands.identify import seed
from positioner_runtime.errors import FileError
from positioner_runtime.names import SIGNATURE_CANCEL_SERVICE, SIGNATURE_SERVICE

#: The response's scalar fields, in the order they print; the JSON keys.
FIELDS = (
    'success',
    'message',
    'duration_s',
    'x1_mm',
    'x2_mm',
    'ramp_kpa_s',
    'hysteresis_pct',
    'friction_kpa',
    'friction_n',
    'bench_low_kpa',
    'bench_high_kpa',
    'travel_start_kpa',
    'travel_end_kpa',
    'absent_reason',
    'controller_mode',
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'signature',
        help='valve signature test of a running cell: friction, hysteresis band, bench range',
        description='Take the cell to MANUAL, ramp the chamber pressure slowly over the whole '
        'travel and back '
        '(open loop), restore the controller; print the loop\'s figures.',
    )
    parser.add_argument('-n', '--namespace', default='', help='namespace of the cell')
    parser.add_argument(
        '--ramp-kpa-s',
        type=non_negative,
        default=0.0,
        help='pressure ramp rate, kPa/s (default 0: the supply pressure over 60 s)',
    )
    parser.add_argument(
        '--virtual',
        action='store_true',
        help='no cell: run the same sweep on the simulator core in virtual time, on the actuator '
        'the options below give (live, only --area-cm2 is used: the area for the friction in N)',
    )
    parser.add_argument(
        '--seed', type=seed, default=0, help='--virtual: sensor noise seed (default 0)'
    )
    parser.add_argument(
        '--json',
        action='store_true',
        help='print one JSON object (keys = response fields; NaN = null)',
    )
    parser.add_argument(
        '--plot',
        metavar='FILE.png',
        help='draw the loop (travel vs chamber pressure) here: a new file or a figure positioner '
        'drew',
    )
    add_force_option(parser)
    parser.add_argument(
        '--timeout', type=non_negative, default=900.0, help='give up after this many seconds'
    )
    add_actuator_options(parser)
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
        return Branch(
            *(
                np.asarray(getattr(response, f'{prefix}_{name}'), dtype=float)
                for name in ('t_s', 'travel_pct', 'pressure_kpa')
            )
        )

    bench = (response.bench_low_kpa, response.bench_high_kpa)
    spring = (bench[1] - bench[0]) / 100.0
    return SignatureReport(
        x1_mm=response.x1_mm,
        x2_mm=response.x2_mm,
        duration_s=response.duration_s,
        ramp_kpa_s=response.ramp_kpa_s,
        hysteresis_pct=present(response.hysteresis_pct),
        friction_kpa=present(response.friction_kpa),
        friction_n=present(response.friction_n),
        bench_kpa=None if math.isnan(bench[0]) else bench,
        travel_start_kpa=present(response.travel_start_kpa),
        travel_end_kpa=present(response.travel_end_kpa),
        spring_kpa_per_pct=present(spring),
        absent_reason=response.absent_reason,
        rising=branch('rising'),
        falling=branch('falling'),
    )


def run(args: argparse.Namespace) -> int:
    if args.plot:  # before the test, which strokes the valve for minutes
        from positioner_lab.plots import FIGURE_KIND

        check_outputs([args.plot], FIGURE_KIND, force=args.force)
    fields, report = run_virtual(args) if args.virtual else run_live(args)
    if args.json:
        print(
            json.dumps(
                {
                    k: None if isinstance(v, float) and math.isnan(v) else v
                    for k, v in fields.items()
                }
            )
        )
    else:
        for name, value in fields.items():
            print(f'{name:16} {value:.4f}' if isinstance(value, float) else f'{name:16} {value}')
    if args.plot and report is not None:
        from positioner_lab.plots import plot_signature

        try:
            plot_signature(
                report,
                args.plot,
                title=f"valve signature {fields.get('actuator', args.namespace or '/')}",
                force=args.force,
            )
        except FileError as err:
            raise command_error(err) from None
    return 0 if fields['success'] else 1


def run_virtual(args: argparse.Namespace) -> tuple[dict[str, object], SignatureReport | None]:
    """The sweep on the simulator core (positioner_lab.virtual.signature); fields as the
    service's."""
    from positioner_autotune.signature import SignatureConfig
    from positioner_autotune.errors import SignatureError
    from positioner_lab.virtual import signature
    from positioner_sim.model import ActuatorSim

    params = actuator_from_args(args)
    try:
        report = signature(
            ActuatorSim(params, seed=args.seed),
            SignatureConfig(ramp_kpa_s=args.ramp_kpa_s),
            area_cm2=params.area_cm2,
        )
    except SignatureError as err:
        raise CommandError(f'signature of {params.name!r} failed: {err}') from err
    nan = math.nan
    summary = report.summary()
    bench = summary.pop('bench_kpa') or (nan, nan)
    summary.pop('spring_kpa_per_pct')
    fields = {
        'actuator': params.name,
        'success': True,
        'message': 'virtual time',
        'controller_mode': '',
        **summary,
        'bench_low_kpa': bench[0],
        'bench_high_kpa': bench[1],
    }
    fields = {
        name: (nan if fields[name] is None else fields[name]) for name in ('actuator', *FIELDS)
    }
    return fields, report


def run_live(args: argparse.Namespace) -> tuple[dict[str, object], SignatureReport | None]:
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
    rclpy.init(
        args=['--ros-args', '-r', f'__ns:={namespace}'],
        signal_handler_options=SignalHandlerOptions.NO,
    )
    try:
        node = rclpy.create_node('signature_client')
        client = node.create_client(Signature, SIGNATURE_SERVICE)
        if not client.wait_for_service(timeout_sec=10.0):
            raise CommandError(
                f"no signature service at {namespace.rstrip('/')}/"
                f'{SIGNATURE_SERVICE}: is the cell running?'
            )
        future = client.call_async(
            Signature.Request(ramp_kpa_s=args.ramp_kpa_s, area_cm2=args.area_cm2 or 0.0)
        )
        try:
            # Short waits: a service call has no feedback to wake the wait, and Ctrl-C is seen only
            # between them.
            deadline = time.monotonic() + args.timeout
            while not future.done() and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
        except KeyboardInterrupt:
            cancel = node.create_client(Trigger, SIGNATURE_CANCEL_SERVICE)
            if cancel.wait_for_service(timeout_sec=5.0):
                rclpy.spin_until_future_complete(
                    node, cancel.call_async(Trigger.Request()), timeout_sec=5.0
                )
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        if not future.done():
            raise CommandError(f'no signature result within {args.timeout:g} s')
        response = future.result()
    finally:
        rclpy.try_shutdown()
    fields = {name: getattr(response, name) for name in FIELDS}
    return fields, report_of(response) if response.success else None
