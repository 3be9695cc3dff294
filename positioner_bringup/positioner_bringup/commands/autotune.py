"""``positioner autotune``: call a running cell's autotune action and print the result."""
from __future__ import annotations

import argparse
import json
import math

from positioner_bringup.cell import CellError, namespace_path
from positioner_bringup.cli import CommandError

RESULT_FIELDS = ('success', 'message', 'x1_mm', 'x2_mm', 't_up_s', 't_down_s', 'kp', 'ti_s', 'td_s', 'tr_s', 'duration_s')


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser('autotune', help="autotune a running cell (its 'autotune' action)")
    parser.add_argument('-n', '--namespace', default='', help='namespace of the cell')
    parser.add_argument('--basis', choices=('up', 'down', 'both'), help="rules basis (default: the node's)")
    parser.add_argument('--no-apply', action='store_true', help='report only; leave the controller as it is')
    parser.add_argument('--quick', action='store_true',
                        help="identification method 'quick': T_up read back from the first charge, no second stroke")
    parser.add_argument('--json', action='store_true', help='print the result as JSON (keys = response fields)')
    parser.add_argument('--timeout', type=timeout_s, default=300.0, help='give up after this many seconds')
    parser.set_defaults(run=run)


def timeout_s(text: str) -> float:
    """argparse type of --timeout: a finite number of seconds > 0."""
    value = float(text)  # a ValueError reads 'invalid timeout_s value'
    if not 0.0 < value < float('inf'):
        raise argparse.ArgumentTypeError(f'must be a number of seconds > 0, got {text}')
    return value


def print_progress(msg) -> None:
    fb = msg.feedback
    travel = '' if math.isnan(fb.travel_pct) else f'  travel {fb.travel_pct:6.1f} %'
    print(f'  [{fb.elapsed_s:6.1f} s] step {fb.step}: {fb.step_name}{travel}', flush=True)


def call_autotune(node, executor, goal, feedback, timeout_s: float):
    """Send ``goal`` to the node's namespace's autotune action and wait for the result (Ctrl-C cancels)."""
    from rclpy.action import ActionClient

    from positioner_msgs.action import Autotune

    client = ActionClient(node, Autotune, 'autotune')
    if not client.wait_for_server(timeout_sec=10.0):
        raise CommandError(f"no autotune action at {node.get_namespace().rstrip('/')}/autotune: is the cell running?")
    sent = client.send_goal_async(goal, feedback_callback=feedback)
    executor.spin_until_future_complete(sent, timeout_sec=10.0)
    handle = sent.result()
    if handle is None or not handle.accepted:
        raise CommandError('the autotune goal was not accepted')
    result_future = handle.get_result_async()
    try:
        executor.spin_until_future_complete(result_future, timeout_sec=timeout_s)
    except KeyboardInterrupt:
        executor.spin_until_future_complete(handle.cancel_goal_async(), timeout_sec=5.0)
        executor.spin_until_future_complete(result_future, timeout_sec=10.0)
    if not result_future.done():
        raise CommandError(f'no autotune result within {timeout_s:g} s')
    return result_future.result().result


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from positioner_msgs.action import Autotune

    try:
        namespace = namespace_path(args.namespace)
    except CellError as err:
        raise CommandError(str(err)) from err
    rclpy.init(args=['--ros-args', '-r', f'__ns:={namespace}'])
    try:
        node = rclpy.create_node('autotune_client')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        result = call_autotune(node, executor, Autotune.Goal(apply=not args.no_apply, basis=args.basis or '',
                                                         method='quick' if args.quick else ''),
                               None if args.json else print_progress, args.timeout)
    finally:
        rclpy.try_shutdown()
    fields = {name: getattr(result, name) for name in RESULT_FIELDS}
    if args.json:
        print(json.dumps(fields))
    else:
        for name in RESULT_FIELDS:
            value = fields[name]
            print(f'{name:11} {value:.4f}' if isinstance(value, float) else f'{name:11} {value}')
    return 0 if result.success else 1
