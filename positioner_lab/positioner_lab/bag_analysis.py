"""Offline analysis of a recorded cell: what the autotune identified, how the loop answered.

A rosbag2 bag (MCAP or sqlite3, as ``positioner record`` writes it) is read into a
:class:`Recording`, one numpy series per topic of one cell. On it:

* :func:`find_experiments` - every span of ``actuator/state`` whose drive is forced (charge,
  discharge, hold) is one run of Algorithm 1. Its samples, from the one before the first forced
  drive, are replayed through the autotune's own :func:`identify_samples`, exactly as the live node
  fed them (header stamp, travel, chamber pressure, charge in force), so the offline figures are the live ones.
* :func:`find_steps` - command steps in AUTO, measured by :func:`positioner_lab.metrics.step_metrics`
  on the travel of ``actuator/state`` (every sample) put on the CV scale by the travel range and
  action the status carries, each from the first status showing the new command (the controller
  publishes one at each change) up to the next change.
* :func:`static_characteristic` - travel against command where the bag holds a sweep up and down.

Times are header stamps on the stamped topics (the clock the nodes ran on) and the bag's receive
time on ``std_msgs/Float64`` topics, which carry no stamp. The percentages are those of
``positioner/status``: the CV scale, 0..100 % of the identified range x1..x2 (by the controller's own
:meth:`~positioner_controller.pid.PidSettings.travel_cv`).
"""
from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple, Self

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError

from positioner_autotune.identification import (FailureReason, IdentificationConfig, IdentificationError,
                                                IdentificationResult, identify_samples)
from positioner_autotune.rules import SETTINGS
from positioner_autotune.timestamps import stamp_s
from positioner_controller.pid import ACTIONS, Mode, PidSettings
from positioner_lab.bags import BagError, BagWriter, jazzy_typestore, open_reader
from positioner_lab.errors import LabError
from positioner_lab.metrics import StepMetrics, step_metrics
from positioner_sim.model import DriveSource

ACTUATOR_STATE = 'positioner_msgs/msg/ActuatorState'
POSITIONER_STATUS = 'positioner_msgs/msg/PositionerStatus'
FLOAT64 = 'std_msgs/msg/Float64'
STATE_TOPIC, STATUS_TOPIC, COMMAND_TOPIC, DRIVE_TOPIC = (
    'actuator/state', 'positioner/status', 'positioner/command', 'actuator/drive')


class BagAnalysisError(LabError, ValueError):
    """A bag cannot be analysed (missing, empty, corrupt, not a cell's); the message names path and topic."""


# --- the recording ------------------------------------------------------------------------------
class _Series:
    """Columns of one topic, of equal length, the first the sample times ``t_s``."""

    t_s: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    def select(self, index: Any) -> Self:
        """The samples at ``index`` (indices, a slice or a mask)."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})


@dataclass(frozen=True)
class StateSeries(_Series):
    """``actuator/state``: the sensors at the control rate; ``t_s`` is the header stamp."""

    t_s: np.ndarray
    travel_mm: np.ndarray
    chamber_pressure_kpa: np.ndarray
    supply_pressure_kpa: np.ndarray
    drive: np.ndarray
    drive_source: np.ndarray  # DriveSource values


@dataclass(frozen=True)
class StatusSeries(_Series):
    """``positioner/status``: the controller's view at its status rate and at each change of command or
    mode; ``t_s`` is the header stamp (that of the sample the cycle ran on)."""

    t_s: np.ndarray
    mode: np.ndarray  # Mode values
    command_pct: np.ndarray
    setpoint_pct: np.ndarray
    travel_pct: np.ndarray
    error_pct: np.ndarray
    drive: np.ndarray
    kp: np.ndarray
    ti_s: np.ndarray
    td_s: np.ndarray
    tr_s: np.ndarray
    x1_mm: np.ndarray
    x2_mm: np.ndarray
    action: np.ndarray  # PositionerStatus.DIRECT (0) or REVERSE (1): the index in pid.ACTIONS
    stale_input: np.ndarray


@dataclass(frozen=True)
class ValueSeries(_Series):
    """A ``std_msgs/Float64`` topic; ``t_s`` is the bag's receive time (the message has no stamp)."""

    t_s: np.ndarray
    value: np.ndarray


class _Topic(NamedTuple):
    msgtype: str
    series: type
    field: str  # of Recording


_DTYPES = {'drive_source': np.uint8, 'mode': np.uint8, 'action': np.uint8, 'stale_input': bool}
# Topics relative to the cell's namespace.
_TOPICS = {STATE_TOPIC: _Topic(ACTUATOR_STATE, StateSeries, 'states'),
           STATUS_TOPIC: _Topic(POSITIONER_STATUS, StatusSeries, 'status'),
           COMMAND_TOPIC: _Topic(FLOAT64, ValueSeries, 'commands'),
           DRIVE_TOPIC: _Topic(FLOAT64, ValueSeries, 'drives')}


def series_of(cls: type, rows: Sequence[tuple]) -> Any:
    """A series of ``cls`` from rows in its field order (empty arrays for no rows)."""
    names = [field.name for field in fields(cls)]
    columns = zip(*rows) if rows else [()] * len(names)
    return cls(**{name: np.array(column, dtype=_DTYPES.get(name, float)) for name, column in zip(names, columns)})


def _in_time_order(series: _Series) -> _Series:
    """Only the samples stamped later than every one before, as the live nodes take them."""
    t = series.t_s
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    return series if keep.all() else series.select(keep)


@dataclass(frozen=True)
class Recording:
    """One cell's topics from a bag (or a virtual session); absent topics are empty series."""

    path: Path | None
    namespace: str  # '' for the root namespace
    states: StateSeries
    status: StatusSeries
    commands: ValueSeries
    drives: ValueSeries

    @property
    def start_s(self) -> float:
        return float(self.states.t_s[0])

    @property
    def duration_s(self) -> float:
        return float(self.states.t_s[-1] - self.states.t_s[0])

    def counts(self) -> dict[str, int]:
        """Samples per topic, named relative to the namespace."""
        return {topic: len(getattr(self, spec.field)) for topic, spec in _TOPICS.items()}


# --- reading and writing bags -------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    """Jazzy's types plus the installed positioner_msgs, for bags that carry no definitions and for writing."""
    try:
        return jazzy_typestore()
    except BagError as err:
        raise BagAnalysisError(str(err)) from err


def _normalise_namespace(namespace: str) -> str:
    stripped = namespace.strip('/')
    return f'/{stripped}' if stripped else ''


@contextlib.contextmanager
def _open(path: Path) -> Iterator[AnyReader]:
    """The bag at ``path`` (its directory or storage file, whatever its name) open for reading."""
    try:
        reader = open_reader(path, default_typestore=_typestore())
    except BagError as err:
        raise BagAnalysisError(str(err)) from err
    try:
        reader.open()
    except (AnyReaderError, OSError) as err:
        raise BagAnalysisError(f'{path} is not a readable rosbag2 bag (truncated or corrupt?): {err}') from err
    try:
        yield reader
    finally:
        reader.close()


def _cell_namespace(path: Path, reader: AnyReader, namespace: str | None) -> str:
    """The namespace of the one cell in the bag, or the one asked for."""
    suffix = f'/{STATE_TOPIC}'
    cells = sorted(topic[:-len(suffix)] for topic, info in reader.topics.items()
                   if topic.endswith(suffix) and info.msgtype == ACTUATOR_STATE)
    if not cells:
        held = ', '.join(f'{topic} ({info.msgtype})' for topic, info in sorted(reader.topics.items())) or 'no topics'
        raise BagAnalysisError(f'{path} is not a positioner cell recording: no {ACTUATOR_STATE} topic '
                               f'NS/{STATE_TOPIC}; it holds {held}')
    if namespace is not None:
        wanted = _normalise_namespace(namespace)
        if wanted not in cells:
            raise BagAnalysisError(f'{path} has no cell in namespace {wanted or "/"!r}; '
                                   f'its cells: {", ".join(c or "/" for c in cells)}')
        return wanted
    if len(cells) > 1:
        raise BagAnalysisError(f'{path} holds {len(cells)} cells ({", ".join(c or "/" for c in cells)}); '
                               'name the namespace of one')
    return cells[0]


def load_recording(path: str | Path, namespace: str | None = None) -> Recording:
    """Read one cell's topics from the bag at ``path``; ``namespace`` may be omitted when it holds one cell.

    Stamped samples not later than the ones before them are dropped, as the live nodes ignore them.
    """
    path = Path(path)
    with _open(path) as reader:
        if reader.message_count == 0:
            raise BagAnalysisError(f'{path} holds no messages')
        namespace = _cell_namespace(path, reader, namespace)
        named = {f'{namespace}/{topic}': topic for topic in _TOPICS}
        connections = [c for c in reader.connections
                       if c.topic in named and _TOPICS[named[c.topic]].msgtype == c.msgtype]
        rows: dict[str, list[tuple]] = {topic: [] for topic in _TOPICS}
        for connection, timestamp_ns, message in _messages(path, reader, connections):
            topic = named[connection.topic]
            cls = _TOPICS[topic].series
            if cls is ValueSeries:
                rows[topic].append((timestamp_ns * 1e-9, message.data))
            else:  # the time as the live nodes compute it
                rows[topic].append((stamp_s(message.header.stamp),
                                    *(getattr(message, f.name) for f in fields(cls)[1:])))
    if not rows[STATE_TOPIC]:
        raise BagAnalysisError(f'{path}: {namespace}/{STATE_TOPIC} holds no messages')
    series = {spec.field: series_of(spec.series, rows[topic]) for topic, spec in _TOPICS.items()}
    series['states'], series['status'] = _in_time_order(series['states']), _in_time_order(series['status'])
    return Recording(path=path, namespace=namespace, **series)


def _messages(path: Path, reader: AnyReader, connections: list) -> Iterator[tuple[Any, int, Any]]:
    """Decoded messages; whatever rosbags raises on damaged data becomes one BagAnalysisError."""
    iterator = reader.messages(connections=connections)
    while True:
        try:
            connection, timestamp_ns, raw = next(iterator)
            message = reader.deserialize(raw, connection.msgtype)
        except StopIteration:
            return
        except Exception as err:  # noqa: BLE001 - damaged data raises anything from struct to sqlite errors
            raise BagAnalysisError(f'{path} is truncated or corrupt: reading it failed with '
                                   f'{type(err).__name__}: {err}') from err
        yield connection, timestamp_ns, message


def write_recording(rec: Recording, path: str | Path, *, storage: str = 'mcap') -> Path:
    """Write ``rec`` as a rosbag2 bag (Jazzy format, definitions embedded), the inverse of :func:`load_recording`."""
    path = Path(path)
    store = _typestore()
    header, stamp = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    records: list[tuple[int, str, bytes]] = []
    for topic, (msgtype, cls, field) in _TOPICS.items():
        series, message = getattr(rec, field), store.types[msgtype]
        names = [f.name for f in fields(cls)]
        # Fields a series does not carry are written as 0 (PositionerStatus.alarms: diagnostics_replay recomputes them).
        absent = dict.fromkeys({f.name for f in fields(message)} - {'header', *names}, 0)
        for values in zip(*(getattr(series, name).tolist() for name in names)):
            time_ns = round(values[0] * 1e9)
            if cls is ValueSeries:
                msg = message(data=values[1])
            else:
                sec, nanosec = divmod(time_ns, 10**9)
                msg = message(header=header(stamp=stamp(sec=sec, nanosec=nanosec), frame_id=''),
                              **dict(zip(names[1:], values[1:])), **absent)
            records.append((time_ns, topic, store.serialize_cdr(msg, msgtype)))
    records.sort(key=lambda record: record[0])
    try:
        with BagWriter(path, storage=storage, typestore=store) as writer:
            for topic, spec in _TOPICS.items():
                writer.add_topic(f'{rec.namespace}/{topic}', spec.msgtype)
            for time_ns, topic, raw in records:
                writer.write(f'{rec.namespace}/{topic}', raw, time_ns)
    except BagError as err:
        raise BagAnalysisError(f'cannot write bag {path}: {err}') from err
    return path


# --- identification experiments -----------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentReport:
    """One run of Algorithm 1: its forced-drive span and what replaying it gave."""

    t_start_s: float  # first sample with a forced drive
    t_end_s: float    # last one
    result: IdentificationResult | None
    failure: FailureReason | None = None
    message: str = ''  # why it failed, with the identifier's values

    @property
    def ok(self) -> bool:
        return self.result is not None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


_QUICK_ENDING = [DriveSource.DISCHARGE, DriveSource.CHARGE, DriveSource.DISCHARGE]


def _quick_replay(samples: np.ndarray, sources: np.ndarray,
                  config: IdentificationConfig | None) -> IdentificationResult | None:
    """The result of a quick experiment recorded in ``samples`` (the sample before its span, then the
    span, whose forced drives are ``sources``), or None if the span is no successful quick one."""
    sequence = [int(v) for v in sources[np.concatenate(([True], np.diff(sources.astype(np.int64)) != 0))]]
    if sequence[-3:] != _QUICK_ENDING:
        return None
    try:
        result = identify_samples(samples, config, method='quick')
    except IdentificationError:
        return None
    t_s = samples[:, 0]
    period_s = float(np.median(np.diff(t_s)))
    ends_with_span = abs(t_s[0] + result.duration_s - t_s[-1]) <= 3.0 * period_s
    return result if result.method == 'quick' and ends_with_span else None


def find_experiments(rec: Recording, config: IdentificationConfig | None = None) -> list[ExperimentReport]:
    """Replay every forced-drive span of ``rec.states`` through :func:`identify_samples`.

    The live identifier started at the last sample before its first request took effect, so the
    replay starts at the sample before the span; a span at the very start of the bag has none. A
    span whose forced drives end discharge, charge, discharge may be a quick experiment (a full one
    ends on a charge unless it failed in steps 4-6): it is one if its quick replay succeeds and ends
    where the span does. Anything else replays as full (a quick one that failed before its second
    discharge too, which repeats it unless its step 2 ended early on an empty chamber).
    """
    s = rec.states
    samples = np.column_stack((s.t_s, s.travel_mm, s.chamber_pressure_kpa, s.drive_source == DriveSource.CHARGE))
    reports = []
    for start, stop in _runs(s.drive_source != DriveSource.CONTROLLER):
        span = (float(s.t_s[start]), float(s.t_s[stop - 1]))
        if start == 0:
            reports.append(ExperimentReport(*span, None, FailureReason.INCOMPLETE,
                                            'the bag starts during this experiment: its beginning is missing'))
            continue
        quick = _quick_replay(samples[start - 1:stop], s.drive_source[start:stop], config)
        if quick is not None:
            reports.append(ExperimentReport(*span, quick))
            continue
        try:
            reports.append(ExperimentReport(*span, identify_samples(samples[start - 1:stop], config)))
        except IdentificationError as err:
            reports.append(ExperimentReport(*span, None, err.reason, err.message))
    return reports


class Response(NamedTuple):
    """A full-drive response on the x1..x2 scale, oriented so that it runs from 0 toward 1."""

    t_s: np.ndarray       # since the stem left its start by onset_fraction: dead time removed
    fraction: np.ndarray
    dead_time_s: float    # drive switch to that onset


def normalised_responses(rec: Recording, experiment: ExperimentReport,
                         onset_fraction: float = 0.01) -> tuple[Response, Response]:
    """The charge (step 3, x1 -> x2) and discharge (steps 4-6, x2 -> 5 %) responses of an experiment (Fig. 5)."""
    if experiment.result is None:
        raise BagAnalysisError(f'the experiment at {experiment.t_start_s:.3f} s failed '
                               f'({experiment.failure.value}): it has no x1..x2 to normalise by')
    s = rec.states
    first, last = np.searchsorted(s.t_s, (experiment.t_start_s, experiment.t_end_s))
    switches = np.flatnonzero(np.diff(s.drive_source[first:last + 1])) + first + 1
    bounds = [int(first), *switches.tolist(), int(last) + 1]
    segments = list(zip(bounds[:-1], bounds[1:]))
    kinds = [int(s.drive_source[start]) for start, _ in segments]
    try:
        charge = kinds.index(DriveSource.CHARGE)
        discharge = kinds.index(DriveSource.DISCHARGE, charge + 1)
    except ValueError:
        raise BagAnalysisError(f'the experiment at {experiment.t_start_s:.3f} s has no charge followed by '
                               f'a discharge (drive sources {kinds})') from None
    result = experiment.result
    f = (s.travel_mm - result.x1_mm) / (result.x2_mm - result.x1_mm)
    return (_response(s.t_s, f, segments[charge], onset_fraction),
            _response(s.t_s, 1.0 - f, segments[discharge], onset_fraction))


def _response(t_s: np.ndarray, y: np.ndarray, segment: tuple[int, int], onset_fraction: float) -> Response:
    """``y`` over ``segment`` from the last sample before it, timed from where it left its start."""
    start, stop = segment
    t, y = t_s[start - 1:stop], y[start - 1:stop]
    moved = np.flatnonzero(y - y[0] >= onset_fraction)
    onset = int(moved[0]) if moved.size else 0
    return Response(t - t[onset], y, float(t[onset] - t[0]))


# --- closed-loop steps and the static characteristic ---------------------------------------------
def _levels(st: StatusSeries) -> tuple[list[tuple[int, int]], np.ndarray]:
    """(start, stop) of every run of one finite command in AUTO, and the mask of such samples."""
    cmd = st.command_pct
    valid = (st.mode == Mode.AUTO) & np.isfinite(cmd)
    new = valid.copy()
    new[1:] &= ~valid[:-1] | (cmd[1:] != cmd[:-1])
    starts = np.flatnonzero(new)
    breaks = np.flatnonzero(new | ~valid)
    stops = np.append(breaks, len(cmd))[np.searchsorted(breaks, starts, side='right')]
    return list(zip(starts.tolist(), stops.tolist())), valid


@dataclass(frozen=True)
class StepReport:
    """One command step in AUTO, measured up to the next command change, with the settings in force."""

    t_end_s: float  # last sample of the window
    metrics: StepMetrics
    kp: float
    ti_s: float
    td_s: float
    tr_s: float


def _travel_pct(rec: Recording, index: int, t_from_s: float, t_to_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and travel on the CV scale (%) of the states stamped in [t_from_s, t_to_s), by the
    travel range and action of status ``index``."""
    st, states = rec.status, rec.states
    lo, hi = np.searchsorted(states.t_s, (t_from_s, t_to_s), side='left')
    settings = PidSettings(**{name: float(getattr(st, name)[index]) for name in (*SETTINGS, 'x1_mm', 'x2_mm')},
                           action=ACTIONS[int(st.action[index])])
    return states.t_s[lo:hi], 100.0 * settings.travel_cv(states.travel_mm[lo:hi])


def _window_end_s(st: StatusSeries, stop: int) -> float:
    """Where a run of one command ends: at the status that changed it, or with the recording."""
    return float(st.t_s[stop]) if stop < len(st) else math.inf


def find_steps(rec: Recording, *, min_step_pct: float = 1.0, min_hold_s: float = 1.0) -> list[StepReport]:
    """Every change of the command in AUTO by at least ``min_step_pct``, held at least ``min_hold_s``.

    Smaller or shorter changes (a sweep's stairs) are not steps. Each is measured by
    :func:`step_metrics` on the state travel from the first status showing the new command.
    """
    st = rec.status
    levels, valid = _levels(st)
    reports = []
    for start, stop in levels:
        if start == 0 or not valid[start - 1]:
            continue
        from_pct, to_pct = float(st.command_pct[start - 1]), float(st.command_pct[start])
        t0_s = float(st.t_s[start])
        t, travel = _travel_pct(rec, start, t0_s, _window_end_s(st, stop))
        if abs(to_pct - from_pct) < min_step_pct or len(t) < 3 or t[-1] - t0_s < min_hold_s:
            continue
        metrics = step_metrics(t, travel, t0_s=t0_s, from_pct=from_pct, to_pct=to_pct)
        reports.append(StepReport(float(t[-1]), metrics, *(float(getattr(st, name)[start])
                                                           for name in SETTINGS)))
    return reports


@dataclass(frozen=True)
class StaticReport:
    """Travel against command (Fig. 18): the settled travel of each command level, by approach direction."""

    command_up_pct: np.ndarray    # levels reached from below, ascending (duplicates averaged)
    travel_up_pct: np.ndarray
    command_down_pct: np.ndarray  # levels reached from above, ascending
    travel_down_pct: np.ndarray
    hysteresis_pct: float     # widest gap between the branches at one command, over their common range
    hysteresis_at_pct: float  # the command where it is
    max_deviation_pct: float  # largest |travel - command| of any level: distance from the ideal line
    t_start_s: float
    t_end_s: float


def _branch(command: list[float], travel: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Levels sorted by command, travels of equal commands averaged."""
    unique, inverse = np.unique(np.array(command), return_inverse=True)
    return unique, np.bincount(inverse, weights=travel) / np.bincount(inverse)


def static_characteristic(rec: Recording, *, min_levels: int = 10, min_span_pct: float = 20.0,
                          settled_fraction: float = 0.25) -> StaticReport | None:
    """The static characteristic where the bag sweeps the command up and down, else None.

    Each command level (AUTO) counts with the mean travel over its last ``settled_fraction``, on the
    rising branch if the command came from below, else the falling one. A sweep needs at least
    ``min_levels`` levels on each branch and branches overlapping over ``min_span_pct``.
    hysteresis = max over the common range of |x_up(c) - x_down(c)| (linear interpolation).
    """
    st = rec.status
    levels, valid = _levels(st)
    points: dict[bool, tuple[list[float], list[float]]] = {True: ([], []), False: ([], [])}
    used = []
    for start, stop in levels:
        if start == 0 or not valid[start - 1]:
            continue
        command = float(st.command_pct[start])
        t_from_s, t_to_s = float(st.t_s[start]), _window_end_s(st, stop)
        t, travel = _travel_pct(rec, start, t_from_s, t_to_s)
        if not len(t):
            continue
        settled = travel[t >= t[-1] - settled_fraction * (t[-1] - t_from_s)]
        commands, travels = points[command > st.command_pct[start - 1]]
        commands.append(command)
        travels.append(float(settled.mean()))
        used.append((t_from_s, float(t[-1])))
    if min(len(points[True][0]), len(points[False][0])) < min_levels:
        return None
    (cu, xu), (cd, xd) = _branch(*points[True]), _branch(*points[False])
    low, high = max(cu[0], cd[0]), min(cu[-1], cd[-1])
    if high - low < min_span_pct:
        return None
    grid = np.unique(np.concatenate((cu, cd)))
    grid = grid[(grid >= low) & (grid <= high)]
    gap = np.abs(np.interp(grid, cu, xu) - np.interp(grid, cd, xd))
    deviation = np.abs(np.concatenate((xu - cu, xd - cd)))
    return StaticReport(cu, xu, cd, xd, float(gap.max()), float(grid[np.argmax(gap)]), float(deviation.max()),
                        used[0][0], used[-1][1])


# --- the whole report ----------------------------------------------------------------------------
@dataclass(frozen=True)
class BagReport:
    """Everything :func:`analyze` found in one cell's recording."""

    path: Path | None
    namespace: str
    start_s: float
    duration_s: float
    counts: dict[str, int]
    experiments: tuple[ExperimentReport, ...]
    steps: tuple[StepReport, ...]
    static: StaticReport | None

    def as_dict(self) -> dict[str, Any]:
        """Plain values for JSON; nan (a figure never reached) becomes None."""
        experiments = [{'t_start_s': e.t_start_s, 't_end_s': e.t_end_s, 'ok': e.ok,
                        'failure': e.failure.value if e.failure else None, 'message': e.message,
                        **(asdict(e.result) if e.result else dict.fromkeys(_RESULT_FIELDS))}
                       for e in self.experiments]
        steps = [{**asdict(s.metrics), 't_end_s': s.t_end_s, 'passes': s.metrics.passes(),
                  **{name: getattr(s, name) for name in SETTINGS}} for s in self.steps]
        static = None
        if self.static is not None:
            st = self.static
            static = {'hysteresis_pct': st.hysteresis_pct, 'hysteresis_at_pct': st.hysteresis_at_pct,
                      'max_deviation_pct': st.max_deviation_pct, 'levels_up': len(st.command_up_pct),
                      'levels_down': len(st.command_down_pct), 't_start_s': st.t_start_s, 't_end_s': st.t_end_s}
        return _plain({'bag': str(self.path) if self.path else None, 'namespace': self.namespace or '/',
                       'start_s': self.start_s, 'duration_s': self.duration_s, 'messages': self.counts,
                       'experiments': experiments, 'steps': steps, 'static': static})


_RESULT_FIELDS = [f.name for f in fields(IdentificationResult)]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def analyze_recording(rec: Recording, config: IdentificationConfig | None = None) -> BagReport:
    """Experiments, steps and static characteristic of ``rec``."""
    return BagReport(rec.path, rec.namespace, rec.start_s, rec.duration_s, rec.counts(),
                     tuple(find_experiments(rec, config)), tuple(find_steps(rec)), static_characteristic(rec))


def analyze(path: str | Path, namespace: str | None = None,
            config: IdentificationConfig | None = None) -> BagReport:
    """:func:`analyze_recording` of the bag at ``path``."""
    return analyze_recording(load_recording(path, namespace), config)
