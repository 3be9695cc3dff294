"""One ``main()`` for every node of the suite.

Two findings with rclpy 7.1.6 (Jazzy) shape it. ``rclpy.experimental.EventsExecutor`` costs about a
fifth of the CPU of the default executors at 400 Hz, but its ``spin()`` returns neither on SIGINT
nor on a shutdown from another thread, and a KeyboardInterrupt raised inside one of its callbacks
is logged as a FATAL callback exception. So signals only set a flag, and the executor spins in
``spin_once`` slices until the flag is set or the context shuts down: under any executor the node
then stops between callbacks, and whatever it must close (a bag) is closed outside any exception.
The flag is a plain attribute, not a ``threading.Event``: ``Event.set`` takes a lock, and a signal
arriving while a handler holds it runs the next handler inside the first, which waits for the lock
and is interrupted in turn by the next signal, until a storm of them exhausts the recursion limit.

More signals follow the first: a terminal's Ctrl-C reaches every process of the group and ``ros2
launch`` forwards one more, then escalates to SIGTERM. Once the node is closed they are ignored,
because the interpreter, as it finalises, puts the default action back for every signal that had a
Python handler, and a SIGINT arriving then (middleware threads still joining) would end the process
with status -2 instead of 0. A signal that arrives while its Python handler is being replaced by
SIG_IGN is reported by the interpreter as an unraisable ``OSError`` ("Signal 2 ignored due to race
condition"), with a traceback on stderr; ignoring it is what was asked for, so that report is
dropped.

A node that owns something outside itself while it works (the autotune forcing the actuator, with
the controller in MANUAL) defines ``on_stop(timeout_s)``: on the stop signal :func:`run_nodes`
calls it, the last node built first, while every executor still spins, so that the node can cancel
what it runs, release what it forced and restore what it changed through its own service calls,
before any node is destroyed. The hooks get STOP_HOOKS_TIMEOUT_S between them; the process then
ends whatever they did, once the callbacks still running on worker threads have returned (at most
FINISH_CALLBACKS_TIMEOUT_S: :func:`finish_callbacks`).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

import rclpy
from rclpy.context import Context
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.time_source import USE_SIM_TIME_NAME, TimeSource
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock as ClockMsg

from positioner_runtime.names import CLOCK_TOPIC

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: How long the nodes' ``on_stop`` hooks may take together: a stopped owner cleans up within 2 s.
STOP_HOOKS_TIMEOUT_S = 1.5
#: How long the stop waits for callbacks still running on worker threads before it destroys nodes.
FINISH_CALLBACKS_TIMEOUT_S = 2.0

# Each takes the context and the number of nodes it will spin: the multi-threaded executor keeps
# one thread per node besides three, as each autotune holds one for the whole of a 20-80 s request.
EXECUTORS: dict[str, Callable[..., Executor]] = {
    'events': lambda context, nodes=1: EventsExecutor(context=context),
    'single': lambda context, nodes=1: SingleThreadedExecutor(context=context),
    'multi': lambda context, nodes=1: MultiThreadedExecutor(
        num_threads=3 + nodes, context=context
    ),
}


class StopRequest(Protocol):
    """What a spin loop asks: a ``threading.Event`` set by another thread, or
    :class:`StopSignals`."""

    def is_set(self) -> bool: ...


class StopSignals:
    """Set by the first SIGINT or SIGTERM; the handler only assigns an attribute (see the module
    docstring)."""

    def __init__(self) -> None:
        self._requested = False

    def is_set(self) -> bool:
        return self._requested

    def set(self) -> None:
        """Request the stop from the program itself (any thread)."""
        self._requested = True

    def install(self) -> dict[int, Any]:
        """Make SIGINT and SIGTERM set this flag; the handlers they had before."""
        return {signum: signal.signal(signum, self._handle) for signum in STOP_SIGNALS}

    def _handle(self, _signum: int, _frame: object) -> None:
        self._requested = True


@contextmanager
def stop_signals() -> Iterator[StopSignals]:
    """SIGINT and SIGTERM set the yielded flag while inside; the handlers they had before come back
    after."""
    stop = StopSignals()
    previous = stop.install()
    try:
        yield stop
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def run_stop_hooks(nodes: Sequence[Node], timeout_s: float = STOP_HOOKS_TIMEOUT_S) -> None:
    """Call ``on_stop(remaining_s)`` of each node that defines it, the last built first, within
    ``timeout_s`` in all; a hook that raises is logged and the next one runs."""
    deadline = time.monotonic() + timeout_s
    for node in reversed(nodes):
        hook = getattr(node, 'on_stop', None)
        remaining_s = deadline - time.monotonic()
        if hook is None or remaining_s <= 0.0:
            continue
        try:
            hook(remaining_s)
        except Exception as err:  # one node's failed cleanup must not skip the others'
            node.get_logger().error(f'on_stop failed: {err!r}')


def _stop_nodes(nodes: Sequence[Node], spinner: Executor, context: Context) -> None:
    """Run the stop hooks in a thread while ``spinner`` (the main thread's) keeps spinning."""
    if not any(hasattr(node, 'on_stop') for node in nodes):
        return
    hooks = threading.Thread(target=run_stop_hooks, args=(nodes,), name='on_stop', daemon=True)
    hooks.start()
    while hooks.is_alive() and context.ok():
        spinner.spin_once(timeout_sec=0.01)
    hooks.join(timeout=STOP_HOOKS_TIMEOUT_S)


#: What rclpy's own time source subscribes /clock with: only the newest tick matters.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


class CellTimeSource(TimeSource):
    """rclpy's time source on the cell's clock (:data:`~positioner_runtime.names.CLOCK_TOPIC`,
    resolved in the node's namespace) instead of ``/clock``.

    Each simulator publishes its simulated time in its own cell's namespace, so that two cells on
    sim time on one domain (two simulators started at different moments, each from 0) never drive
    each other's nodes; on ``/clock`` every follower took whichever clock came last. rclpy names
    its topic in one private method, which this overrides (rclpy 7.1.6 is pinned); the QoS is
    rclpy's own.
    """

    def _subscribe_to_clock_topic(self) -> None:
        node = self._get_node()
        if self._clock_sub is None and node is not None:
            self._clock_sub = node.create_subscription(
                ClockMsg, CLOCK_TOPIC, self.clock_callback, CLOCK_QOS
            )


def follow_cell_clock(node: Node) -> TimeSource:
    """Drive ``node``'s clock, under ``use_sim_time``, from its cell's clock (see
    :class:`CellTimeSource`) rather than ``/clock``. Call it in the node's constructor; its
    ``use_sim_time`` parameter switches the subscription on and off as before."""
    node._time_source.detach_node()  # its /clock subscription goes; the clock stays attached to it
    source = CellTimeSource(node=node)
    source.attach_clock(node.get_clock())
    return source


def receive_clock_on(node: Node, carrier: Node) -> TimeSource:
    """Drive ``node``'s clock, under ``use_sim_time``, from a subscription of ``carrier``'s to the
    cell's clock (``carrier`` in the same namespace; see :class:`CellTimeSource`).

    For a node on the multi-threaded executor, with a carrier on the events executor. At the 400 Hz
    of a simulator's clock, rclpy's multi-threaded executor (7.1.6) falls into a storm: a node
    with nothing but its /clock subscription and a 1 Hz timer spun it 4000-6000 times a second at
    one whole core (about 9 % at 100 Hz; 5 % on the events executor at 400 Hz, measured here). In a
    process hosting a whole cell that storm held the interpreter lock 97 % of the time, and the
    autotune's own sampler lost samples for up to 0.8 s. ``node`` keeps its ``use_sim_time``
    parameter, which switches the carrier's subscription on and off; only the subscription moves
    (rclpy has no public handle on a node's own time source, hence the one private attribute).
    """
    node._time_source.detach_node()  # its /clock subscription goes; the clock stays attached to it
    source = CellTimeSource(node=carrier)
    source.attach_clock(node.get_clock())
    source.ros_time_is_active = bool(node.get_parameter(USE_SIM_TIME_NAME).value)

    def follow(parameters: Sequence[Any]) -> None:
        for parameter in parameters:
            if parameter.name == USE_SIM_TIME_NAME:
                source.ros_time_is_active = bool(parameter.value)

    node.add_post_set_parameters_callback(follow)
    return source


def finish_callbacks(
    executor: Executor, timeout_s: float = FINISH_CALLBACKS_TIMEOUT_S, poll_s: float = 0.01
) -> int:
    """Wait, at most ``timeout_s``, for the callbacks that ``executor`` handed to worker threads
    to return; how many still run then. Call it once nothing spins ``executor`` any more.

    Only the multi-threaded executor runs callbacks outside the thread that spins it: an
    autotune's action, once its stop hook has cancelled it, still publishes the goal's last status
    from a worker thread, and a node destroyed under it raises there ("feedback publisher is
    invalid"). rclpy 7.1.6's ``Executor.shutdown(timeout_sec)`` does not wait (it tests the flag it
    has just set), so the tasks in flight, the executor's private ``_futures`` (rclpy is pinned),
    are polled here; their ``add_done_callback`` would need the executor to spin.
    """
    if not isinstance(executor, MultiThreadedExecutor):
        return 0
    deadline = time.monotonic() + timeout_s
    running = [task for task in executor._futures if not task.done()]
    while running and time.monotonic() < deadline:
        time.sleep(poll_s)
        running = [task for task in running if not task.done()]
    return len(running)


def spin_until_stopped(executor: Executor, context: Context, stop: StopRequest) -> None:
    """Spin until ``stop`` is set or ``context`` shuts down, under any rclpy executor."""
    while context.ok() and not stop.is_set():
        executor.spin_once(timeout_sec=0.1)


_RACED_STOP_SIGNALS = frozenset(
    f'Signal {int(signum)} ignored due to race condition' for signum in STOP_SIGNALS
)


def _drop_raced_stop_signals(
    unraisable: Any, report: Callable[[Any], None] = sys.unraisablehook
) -> None:
    """``sys.unraisablehook`` once the stop signals are ignored: reports all but a raced stop
    signal."""
    if not (
        isinstance(unraisable.exc_value, OSError)
        and str(unraisable.exc_value) in _RACED_STOP_SIGNALS
    ):
        report(unraisable)


def ignore_stop_signals() -> None:
    """From here on SIGINT and SIGTERM do nothing: the process is ending on its own (see the module
    docstring)."""
    sys.unraisablehook = _drop_raced_stop_signals
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


def run_node(
    make_node: Callable[[], Node],
    argv: Sequence[str] | None = None,
    *,
    executor: str = 'events',
    errors: tuple[type[Exception], ...] = (ValueError,),
) -> int:
    """Init rclpy, build the node, spin it until SIGINT/SIGTERM, clean up; the exit status of the
    process.

    ``--executor events|single|multi`` on the command line overrides the node's default;
    ``errors`` raised while building the node (a bad parameter) print as one line, status 1.
    """
    return run_nodes(lambda _options: [make_node()], argv, executor=executor, errors=errors)


def run_nodes(
    make_nodes: Callable[[argparse.Namespace], Iterable[Node]],
    argv: Sequence[str] | None = None,
    *,
    executor: str | Callable[[argparse.Namespace, Node], str] = 'events',
    errors: tuple[type[Exception], ...] = (ValueError,),
    parser: argparse.ArgumentParser | None = None,
) -> int:
    """:func:`run_node` for several nodes in one process.

    ``parser`` may bring options of the program's own (``--executor`` is added to it).
    ``make_nodes`` gets the parsed options and may yield the nodes one by one: those built before
    one that fails are destroyed. ``executor`` names the executor the nodes spin on, or picks one
    for each node from the parsed options and the node; the nodes of one name share one executor,
    the first in the main thread and each other one in a thread of its own (a host of whole cells:
    simulators and controllers on the events executor, autotunes, whose requests hold a thread for
    a whole experiment, on the multi-threaded one). ``--executor`` puts every node on the one it
    names. On the stop signal the nodes' ``on_stop`` hooks run (see the module docstring) before
    the executors stop.
    """
    stop = StopSignals()
    stop.install()
    args = list(sys.argv if argv is None else argv)
    prog = Path(args[0]).name if args else 'node'
    parser = parser or argparse.ArgumentParser(prog=prog)
    parser.add_argument('--executor', choices=EXECUTORS, default=None)
    try:
        options = parser.parse_args(remove_ros_args(args)[1:])
    except _rclpy.RCLInvalidROSArgsError as err:  # a bad remap, a missing or broken --params-file
        print(f'{prog}: {str(err).split(", at ")[0]}', file=sys.stderr)
        return 2
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    context = rclpy.get_default_context()
    nodes: list[Node] = []
    threads: list[threading.Thread] = []
    halt = threading.Event()  # the executors' own stop: after the stop hooks
    spinners: list[Executor] = []
    try:
        for node in make_nodes(options):
            nodes.append(node)
        groups: dict[str, list[Node]] = {}
        for node in nodes:
            chosen = options.executor or (
                executor(options, node) if callable(executor) else executor
            )
            groups.setdefault(chosen, []).append(node)
        for chosen, members in groups.items():
            spinners.append(EXECUTORS[chosen](context, len(members)))
            for node in members:
                spinners[-1].add_node(node)
        threads = [
            threading.Thread(
                target=spin_until_stopped,
                args=(spinner, context, halt),
                daemon=True,
                name=f'spin_{chosen}',
            )
            for spinner, chosen in zip(spinners[1:], list(groups)[1:])
        ]
        for thread in threads:
            thread.start()
        if spinners:
            spin_until_stopped(spinners[0], context, stop)
            _stop_nodes(nodes, spinners[0], context)
    except errors as err:
        print(f'{prog}: {err}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.set()
        halt.set()
        for thread in threads:
            thread.join()
        for spinner in spinners:
            if running := finish_callbacks(spinner):
                print(
                    f'{prog}: {running} callback(s) still running after '
                    f'{FINISH_CALLBACKS_TIMEOUT_S:g} s; destroying the nodes under them',
                    file=sys.stderr,
                )
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        ignore_stop_signals()
    return 0
