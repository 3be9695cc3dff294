"""Fleet commissioning: autotune many cells at once, each through its own ``autotune`` action.

Every cell is a goal of its own, sent by one client node from the caller's thread (rclpy 7.1's
ActionClient files a goal after sending it, so an executor spinning in another thread could take
the answer first and drop it), through a GoalSender: a goal whose answer the middleware drops is
known accepted all the same (`positioner_runtime.answers`). At most ``concurrency`` goals run at
once (None: all); the next cell starts when one ends. ``positioner autotune`` chooses it, unless
given, from what the host can hold (:func:`measure_load`, :func:`choose_concurrency`). A cell that
fails (no server, goal refused, an aborted autotune, no result in time) is recorded with its
reason and never touches the others. An interrupt cancels the running goals: each autotune node
releases its actuator and restores its controller on cancel; the cells not yet started are
reported as not started.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum

from positioner_msgs.action import Autotune
from positioner_runtime.answers import GoalSender
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    DIAGNOSTICS_TOPIC,
    SIM_NODE,
    SIM_STATUS,
)

#: The fields of the Autotune action result (and srv response), in its order; its figures (the
#: numbers: the range, the time constants, the settings, the duration).
RESULT_FIELDS = tuple(Autotune.Result.get_fields_and_field_types())
RESULT_FIGURES = tuple(
    name for name, kind in Autotune.Result.get_fields_and_field_types().items() if kind == 'double'
)
#: The result of a cell that never ran, as a response's defaults.
NOT_RUN: dict[str, object] = {name: 0.0 for name in RESULT_FIELDS} | {
    'success': False,
    'message': '',
    'controller_mode': '',
}
#: The service type that marks a cell's autotune on the graph.
AUTOTUNE_SRV_TYPE = 'positioner_msgs/srv/Autotune'
#: How long a cell's action server may take to be discovered before the cell counts as failed.
SERVER_WAIT_S = 10.0
#: How long a sent goal may take to be accepted, and a cancelled one to end.
ANSWER_WAIT_S = 10.0
#: Discovery brings a plant's cells in over a moment: the graph counts as settled once unchanged
#: this long. Longer than Fast DDS's participant announcement period (3 s): a host whose first
#: announcements a loaded client missed is announced again within it.
DISCOVERY_SETTLE_S = 4.0
#: How long the graph is watched while no cell is on it (a new process's first discovery of a
#: loaded host).
DISCOVERY_TIMEOUT_S = 15.0


#: CPU one stroking autotune adds to its plant: its sampler takes the cell's 400 Hz state and
#: feeds the identifier (measured 0.046 core on the project's 2-core VM, the 8-cell mixed plant,
#: 2026-12-24; the simulators and controllers run anyway).
STROKE_CORES = 0.05
#: Idle CPU left free beside the strokes: a 400 Hz sampler must get a core within a period or two,
#: which a host used to the full no longer gives (its step-7 charges land tens of ms late, and the
#: autotune repeats them or fails as charge_late).
RESERVE_CORES = 0.25
#: The plant is behind already when its simulators ran more than this fraction of their steps on
#: a drive that came late (late_drive_steps / steps on /diagnostics): then one cell at a time.
#: Between what a quiet 8-cell plant's loops miss (its controllers 0.28 % of their cycles) and the
#: 4.2 % at which 12 cells gave one T_up 14.8 % long (docs/performance.md, "Many cells on one
#: machine"); the VM shared with another test suite showed 10-60 %.
LATE_STEPS_LIMIT = 0.02
#: How long the host's idle CPU and the cells' diagnostics are sampled before the first stroke:
#: two of the simulators' 1 s diagnostics periods.
LOAD_SAMPLE_S = 2.0


@dataclass(frozen=True)
class HostLoad:
    """What the fleet measured before stroking: the host's idle CPU (None where /proc/stat is not
    readable) and the fraction of the cells' simulator steps run on a late drive (None: no
    simulator reported), over ``sample_s``."""

    idle_cores: float | None
    cores: int
    late_steps: float | None
    sample_s: float


def choose_concurrency(cells: int, load: HostLoad) -> tuple[int, str]:
    """How many of ``cells`` to stroke at once under ``load``, and why, as the output says it.

    A plant whose loops already run late gets one stroke at a time; otherwise as many as the idle
    CPU holds at STROKE_CORES each beside RESERVE_CORES left free, at least one. Nothing measured:
    all at once, as before.
    """
    late = (
        ''
        if load.late_steps is None
        else f'; {100 * load.late_steps:.1f} % of simulator steps on a late drive'
    )
    if load.late_steps is not None and load.late_steps > LATE_STEPS_LIMIT:
        return 1, (
            f'the plant is behind already: {100 * load.late_steps:.1f} % of its simulator steps '
            f'ran on a late drive over {load.sample_s:g} s (more than '
            f'{100 * LATE_STEPS_LIMIT:g} %)'
        )
    if load.idle_cores is None:
        return cells, f'host load not measurable here{late}: all at once'
    room = max(1, math.floor((load.idle_cores - RESERVE_CORES) / STROKE_CORES + 1e-9))
    return min(cells, room), (
        f'{load.idle_cores:.2f} of {load.cores} cores idle over {load.sample_s:g} s{late}: room '
        f'for {room} at {STROKE_CORES:g} core each beside {RESERVE_CORES:g} core kept free'
    )


def cpu_ticks() -> tuple[int, int] | None:
    """(idle, total) jiffies of all cores since boot; None where /proc/stat is not readable."""
    try:
        with open('/proc/stat', encoding='ascii') as stat:
            values = [int(v) for v in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return values[3] + values[4], sum(values)  # idle + iowait


def measure_load(
    node,
    spin_once: Callable[[], None],
    namespaces: Sequence[str],
    sample_s: float = LOAD_SAMPLE_S,
    clock: Callable[[], float] = time.monotonic,
) -> HostLoad:
    """The :class:`HostLoad` over ``sample_s``: this host's idle CPU from /proc/stat, and the late
    drive steps the simulators of ``namespaces`` report on /diagnostics (their own host's, wherever
    it runs; docs/diagnostics.md)."""
    from diagnostic_msgs.msg import DiagnosticArray

    wanted = {
        '/'.join(('', *filter(None, ns.split('/')), f'{SIM_NODE}: {SIM_STATUS}'))
        for ns in namespaces
    }
    counts = {'steps': 0, 'late_drive_steps': 0}

    def on_diagnostics(msg) -> None:
        for status in msg.status:
            if status.name in wanted:
                values = {kv.key: kv.value for kv in status.values}
                for key in counts:
                    counts[key] += int(values.get(key, 0))

    subscription = node.create_subscription(
        DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 100
    )
    try:
        before, start_s = cpu_ticks(), clock()
        while clock() - start_s < sample_s:
            spin_once()
        after, elapsed_s = cpu_ticks(), clock() - start_s
    finally:
        node.destroy_subscription(subscription)
    cores = os.cpu_count() or 1
    idle_cores = None
    if before is not None and after is not None and after[1] > before[1]:
        idle_cores = cores * (after[0] - before[0]) / (after[1] - before[1])
    steps = counts['steps']
    return HostLoad(
        idle_cores=idle_cores,
        cores=cores,
        late_steps=counts['late_drive_steps'] / steps if steps else None,
        sample_s=round(elapsed_s, 1),
    )


class Phase(Enum):
    PENDING = 'pending'
    WAITING = 'waiting for server'
    SENT = 'goal sent'
    RUNNING = 'running'
    CANCELLING = 'cancelling'
    DONE = 'done'


@dataclass
class CellRun:
    """One cell's autotune: where it is, its last feedback, and at the end its result fields."""

    namespace: str
    phase: Phase = Phase.PENDING
    since_s: float = 0.0
    step: int = -1
    step_name: str = ''
    result: dict[str, object] = field(default_factory=dict)
    cancel_reason: str = (
        ''  # why this fleet cancelled the goal (Ctrl-C, its timeout); '' if it did not
    )
    _goal_future: object = None
    _goal_handle: object = None
    _result_future: object = None

    @property
    def success(self) -> bool:
        return bool(self.result.get('success'))

    def record(self) -> dict[str, object]:
        """The srv response fields plus ``namespace`` (a cell that never ran: zeros and its
        reason)."""
        return {
            'namespace': self.namespace,
            **{name: self.result.get(name, NOT_RUN[name]) for name in RESULT_FIELDS},
        }


def discover_cells(node) -> list[str]:
    """Namespaces of every cell on the graph: those with an ``autotune`` service of the Autotune
    type."""
    return sorted(
        name.rsplit('/', 1)[0] or '/'
        for name, types in node.get_service_names_and_types()
        if name.rsplit('/', 1)[-1] == AUTOTUNE and AUTOTUNE_SRV_TYPE in types
    )


def cells_pending(node, found: Sequence[str]) -> set[str]:
    """Namespaces with an autotune node on the graph whose autotune service is not yet seen: a
    host's nodes and its endpoints are discovered apart, so such a cell is on its way."""
    return {
        namespace or '/'
        for name, namespace in node.get_node_names_and_namespaces()
        if name == AUTOTUNE_NODE
    } - set(found)


def watch_for_cells(
    node,
    spin_once: Callable[[], None],
    *,
    settle_s: float = DISCOVERY_SETTLE_S,
    timeout_s: float = DISCOVERY_TIMEOUT_S,
    clock: Callable[[], float] = time.monotonic,
) -> list[str]:
    """The cells on the graph once it has settled: no cell or autotune node new for
    ``settle_s``, and every autotune node's service seen; what was found at ``timeout_s``
    otherwise (``[]``: none).

    An empty graph never counts as settled: a client started right after its plant may see nothing
    for seconds, and that must not read as "no plant".
    """
    found: list[str] = []
    pending: set[str] = set()
    start_s = stable_since_s = clock()
    while clock() - start_s < timeout_s and (
        not found or pending or clock() - stable_since_s < settle_s
    ):
        spin_once()
        now_found = discover_cells(node)
        now_pending = cells_pending(node, now_found)
        if now_found != found or now_pending - pending:
            stable_since_s = clock()
        found, pending = now_found, now_pending
    return found


class Fleet:
    """Autotunes ``namespaces`` with at most ``concurrency`` at once; see the module docstring.

    ``on_change(run)`` is called at each phase change and each new step of a cell (live progress).
    """

    def __init__(
        self,
        node,
        executor,
        namespaces: Sequence[str],
        *,
        goal,
        concurrency: int | None = None,
        timeout_s: float = 300.0,
        on_change: Callable[[CellRun], None] | None = None,
    ) -> None:
        if concurrency is not None and concurrency < 1:
            raise ValueError(f'concurrency must be at least 1, got {concurrency}')
        self._node, self._executor, self._goal, self._timeout_s = node, executor, goal, timeout_s
        self._concurrency = concurrency or len(namespaces)
        self._on_change = on_change or (lambda _run: None)
        self.runs = [CellRun('/' + ns.strip('/')) for ns in namespaces]
        self._senders = {
            run.namespace: GoalSender(node, Autotune, f'{run.namespace.rstrip("/")}/{AUTOTUNE}')
            for run in self.runs
        }

    def run(self) -> list[CellRun]:
        """Autotune every cell; on KeyboardInterrupt cancel the running ones, wait for them, then
        re-raise."""
        try:
            while not all(run.phase is Phase.DONE for run in self.runs):
                self._advance()
                self._executor.spin_once(timeout_sec=0.05)
        except KeyboardInterrupt:
            self.cancel()
            raise
        return self.runs

    def cancel(self) -> None:
        """Cancel the running goals and wait (bounded) until each has ended; cells not started end
        as such."""
        for run in self.runs:
            if run.phase in (Phase.PENDING, Phase.WAITING):
                self._finish(run, message='not started: cancelled')
            elif run.phase in (Phase.SENT, Phase.RUNNING):
                self._cancel(run, 'cancelled')
        deadline = time.monotonic() + ANSWER_WAIT_S
        while time.monotonic() < deadline and not all(
            run.phase is Phase.DONE for run in self.runs
        ):
            self._advance()
            self._executor.spin_once(timeout_sec=0.05)
        for run in self.runs:
            if run.phase is not Phase.DONE:
                self._finish(run, message='cancelled; no result within the wait')

    # --- the state machine of each cell
    # -------------------------------------------------------------
    def _advance(self) -> None:
        now = time.monotonic()
        active = sum(
            run.phase in (Phase.WAITING, Phase.SENT, Phase.RUNNING, Phase.CANCELLING)
            for run in self.runs
        )
        for run in self.runs:
            sender = self._senders[run.namespace]
            if run.phase is Phase.PENDING and active < self._concurrency:
                active += 1
                self._set(run, Phase.WAITING)
            if run.phase is Phase.WAITING:
                if sender.client.server_is_ready():
                    run._goal_future = sender.send_goal_async(
                        self._goal, feedback_callback=self._feedback(run), timeout_s=ANSWER_WAIT_S
                    )
                    self._set(run, Phase.SENT)
                elif now - run.since_s > SERVER_WAIT_S:
                    self._finish(
                        run,
                        message=f'no autotune action at {run.namespace}/{AUTOTUNE} '
                        f'within {SERVER_WAIT_S:g} s: is the cell running?',
                    )
            elif run.phase is Phase.SENT and run._goal_future.done():
                if (error := run._goal_future.exception()) is not None:
                    self._finish(run, message=f'the autotune goal was {error}')
                elif not (handle := run._goal_future.result()).accepted:
                    self._finish(run, message='the autotune goal was not accepted')
                else:
                    run._goal_handle, run._result_future = handle, handle.get_result_async()
                    self._set(run, Phase.RUNNING)
            elif (
                run.phase is Phase.CANCELLING
                and run._result_future is None
                and run._goal_future.done()
            ):
                # cancelled before its goal was answered
                lost = run._goal_future.exception() is not None
                handle = None if lost else run._goal_future.result()
                if handle is None or not handle.accepted:
                    self._finish(run, message=run.cancel_reason)
                else:
                    run._goal_handle, run._result_future = handle, handle.get_result_async()
                    handle.cancel_goal_async()
            elif (
                run.phase in (Phase.RUNNING, Phase.CANCELLING)
                and run._result_future is not None
                and run._result_future.done()
            ):
                result = run._result_future.result().result
                fields = {name: getattr(result, name) for name in RESULT_FIELDS}
                if run.cancel_reason:
                    fields['success'] = False
                    fields['message'] = f"{run.cancel_reason}: {fields['message']}"
                self._finish(run, **fields)
            elif run.phase is Phase.RUNNING and now - run.since_s > self._timeout_s:
                self._cancel(run, f'no result within {self._timeout_s:g} s, cancelled')
            elif run.phase is Phase.CANCELLING and now - run.since_s > ANSWER_WAIT_S:
                self._finish(
                    run,
                    message=f'{run.cancel_reason}; the cell did not answer the cancel within '
                    f'{ANSWER_WAIT_S:g} s',
                )

    def _cancel(self, run: CellRun, reason: str) -> None:
        run.cancel_reason = reason
        if run._goal_handle is not None:
            run._goal_handle.cancel_goal_async()
        self._set(run, Phase.CANCELLING)

    def _feedback(self, run: CellRun) -> Callable[[object], None]:
        def on_feedback(msg) -> None:
            if msg.feedback.step != run.step:
                run.step, run.step_name = msg.feedback.step, msg.feedback.step_name
                self._on_change(run)

        return on_feedback

    def _set(self, run: CellRun, phase: Phase) -> None:
        run.phase, run.since_s = phase, time.monotonic()
        self._on_change(run)

    def _finish(self, run: CellRun, **fields: object) -> None:
        run.result = {'success': False, **fields}
        self._set(run, Phase.DONE)


def table(runs: Iterable[CellRun]) -> str:
    """The fleet's results, one line per cell."""
    lines = [
        f"{'namespace':16} {'result':7} {'T_up s':>7} {'T_down s':>8} {'kp':>7} {'ti s':>7} "
        f"{'td s':>7} "
        f"{'tr s':>7} {'time s':>6}  message"
    ]
    for run in runs:
        r = run.record()
        lines.append(
            f"{r['namespace']:16} {'ok' if r['success'] else 'FAILED':7} {r['t_up_s']:7.3f} "
            f"{r['t_down_s']:8.3f} "
            f"{r['kp']:7.3g} {r['ti_s']:7.3g} {r['td_s']:7.3g} {r['tr_s']:7.3g} "
            f"{r['duration_s']:6.1f}  "
            f"{'' if r['success'] else r['message']}"
        )
    return '\n'.join(lines)
