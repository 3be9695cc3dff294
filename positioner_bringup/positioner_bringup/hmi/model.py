"""The HMI's picture of the plant: one row per cell found on the domain, the last minute of each
cell's trend, the alarm events to store and the autotunes the HMI runs. Plain Python, no ROS.

The rclpy shell feeds it from its executor thread (statuses at 25 Hz, /diagnostics, the 400 Hz
state of a watched valve) and the web shell reads it from the asyncio loop at the browser's pace,
so every method takes one lock and hands out copies: nothing here waits on either side, and
every buffer is bounded (the trends by time, the events by count).
"""

from __future__ import annotations

import concurrent.futures
import copy
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields

from positioner_controller.diagnostics import ALARM_BITS
from positioner_runtime.names import AUTOTUNE_NODE, CONTROLLER_NODE, SIM_NODE
from positioner_runtime.write_protect import REASON_PREFIX

MODES = ('auto', 'manual', 'out_of_service')  # PositionerStatus.AUTO, MANUAL, OUT_OF_SERVICE
#: diagnostic_msgs levels (OK, WARN, ERROR, STALE) as the page colours them.
SEVERITIES = {0: 'ok', 1: 'warn', 2: 'error', 3: 'stale'}
#: The trend the valve page shows, and how finely: one point per TREND_PERIOD_S of the statuses,
#: one per STATE_PERIOD_S of the 400 Hz state (decimated) while the page is watched.
TREND_S = 60.0
TREND_PERIOD_S = 0.1
STATE_PERIOD_S = 0.05
#: Alarm events waiting for the history store; beyond it the oldest are dropped (and counted).
MAX_PENDING_EVENTS = 1000
#: The steps of a job kept for its page (Algorithm 1 has 7; feedback comes every 0.5 s).
MAX_JOB_STEPS = 64
#: The experiments the HMI runs on a valve, one at a time per valve, each as a :class:`Job`, and
#: how the page names one.
JOB_KINDS = {'autotune': 'an autotune', 'signature': 'a signature test', 'steptest': 'a step test'}
#: The statuses a step test keeps of its valve (25 Hz: 200 s, the slowest preset's whole test).
MAX_RECORDED = 5000


@dataclass(frozen=True)
class StatusSample:
    """What the HMI takes of a PositionerStatus (the shell converts the message)."""

    stamp_s: float
    mode: int
    command_pct: float
    setpoint_pct: float
    travel_pct: float
    drive: float
    kp: float
    ti_s: float
    td_s: float
    tr_s: float
    alarms: int


@dataclass(frozen=True)
class AlarmEvent:
    namespace: str
    at_s: float  # wall clock
    alarm: str
    severity: str
    raised: bool


@dataclass
class Row:
    """One cell as the overview shows it."""

    namespace: str
    actuator: str = ''
    mode: str = ''
    command_pct: float = math.nan
    setpoint_pct: float = math.nan
    travel_pct: float = math.nan
    drive: float = math.nan
    kp: float = math.nan
    ti_s: float = math.nan
    td_s: float = math.nan
    tr_s: float = math.nan
    alarm_bits: int = 0
    #: detector -> (severity, message), from the controller's /diagnostics
    detectors: dict[str, tuple[str, str]] = field(default_factory=dict)
    fail_safe: bool | None = None
    sim_message: str = ''
    write_protect: bool = False
    autotune_running: bool = False
    autotune_step: str = ''
    last_refusal: str = ''
    last_autotune: dict | None = None
    status_stamp_s: float = math.nan
    status_seen_s: float = math.nan

    def alarms(self) -> list[dict[str, str]]:
        """The alarms by name, each with its severity and the detector's message."""
        return [
            {
                'name': name,
                'severity': self.detectors.get(name, ('warn', ''))[0],
                'message': self.detectors.get(name, ('', ''))[1],
            }
            for name, bit in ALARM_BITS.items()
            if self.alarm_bits & bit
        ]

    def view(self) -> dict:
        """The row as JSON data (NaN as None: JSON has no NaN)."""
        data = {
            key: (None if isinstance(value, float) and not math.isfinite(value) else value)
            for key, value in asdict(self).items()
            if key not in ('detectors', 'alarm_bits')
        }
        data['alarms'] = self.alarms()
        data['in_alarm'] = bool(self.alarm_bits) or bool(self.fail_safe)
        return data


@dataclass
class Job:
    """An experiment the HMI started on a valve (a kind of :data:`JOB_KINDS`): who, with which
    options, its steps as they came, its end. ``plot`` (the signature's branches, the step test's
    response) is large: it is sent once, on its own (:meth:`Plant.job_plot`), never in the
    page's snapshots."""

    namespace: str
    user: str
    kind: str
    options: dict
    started_s: float  # wall clock
    state: str = 'sending'  # sending, running, cancelling, done
    steps: list[dict] = field(default_factory=list)
    result: dict | None = None
    plot: dict | None = None
    id: int = 0  # given by Plant.start_job: the page fetches a plot once per job

    def view(self) -> dict:
        """The job as JSON data, without its plot (copied in every snapshot: kept small)."""
        data = {
            f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self) if f.name != 'plot'
        }
        data['has_plot'] = self.plot is not None
        return data


class Trend:
    """The last TREND_S of one cell: (t, travel, set point, command, drive) from the statuses,
    (t, chamber kPa, supply kPa, drive) from the decimated state."""

    def __init__(self) -> None:
        self.status: deque[tuple[float, float, float, float, float]] = deque(
            maxlen=int(TREND_S / TREND_PERIOD_S) + 1
        )
        self.state: deque[tuple[float, float, float, float]] = deque(
            maxlen=int(TREND_S / STATE_PERIOD_S) + 1
        )


def _keep_last_minute(points: deque) -> None:
    while points and points[0][0] < points[-1][0] - TREND_S:
        points.popleft()


def done_future(value: object = '') -> concurrent.futures.Future:
    """A future already answered ``value`` (a backend's '' for done)."""
    future: concurrent.futures.Future = concurrent.futures.Future()
    future.set_result(value)
    return future


def split_status_name(name: str) -> tuple[str, str, str] | None:
    """``/valve_01/positioner_controller: supply_pressure`` -> (``/valve_01``, node, what)."""
    node, sep, what = name.partition(': ')
    if not sep or '/' not in node:
        return None
    namespace, _, node_name = node.rpartition('/')
    return namespace or '/', node_name, what


class Plant:
    """The rows of the cells found, their trends, alarm events and HMI autotunes; thread-safe."""

    def __init__(self, wall: Callable[[], float] = time.time) -> None:
        self._wall = wall
        self._lock = threading.Lock()
        self._rows: dict[str, Row] = {}
        self._trends: dict[str, Trend] = {}
        self._events: deque[AlarmEvent] = deque(maxlen=MAX_PENDING_EVENTS)
        self.events_dropped = 0
        self._jobs: dict[str, Job] = {}
        self._job_ids = 0
        #: namespace -> (t, command, set point, travel) of every status while a step test records
        self._recording: dict[str, deque[tuple[float, float, float, float]]] = {}
        self._version = 0

    # --- fed by the rclpy shell -------------------------------------------------------------
    def set_cells(self, namespaces: Iterable[str]) -> None:
        """The cells on the graph now: new ones get a row, gone ones lose theirs."""
        found = set(namespaces)
        with self._lock:
            for namespace in found - self._rows.keys():
                self._rows[namespace] = Row(namespace)
                self._trends[namespace] = Trend()
            for namespace in self._rows.keys() - found:
                del self._rows[namespace], self._trends[namespace]
            self._version += 1

    def on_status(self, namespace: str, sample: StatusSample) -> None:
        with self._lock:
            row = self._rows.get(namespace)
            if row is None:
                return
            now = self._wall()
            raised = sample.alarms & ~row.alarm_bits
            cleared = row.alarm_bits & ~sample.alarms
            for name, bit in ALARM_BITS.items():
                if (raised | cleared) & bit:
                    if len(self._events) == self._events.maxlen:
                        self.events_dropped += 1
                    severity = row.detectors.get(name, ('warn', ''))[0] if raised & bit else 'ok'
                    self._events.append(
                        AlarmEvent(namespace, now, name, severity, bool(raised & bit))
                    )
            row.mode = MODES[sample.mode] if sample.mode < len(MODES) else str(sample.mode)
            row.command_pct, row.setpoint_pct = sample.command_pct, sample.setpoint_pct
            row.travel_pct, row.drive, row.alarm_bits = (
                sample.travel_pct,
                sample.drive,
                sample.alarms,
            )
            row.kp, row.ti_s, row.td_s, row.tr_s = sample.kp, sample.ti_s, sample.td_s, sample.tr_s
            row.status_stamp_s, row.status_seen_s = sample.stamp_s, now
            trend = self._trends[namespace].status
            if not trend or sample.stamp_s - trend[-1][0] >= TREND_PERIOD_S:
                trend.append(
                    (
                        sample.stamp_s,
                        sample.travel_pct,
                        sample.setpoint_pct,
                        sample.command_pct,
                        sample.drive,
                    )
                )
                _keep_last_minute(trend)
            recording = self._recording.get(namespace)
            if recording is not None and (not recording or sample.stamp_s > recording[-1][0]):
                recording.append(
                    (sample.stamp_s, sample.command_pct, sample.setpoint_pct, sample.travel_pct)
                )
            self._version += 1

    def on_state(
        self, namespace: str, stamp_s: float, chamber_kpa: float, supply_kpa: float, drive: float
    ) -> None:
        """One 400 Hz state of a watched valve, kept one in STATE_PERIOD_S."""
        with self._lock:
            trend = self._trends.get(namespace)
            if trend is not None and (
                not trend.state or stamp_s - trend.state[-1][0] >= STATE_PERIOD_S
            ):
                trend.state.append((stamp_s, chamber_kpa, supply_kpa, drive))
                _keep_last_minute(trend.state)

    def on_diagnostic(
        self, name: str, level: int, message: str, values: dict[str, str], hardware_id: str
    ) -> None:
        """One /diagnostics status of any node: the ones of a cell's nodes fill its row."""
        parts = split_status_name(name)
        if parts is None:
            return
        namespace, node, what = parts
        with self._lock:
            row = self._rows.get(namespace)
            if row is None:
                return
            if node == CONTROLLER_NODE and what in ALARM_BITS:
                row.detectors[what] = (SEVERITIES.get(level, 'warn'), message)
            elif node == SIM_NODE and what == 'actuator':
                row.actuator = hardware_id
                row.fail_safe = values.get('drive_source') == 'FAIL_SAFE'
                row.sim_message = message
            elif node == AUTOTUNE_NODE and what == 'autotune':
                row.write_protect = values.get('write_protect') == 'true'
                row.autotune_running = values.get('running') == 'True'
                row.autotune_step = values.get('step', '')
                row.last_refusal = (
                    '' if values.get('last_refusal') == 'none' else values.get('last_refusal', '')
                )
            self._version += 1

    def set_last_autotune(self, namespace: str, record: dict | None) -> None:
        with self._lock:
            if namespace in self._rows:
                self._rows[namespace].last_autotune = record
                self._version += 1

    # --- the HMI's experiments --------------------------------------------------------------
    def start_job(self, job: Job) -> str:
        """Register ``job``; the reason it may not run ('' if it may): one at a time per valve."""
        with self._lock:
            running = self._jobs.get(job.namespace)
            if running is not None and running.state != 'done':
                return (
                    f'{JOB_KINDS[running.kind]} started by {running.user} is running on '
                    f'{job.namespace}'
                )
            self._job_ids += 1
            job.id = self._job_ids
            self._jobs[job.namespace] = job
            self._version += 1
            return ''

    def update_job(self, namespace: str, **changes) -> None:
        """Set fields of the cell's job; ``step=`` appends a step (bounded)."""
        with self._lock:
            job = self._jobs.get(namespace)
            if job is None:
                return
            step = changes.pop('step', None)
            if step is not None and len(job.steps) < MAX_JOB_STEPS:
                job.steps.append(step)
            for key, value in changes.items():
                setattr(job, key, value)
            row = self._rows.get(namespace)
            if job.state == 'done' and row is not None:
                # its result is in: the autotune's 1 Hz /diagnostics would say so up to 1 s later
                row.autotune_running, row.autotune_step = False, ''
            self._version += 1

    def job(self, namespace: str) -> dict | None:
        with self._lock:
            job = self._jobs.get(namespace)
            return None if job is None else job.view()

    def job_plot(self, namespace: str) -> dict | None:
        """The plot data of the cell's last job: (its id, the data), None without."""
        with self._lock:
            job = self._jobs.get(namespace)
            return None if job is None or job.plot is None else {'id': job.id, **job.plot}

    def start_recording(self, namespace: str) -> None:
        """Keep every status of the cell (t, command, set point, travel) from now (a step
        test's)."""
        with self._lock:
            self._recording[namespace] = deque(maxlen=MAX_RECORDED)

    def stop_recording(self, namespace: str) -> list[tuple[float, float, float, float]]:
        """End the recording; what it kept."""
        with self._lock:
            return list(self._recording.pop(namespace, ()))

    def recorded(self, namespace: str, since_s: float = -math.inf) -> list[tuple]:
        """The recording's samples newer than ``since_s``."""
        with self._lock:
            return [p for p in self._recording.get(namespace, ()) if p[0] > since_s]

    # --- read by the web shell --------------------------------------------------------------
    @property
    def version(self) -> int:
        """Changes with every update: the web shell sends nothing while it stands still."""
        return self._version

    def namespaces(self) -> list[str]:
        with self._lock:
            return sorted(self._rows)

    def rows(self) -> list[dict]:
        with self._lock:
            return [self._rows[ns].view() for ns in sorted(self._rows)]

    def row(self, namespace: str) -> dict | None:
        with self._lock:
            row = self._rows.get(namespace)
            return None if row is None else row.view()

    def trend(
        self, namespace: str, since_s: float = -math.inf, state_since_s: float = -math.inf
    ) -> dict | None:
        """The trend's points newer than ``since_s`` (statuses) and ``state_since_s`` (state):
        a page that has the older ones is sent the new ones only."""
        with self._lock:
            trend = self._trends.get(namespace)
            if trend is None:
                return None
            return {
                'status': [p for p in trend.status if p[0] > since_s],
                'state': [p for p in trend.state if p[0] > state_since_s],
            }

    def drain_events(self) -> list[AlarmEvent]:
        with self._lock:
            events = list(self._events)
            self._events.clear()
            return events


#: The writes that need the valve idle (no experiment running), that out_of_service refuses, that
#: a write-protected cell refuses as a whole, and that need the controller in AUTO.
NEEDS_IDLE = ('setpoint', 'autotune', 'settings', 'signature', 'steptest')
NOT_OUT_OF_SERVICE = ('setpoint', 'autotune', 'signature', 'steptest')
EXPERIMENTS = ('autotune', 'signature', 'steptest')
NEEDS_AUTO = ('steptest',)


def refusal(row: dict, action: str, job: dict | None = None) -> str:
    """Why the HMI refuses ``action`` on the cell of ``row`` before asking it ('' if it does not):
    what the cell would refuse anyway, said at once with its reason. The cell still has the last
    word: a write it refuses comes back with its own reason."""
    own = job is not None and job['state'] != 'done'
    running = JOB_KINDS[job['kind']] if own else 'an autotune' if row['autotune_running'] else ''
    if action in NEEDS_IDLE and running:
        return f"{running} is running on {row['namespace']}: wait for it or cancel it"
    if action in NOT_OUT_OF_SERVICE and row['mode'] == 'out_of_service':
        return (
            f"{row['namespace']} is out_of_service: the controller holds the stem and refuses "
            f'{"set points" if action == "setpoint" else "experiments"}; set the mode first'
        )
    if action in EXPERIMENTS and row['write_protect']:
        return (
            f'{REASON_PREFIX}: the {JOB_KINDS[action].split(" ", 1)[1]} of {row["namespace"]} '
            'refused; its nodes were started write protected, which cannot be changed while they '
            'run'
        )
    if action in NEEDS_AUTO and row['mode'] != 'auto':
        return (
            f"{row['namespace']} is in {row['mode'] or 'no known mode'}: a step test moves the "
            'set point, which only AUTO follows; set the mode to auto first'
        )
    if action == 'cancel' and not running:
        return f"nothing the HMI can cancel is running on {row['namespace']}"
    return ''
