"""``positioner autotune``: call a running cell's autotune action and print the result; or a
fleet's."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path

from positioner_bringup.cell import namespace_path
from positioner_bringup.errors import CellError
from positioner_bringup.errors import CommandError
from positioner_bringup.errors import PlantError
from positioner_bringup.fleet import (
    DISCOVERY_TIMEOUT_S,
    RESULT_FIELDS,
    CellRun,
    Fleet,
    Phase,
    choose_concurrency,
    measure_load,
    table,
    watch_for_cells,
)
from positioner_bringup.plant import cells_from_file
from positioner_runtime.answers import GoalSender
from positioner_runtime.names import AUTOTUNE


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'autotune', help="autotune a running cell (its 'autotune' action)"
    )
    parser.add_argument(
        '-n',
        '--namespace',
        action='append',
        default=None,
        help='namespace of the cell; repeated: autotune these cells together',
    )
    fleet = parser.add_argument_group(
        'fleet', 'autotune many cells at once (each its own goal; one failing touches no other)'
    )
    fleet.add_argument(
        '--all',
        action='store_true',
        help='every cell on the graph (an autotune service of the type)',
    )
    fleet.add_argument(
        '--yes',
        action='store_true',
        help='with --all: stroke the cells found without asking (needed when not at a terminal)',
    )
    fleet.add_argument('--file', type=Path, metavar='PLANT.yaml', help="the cells of a plant file")
    fleet.add_argument(
        '--concurrency',
        type=positive_int,
        metavar='K',
        help='at most K autotunes at once (default: as many as the host can hold, measured '
        "from its idle CPU and the cells' late drive steps over 2 s)",
    )
    parser.add_argument(
        '--basis', choices=('up', 'down', 'both'), help="rules basis (default: the node's)"
    )
    parser.add_argument(
        '--no-apply', action='store_true', help='report only; leave the controller as it is'
    )
    parser.add_argument(
        '--quick',
        action='store_true',
        help="identification method 'quick': T_up read back from the first charge, no second "
        "stroke",
    )
    parser.add_argument(
        '--json',
        action='store_true',
        help='print the result as JSON (keys = response fields; a fleet: a list, '
        'each with its namespace too)',
    )
    parser.add_argument(
        '--timeout',
        type=timeout_s,
        default=300.0,
        help='give up on a cell after this many seconds',
    )
    parser.set_defaults(run=run)


def timeout_s(text: str) -> float:
    """argparse type of --timeout: a finite number of seconds > 0."""
    value = float(text)  # a ValueError reads 'invalid timeout_s value'
    if not 0.0 < value < float('inf'):
        raise argparse.ArgumentTypeError(f'must be a number of seconds > 0, got {text}')
    return value


def positive_int(text: str) -> int:
    """argparse type of --concurrency: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be at least 1, got {text}')
    return value


def print_progress(msg) -> None:
    fb = msg.feedback
    travel = '' if math.isnan(fb.travel_pct) else f'  travel {fb.travel_pct:6.1f} %'
    print(f'  [{fb.elapsed_s:6.1f} s] step {fb.step}: {fb.step_name}{travel}', flush=True)


def call_autotune(node, executor, goal, feedback, timeout_s: float):
    """Send ``goal`` to the node's namespace's autotune action and wait for the result (Ctrl-C
    cancels)."""
    from positioner_msgs.action import Autotune

    sender = GoalSender(node, Autotune, AUTOTUNE)
    if not sender.client.wait_for_server(timeout_sec=10.0):
        raise CommandError(
            f"no autotune action at {node.get_namespace().rstrip('/')}/{AUTOTUNE}: "
            'is the cell running?'
        )
    sent = sender.send_goal_async(goal, feedback_callback=feedback)
    executor.spin_until_future_complete(sent)  # done at the latest at the sender's timeout
    if (error := sent.exception()) is not None:
        raise CommandError(f'the autotune goal was {error}')
    handle = sent.result()
    if not handle.accepted:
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
    """One cell as before, or a fleet. rclpy's signal handler is left out: it would shut the
    context down on Ctrl-C before the goals could be cancelled; the KeyboardInterrupt cancels them
    instead, on SIGTERM too and also when a shell started the command in the background (which
    leaves SIGINT ignored)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.default_int_handler)
    namespaces = args.namespace or ['']
    if args.all or args.file or len(namespaces) > 1:
        return run_fleet(args)
    return run_one(args, namespaces[0])


def run_one(args: argparse.Namespace, namespace: str) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from positioner_msgs.action import Autotune

    try:
        namespace = namespace_path(namespace)
    except CellError as err:
        raise CommandError(str(err)) from err
    rclpy.init(
        args=['--ros-args', '-r', f'__ns:={namespace}'],
        signal_handler_options=SignalHandlerOptions.NO,
    )
    try:
        node = rclpy.create_node('autotune_client')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        result = call_autotune(
            node,
            executor,
            Autotune.Goal(
                apply=not args.no_apply,
                basis=args.basis or '',
                method='quick' if args.quick else '',
            ),
            None if args.json else print_progress,
            args.timeout,
        )
    finally:
        rclpy.try_shutdown()
    fields = {name: getattr(result, name) for name in RESULT_FIELDS}
    if args.json:
        print(json.dumps(fields))
    else:
        for name in RESULT_FIELDS:
            value = fields[name]
            print(f'{name:15} {value:.4f}' if isinstance(value, float) else f'{name:15} {value}')
    return 0 if result.success else 1


def fleet_namespaces(args: argparse.Namespace, node, executor) -> list[str]:
    """The cells named (-n, --file), and with --all every cell discovered on the graph."""
    named = []
    try:
        named += [namespace_path(ns) for ns in args.namespace or []]
        if args.file:
            named += [namespace_path(ns) for ns in cells_from_file(args.file)]
    except (CellError, PlantError) as err:
        raise CommandError(str(err)) from err
    if args.all:
        found = watch_for_cells(node, lambda: executor.spin_once(timeout_sec=0.1))
        if not found:
            raise CommandError(
                f'--all: no cell on the graph in {DISCOVERY_TIMEOUT_S:g} s (no autotune service '
                'found): is a plant running?'
            )
        named += found
        confirm_stroking(found, args.yes)
    return list(dict.fromkeys(named))


def fleet_concurrency(
    args: argparse.Namespace, node, executor, namespaces: list[str]
) -> tuple[int, str]:
    """``--concurrency`` as given (no reason to print), else what the host can hold, measured over
    a short sample (:func:`~positioner_bringup.fleet.choose_concurrency`), with the reason."""
    if args.concurrency:
        return args.concurrency, ''
    load = measure_load(node, lambda: executor.spin_once(timeout_sec=0.1), namespaces)
    concurrency, why = choose_concurrency(len(namespaces), load)
    return concurrency, f': {why}; --concurrency K overrides'


def confirm_stroking(found: list[str], yes: bool, stdin=None, stderr=None) -> None:
    """Before --all strokes the valves it found: list them, and go on only if the user says yes
    at the terminal (or gave --yes). Discovery finds whatever is on the domain, so its list can
    hold a valve nobody meant to move; at no terminal without --yes nothing is stroked."""
    stdin, stderr = stdin or sys.stdin, stderr or sys.stderr
    listing = '\n'.join(f'  {namespace}' for namespace in found)
    print(
        f'--all found {len(found)} cells; each valve strokes over its whole travel:\n{listing}',
        file=stderr,
        flush=True,
    )
    if yes:
        return
    if not stdin.isatty():
        raise CommandError('--all strokes every valve it found: confirm with --yes')
    print(f'stroke these {len(found)} valves? [y/N] ', end='', file=stderr, flush=True)
    if stdin.readline().strip().lower() not in ('y', 'yes'):
        raise CommandError('not confirmed: no valve was stroked')


def run_fleet(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from positioner_msgs.action import Autotune

    def progress(run: CellRun) -> None:
        step = (
            f' step {run.step}: {run.step_name}'
            if run.phase is Phase.RUNNING and run.step >= 0
            else ''
        )
        ending = (
            ''
            if run.phase is not Phase.DONE
            else (' ok' if run.success else f" FAILED: {run.result.get('message')}")
        )
        print(f'  {run.namespace:16} {run.phase.value}{step}{ending}', flush=True)

    rclpy.init(args=['--ros-args'], signal_handler_options=SignalHandlerOptions.NO)
    interrupted = False
    try:
        node = rclpy.create_node('fleet_autotune_client')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        namespaces = fleet_namespaces(args, node, executor)
        concurrency, why = fleet_concurrency(args, node, executor, namespaces)
        # with --json on stderr: stdout is the JSON list alone
        print(
            f'autotuning {len(namespaces)} cells, at most {concurrency} at once{why}',
            file=sys.stderr if args.json else sys.stdout,
            flush=True,
        )
        fleet = Fleet(
            node,
            executor,
            namespaces,
            goal=Autotune.Goal(
                apply=not args.no_apply,
                basis=args.basis or '',
                method='quick' if args.quick else '',
            ),
            concurrency=concurrency,
            timeout_s=args.timeout,
            on_change=None if args.json else progress,
        )
        started = time.monotonic()
        try:
            runs = fleet.run()
        except KeyboardInterrupt:  # the fleet has cancelled its running goals and waited for them
            runs, interrupted = fleet.runs, True
        elapsed_s = time.monotonic() - started
    finally:
        rclpy.try_shutdown()
    if args.json:
        print(json.dumps([run.record() for run in runs]))
    else:
        print(table(runs))
        failed = sum(not run.success for run in runs)
        print(
            f'{len(runs) - failed} of {len(runs)} succeeded in {elapsed_s:.1f} s'
            + (
                ' (interrupted: running autotunes cancelled, their controllers restored)'
                if interrupted
                else ''
            )
        )
    if interrupted:
        return 130
    return 0 if all(run.success for run in runs) else 1
