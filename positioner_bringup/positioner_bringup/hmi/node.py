"""The HMI's rclpy shell: one node, spun in a thread of its own, that finds the cells, feeds the
:class:`~positioner_bringup.hmi.model.Plant` and carries out the web shell's writes.

Everything that touches rclpy runs in the executor's thread. The web shell's requests come
through a bounded queue (REQUEST_QUEUE; a full queue refuses the request) that a timer drains, and
answer through ``concurrent.futures.Future`` that the asyncio loop awaits: an ActionClient's goal
must be sent from the thread that spins it (see :mod:`positioner_bringup.fleet`). The 25 Hz
statuses and /diagnostics of every cell are subscribed; a cell's 400 Hz ``actuator/state`` only
while a valve page of it is open.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from positioner_bringup.commands.signature import FIELDS as SIGNATURE_FIELDS
from positioner_bringup.fleet import RESULT_FIELDS, discover_cells
from positioner_bringup.hmi.model import Plant, StatusSample
from positioner_msgs.action import Autotune
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_msgs.srv import Signature
from positioner_runtime import diagnostics
from positioner_runtime.answers import GoalSender
from positioner_runtime.names import (
    AUTOTUNE,
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    HMI_NODE,
    SIGNATURE_CANCEL_SERVICE,
    SIGNATURE_SERVICE,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped
from positioner_runtime.polled import PolledSubscription
from positioner_runtime.timestamps import stamp_s

#: How often the graph is searched for cells that came or went.
DISCOVERY_PERIOD_S = 1.0
#: How often the web shell's requests are taken (and how many may wait), and a watched valve's
#: newest state: 50 Hz, which the trend decimates to STATE_PERIOD_S.
TICK_PERIOD_S = 0.02
REQUEST_QUEUE = 64
#: How long a request waits for the signature services of a cell whose clients it just made.
SIGNATURE_DISCOVERY_S = 5.0
#: A watched valve's 400 Hz state is polled, never called back: a reader of depth 1 keeps the
#: newest, so the HMI handles 50 states a second whatever the rate (a callback per state cost the
#: HMI 20 % of a core more).
STATE_QOS = QoSProfile(
    depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT
)


def in_scope(namespace: str, scope: str) -> bool:
    """Whether the cell ``namespace`` is one ``positioner hmi -n scope`` shows."""
    scope = '/' + scope.strip('/')
    return scope == '/' or namespace == scope or namespace.startswith(scope + '/')


class _Cell:
    """One cell's subscriptions and clients, made when it is found, destroyed when it goes."""

    def __init__(self, node, namespace: str, plant: Plant) -> None:
        base = namespace.rstrip('/')
        self.node, self.namespace = node, namespace

        def on_status(msg: PositionerStatus) -> None:
            plant.on_status(
                namespace,
                StatusSample(
                    stamp_s(msg.header.stamp),
                    msg.mode,
                    msg.command_pct,
                    msg.setpoint_pct,
                    msg.travel_pct,
                    msg.drive,
                    msg.kp,
                    msg.ti_s,
                    msg.td_s,
                    msg.tr_s,
                    msg.alarms,
                ),
            )

        self.status = node.create_subscription(
            PositionerStatus, f'{base}/{STATUS_TOPIC}', on_status, 10
        )
        self.command = node.create_publisher(Float64, f'{base}/{COMMAND_TOPIC}', 10)
        self.parameters = node.create_client(
            SetParameters, f'{base}/{CONTROLLER_NODE}/set_parameters'
        )
        self.autotune = GoalSender(node, Autotune, f'{base}/{AUTOTUNE}')
        # Made when first asked for and kept: two idle clients a cell cost the HMI a third more
        # CPU with 8 cells (6.2 -> 9.3-9.9 % of a core, bench_hmi.py).
        self.signature = self.signature_cancel = None
        self.goal_handle = None
        #: the result of the experiment the HMI runs on the cell (autotune or signature)
        self.result: concurrent.futures.Future | None = None
        self.state = None
        self._plant = plant

    def signature_clients(self) -> float:
        """Make the signature and cancel clients if not yet; how long a request may wait for
        them to be discovered (SIGNATURE_DISCOVERY_S if just made, else 0)."""
        if self.signature is not None:
            return 0.0
        base = self.namespace.rstrip('/')
        self.signature = self.node.create_client(Signature, f'{base}/{SIGNATURE_SERVICE}')
        self.signature_cancel = self.node.create_client(
            Trigger, f'{base}/{SIGNATURE_CANCEL_SERVICE}'
        )
        return SIGNATURE_DISCOVERY_S

    def watch(self, watched: bool) -> None:
        """Subscribe the 400 Hz state while anyone watches this valve, and only then."""
        if watched and self.state is None:
            self.state = PolledSubscription(
                self.node, ActuatorState, f'{self.namespace.rstrip("/")}/{STATE_TOPIC}', STATE_QOS
            )
        elif not watched and self.state is not None:
            self.state.destroy()
            self.state = None

    def take_state(self) -> None:
        """The newest state, if a page watches (the reader keeps one: the rest is never read)."""
        msg = self.state.take() if self.state is not None else None
        if msg is not None:
            self._plant.on_state(
                self.namespace,
                stamp_s(msg.header.stamp),
                msg.chamber_pressure_kpa,
                msg.supply_pressure_kpa,
                msg.drive,
            )

    def destroy(self) -> None:
        if self.result is not None and not self.result.done():
            self.result.set_result({'success': False, 'message': 'the cell left the domain'})
        self.node.destroy_subscription(self.status)
        if self.state is not None:
            self.state.destroy()
        self.node.destroy_publisher(self.command)
        self.node.destroy_client(self.parameters)
        for client in (self.signature, self.signature_cancel):
            if client is not None:
                self.node.destroy_client(client)
        self.autotune.destroy()


class RosBackend:
    """The :class:`positioner_bringup.hmi.web.Backend` of a live domain; ``start()`` its
    thread, ``stop()`` it."""

    def __init__(self, plant: Plant, scope: str = '/') -> None:
        self.plant, self._scope = plant, scope
        self._requests: queue.Queue = queue.Queue(maxsize=REQUEST_QUEUE)
        self._stop = threading.Event()
        self._context = rclpy.Context()
        rclpy.init(
            args=['--ros-args'],
            context=self._context,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = rclpy.create_node(HMI_NODE, context=self._context)
        # the suite's events executor: a fifth of the CPU of the default ones per message
        self._executor = EXECUTORS['events'](self._context)
        self._executor.add_node(self.node)
        self._cells: dict[str, _Cell] = {}
        # requests waiting, each tick, for a client just made to be discovered: (work, future); at
        # most REQUEST_QUEUE, as the queue they came from
        self._waiting: list[tuple[Callable, concurrent.futures.Future]] = []
        # valve pages open per cell: counted in the loop's thread, acted on in the ROS thread
        self._watchers: dict[str, int] = {}
        self._watchers_lock = threading.Lock()
        self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, diagnostics.QOS
        )
        self.node.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.node.create_timer(TICK_PERIOD_S, self._tick)
        self._thread = threading.Thread(
            target=spin_until_stopped,
            args=(self._executor, self._context, self._stop),
            name='hmi-ros',
            daemon=True,
        )

    def start(self) -> None:
        self._discover()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for cell in self._cells.values():
            cell.destroy()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)

    # --- in the ROS thread
    def _discover(self) -> None:
        found = {ns for ns in discover_cells(self.node) if in_scope(ns, self._scope)}
        for namespace in found - self._cells.keys():
            self._cells[namespace] = _Cell(self.node, namespace, self.plant)
        for namespace in self._cells.keys() - found:
            self._cells.pop(namespace).destroy()
        self.plant.set_cells(found)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.plant.on_diagnostic(
                status.name,
                ord(status.level),
                status.message,
                diagnostics.values_of(status),
                status.hardware_id,
            )

    def _tick(self) -> None:
        with self._watchers_lock:
            watched = {ns for ns, count in self._watchers.items() if count > 0}
        for namespace, cell in self._cells.items():
            cell.watch(namespace in watched)
            cell.take_state()
        waiting, self._waiting = self._waiting, []
        for work, future in waiting:
            self._run(work, future)
        while True:
            try:
                work, future = self._requests.get_nowait()
            except queue.Empty:
                return
            self._run(work, future)

    @staticmethod
    def _run(work: Callable[[concurrent.futures.Future], None], future) -> None:
        try:
            work(future)
        except Exception as err:  # noqa: BLE001 - answered to the page, not raised in the executor
            if not future.done():
                future.set_result(f'the HMI could not do it: {type(err).__name__}: {err}')

    def _submit(self, work: Callable[[concurrent.futures.Future], None]):
        """Run ``work(future)`` in the ROS thread; the future it answers."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        try:
            self._requests.put_nowait((work, future))
        except queue.Full:
            future.set_result('the HMI is busy: too many requests waiting; try again')
        return future

    def _cell(
        self,
        namespace: str,
        future: concurrent.futures.Future,
        ready: Callable[[_Cell], bool] | None = None,
        missing: str = '',
    ) -> _Cell | None:
        """The cell, if it is still on the domain and ``ready(cell)``; else None, ``future``
        answered with why not (``missing`` when it is not ready)."""
        cell = self._cells.get(namespace)
        if cell is None:
            future.set_result(f'{namespace} is no longer on the domain')
        elif ready is not None and not ready(cell):
            future.set_result(missing)
            return None
        return cell

    def _signature_work(self, namespace: str, ready, missing: str, then) -> Callable:
        """A request's work that needs the cell's signature clients: ``then(cell, future)`` once
        ``ready(cell)``, checked each tick for up to SIGNATURE_DISCOVERY_S after the clients were
        made (a client is discovered a moment after it is made); else ``missing``."""
        deadline: list[float] = []

        def work(future) -> None:
            cell = self._cell(namespace, future)
            if cell is None:
                return
            if not deadline:
                deadline.append(time.monotonic() + cell.signature_clients())
            if ready(cell):
                then(cell, future)
            elif time.monotonic() < deadline[0] and len(self._waiting) < REQUEST_QUEUE:
                self._waiting.append((work, future))
            else:
                future.set_result(missing)

        return work

    # --- Backend
    def publish_setpoint(self, namespace: str, value: float) -> concurrent.futures.Future:
        def work(future):
            if cell := self._cell(namespace, future):
                cell.command.publish(Float64(data=value))
                future.set_result('')

        return self._submit(work)

    def set_parameters(self, namespace: str, values: dict) -> concurrent.futures.Future:
        def work(future):
            cell = self._cell(
                namespace,
                future,
                lambda c: c.parameters.service_is_ready(),
                f'the controller of {namespace} does not answer',
            )
            if cell is None:
                return
            request = SetParameters.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            )

            def answered(call) -> None:
                reasons = [r.reason for r in call.result().results if not r.successful]
                future.set_result('; '.join(reasons))

            cell.parameters.call_async(request).add_done_callback(answered)

        return self._submit(work)

    def _experiment(self, namespace: str, ready, missing: str, begin):
        """(accepted, result) of an experiment: ``begin(cell, accepted, result)`` in the ROS
        thread once the cell is there and ``ready(cell)`` (else ``accepted`` says why not)."""
        result: concurrent.futures.Future = concurrent.futures.Future()

        def work(accepted):
            cell = self._cell(namespace, accepted, ready, missing)
            if cell is not None:
                begin(cell, accepted, result)

        return self._submit(work), result

    def start_autotune(self, namespace: str, method: str, apply: bool):
        def begin(cell: _Cell, accepted, result) -> None:
            def feedback(msg) -> None:
                fb = msg.feedback
                self.plant.update_job(
                    namespace,
                    step={
                        'step': fb.step,
                        'name': fb.step_name,
                        'travel_pct': fb.travel_pct,  # NaN before the range is known: JSON null
                        'elapsed_s': fb.elapsed_s,
                    },
                )

            def ended(call) -> None:
                cell.goal_handle = None
                answer = call.result().result
                if not result.done():
                    result.set_result({name: getattr(answer, name) for name in RESULT_FIELDS})

            def answered(call) -> None:
                if (error := call.exception()) is not None:
                    accepted.set_result(f'the autotune goal to {namespace} was {error}')
                    return
                handle = call.result()
                if not handle.accepted:
                    # the action gives no reason; the node's /diagnostics has its last one
                    why = (self.plant.row(namespace) or {}).get('last_refusal')
                    accepted.set_result(
                        f'the autotune of {namespace} rejected the goal: '
                        + (why or 'write protected, out of service or already running')
                    )
                    return
                cell.goal_handle, cell.result = handle, result
                handle.get_result_async().add_done_callback(ended)
                accepted.set_result('')

            goal = Autotune.Goal(apply=apply, method=method)
            cell.autotune.send_goal_async(goal, feedback_callback=feedback).add_done_callback(
                answered
            )

        return self._experiment(
            namespace,
            lambda c: c.autotune.client.server_is_ready(),
            f'no autotune action at {namespace}/{AUTOTUNE}',
            begin,
        )

    def cancel_autotune(self, namespace: str) -> concurrent.futures.Future:
        def work(future):
            cell = self._cell(namespace, future)
            if cell is None:
                return
            if cell.goal_handle is None:
                future.set_result('no autotune the HMI started is running there')
                return
            cell.goal_handle.cancel_goal_async().add_done_callback(
                lambda _c: future.set_result('')
            )

        return self._submit(work)

    def start_signature(self, namespace: str, ramp_kpa_s: float, area_cm2: float):
        """(sent: '' or why not, result: the response's fields and its branches under
        ``plot``)."""

        def begin(cell: _Cell, sent, result) -> None:
            def answered(call) -> None:
                response = call.result()
                fields = {name: getattr(response, name) for name in SIGNATURE_FIELDS}
                fields['plot'] = {
                    branch: {
                        name: list(getattr(response, f'{branch}_{name}'))
                        for name in ('travel_pct', 'pressure_kpa')
                    }
                    for branch in ('rising', 'falling')
                }
                if not result.done():
                    result.set_result(fields)

            # floats: rclpy checks no field types by default, and an int here is a crash
            request = Signature.Request(ramp_kpa_s=float(ramp_kpa_s), area_cm2=float(area_cm2))
            cell.result = result
            cell.signature.call_async(request).add_done_callback(answered)
            sent.set_result('')

        result: concurrent.futures.Future = concurrent.futures.Future()
        work = self._signature_work(
            namespace,
            lambda c: c.signature.service_is_ready(),
            f'no signature service at {namespace}/{SIGNATURE_SERVICE}',
            lambda cell, sent: begin(cell, sent, result),
        )
        return self._submit(work), result

    def cancel_signature(self, namespace: str) -> concurrent.futures.Future:
        def cancel(cell: _Cell, future) -> None:
            def answered(call) -> None:
                response = call.result()
                future.set_result('' if response.success else response.message)

            cell.signature_cancel.call_async(Trigger.Request()).add_done_callback(answered)

        return self._submit(
            self._signature_work(
                namespace,
                lambda c: c.signature_cancel.service_is_ready(),
                f'no signature cancel service at {namespace}/{SIGNATURE_CANCEL_SERVICE}',
                cancel,
            )
        )

    def watch_state(self, namespace: str, watching: bool) -> None:
        with self._watchers_lock:
            count = self._watchers.get(namespace, 0) + (1 if watching else -1)
            if count > 0:
                self._watchers[namespace] = count
            else:
                self._watchers.pop(namespace, None)
