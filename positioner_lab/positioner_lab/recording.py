"""A cell's recording: one numpy series per topic of one cell, read from or written to a rosbag2
bag.

:class:`Recording` is the data model that the offline analysis
  (:mod:`positioner_lab.bag_analysis`),
the plots and the virtual-time session (:mod:`positioner_lab.session`) share: ``actuator/state``,
``positioner/status``, ``positioner/command`` and ``actuator/drive`` of one namespace, each a
frozen dataclass of equal-length columns. :func:`load_recording` reads one from a bag (MCAP or
sqlite3, as ``positioner record`` writes it), :func:`write_recording` writes one back.

Times are header stamps on the stamped topics (the clock the nodes ran on, converted as the live
nodes convert them) and the bag's receive time on ``std_msgs/Float64`` topics, which carry no
stamp.

Reading streams the bag: each message is decoded on its own and its numbers appended to compact
columns (8 bytes a float, 1 a flag), so that memory grows by the samples kept, about 65 bytes per
400 Hz state with its drive, never by a Python object per message. A message that does not decode,
or holds what no live node would publish (a drive source or mode not defined, settings the
controller refuses: an action other than direct/reverse, x1 = x2), is skipped and counted
(:attr:`Recording.skipped`), as a live node refuses it; damage to the bag itself stops the reading
with one line.
"""

from __future__ import annotations

import contextlib
import functools
from array import array
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple, Self

import numpy as np
from rosbags.highlevel import AnyReader

from positioner_bags import BagError, BagWriter, jazzy_typestore, open_reader
from positioner_controller.errors import ControllerSettingsError
from positioner_controller.pid import ACTIONS, Mode, PidSettings
from positioner_lab.errors import BagAnalysisError
from positioner_runtime.names import COMMAND_TOPIC, DRIVE_TOPIC, STATE_TOPIC, STATUS_TOPIC
from positioner_runtime.timestamps import stamp_s
from positioner_sim.model import DriveSource

ACTUATOR_STATE = 'positioner_msgs/msg/ActuatorState'
POSITIONER_STATUS = 'positioner_msgs/msg/PositionerStatus'
FLOAT64 = 'std_msgs/msg/Float64'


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
    """``positioner/status``: the controller's view at its status rate and at each change of
    command or mode; ``t_s`` is the header stamp (that of the sample the cycle ran on)."""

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
    """A ``std_msgs/Float64`` topic; ``t_s`` is the bag's receive time (the message has no
    stamp)."""

    t_s: np.ndarray
    value: np.ndarray


class _Topic(NamedTuple):
    msgtype: str
    series: type
    field: str  # of Recording


_DTYPES = {'drive_source': np.uint8, 'mode': np.uint8, 'action': np.uint8, 'stale_input': bool}
# Topics relative to the cell's namespace.
_TOPICS = {
    STATE_TOPIC: _Topic(ACTUATOR_STATE, StateSeries, 'states'),
    STATUS_TOPIC: _Topic(POSITIONER_STATUS, StatusSeries, 'status'),
    COMMAND_TOPIC: _Topic(FLOAT64, ValueSeries, 'commands'),
    DRIVE_TOPIC: _Topic(FLOAT64, ValueSeries, 'drives'),
}


def series_of(cls: type, rows: Sequence[tuple]) -> Any:
    """A series of ``cls`` from rows in its field order (empty arrays for no rows)."""
    names = [field.name for field in fields(cls)]
    columns = zip(*rows) if rows else [()] * len(names)
    return cls(
        **{
            name: np.array(column, dtype=_DTYPES.get(name, float))
            for name, column in zip(names, columns)
        }
    )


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
    # Messages of the bag not taken, per topic (relative to the namespace): they did not decode or
    # held values no live node publishes.
    skipped: dict[str, int] = field(default_factory=dict)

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
    """Jazzy's types plus the installed positioner_msgs, for bags that carry no definitions and for
    writing."""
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
    except Exception as err:  # noqa: BLE001 - rosbags raises anything on a damaged index
        raise BagAnalysisError(
            f'{path} is not a readable rosbag2 bag (truncated or corrupt?): {err}'
        ) from err
    try:
        yield reader
    finally:
        reader.close()


def _cell_namespace(path: Path, reader: AnyReader, namespace: str | None) -> str:
    """The namespace of the one cell in the bag, or the one asked for."""
    suffix = f'/{STATE_TOPIC}'
    cells = sorted(
        topic[: -len(suffix)]
        for topic, info in reader.topics.items()
        if topic.endswith(suffix) and info.msgtype == ACTUATOR_STATE
    )
    if not cells:
        held = (
            ', '.join(f'{topic} ({info.msgtype})' for topic, info in sorted(reader.topics.items()))
            or 'no topics'
        )
        raise BagAnalysisError(
            f'{path} is not a positioner cell recording: no {ACTUATOR_STATE} topic '
            f'NS/{STATE_TOPIC}; it holds {held}'
        )
    if namespace is not None:
        wanted = _normalise_namespace(namespace)
        if wanted not in cells:
            raise BagAnalysisError(
                f'{path} has no cell in namespace {wanted or "/"!r}; '
                f'its cells: {", ".join(c or "/" for c in cells)}'
            )
        return wanted
    if len(cells) > 1:
        raise BagAnalysisError(
            f'{path} holds {len(cells)} cells ({", ".join(c or "/" for c in cells)}); '
            'name the namespace of one'
        )
    return cells[0]


def load_recording(path: str | Path, namespace: str | None = None) -> Recording:
    """Read one cell's topics from the bag at ``path``; ``namespace`` may be omitted when it holds
    one cell.

    Stamped samples not later than the ones before them are dropped, as the live nodes ignore them;
    malformed messages are skipped and counted in ``skipped``.
    """
    path = Path(path)
    with _open(path) as reader:
        if reader.message_count == 0:
            raise BagAnalysisError(f'{path} holds no messages')
        namespace = _cell_namespace(path, reader, namespace)
        named = {f'{namespace}/{topic}': topic for topic in _TOPICS}
        connections = [
            c
            for c in reader.connections
            if c.topic in named and _TOPICS[named[c.topic]].msgtype == c.msgtype
        ]
        columns = {topic: _Columns(spec.series) for topic, spec in _TOPICS.items()}
        skipped: dict[str, int] = {}
        for connection, timestamp_ns, raw in _raw_messages(path, reader, connections):
            topic = named[connection.topic]
            try:
                row = _ROWS[_TOPICS[topic].series](
                    reader.deserialize(raw, connection.msgtype), timestamp_ns
                )
            except Exception:  # noqa: BLE001 - a damaged or hostile message raises anything
                row = None
            if row is None:
                skipped[topic] = skipped.get(topic, 0) + 1
            else:
                columns[topic].append(row)
    if not len(columns[STATE_TOPIC]):
        raise BagAnalysisError(f'{path}: {namespace}/{STATE_TOPIC} holds no messages')
    series = {spec.field: columns[topic].series() for topic, spec in _TOPICS.items()}
    series['states'], series['status'] = (
        _in_time_order(series['states']),
        _in_time_order(series['status']),
    )
    return Recording(
        path=path, namespace=namespace, skipped=dict(sorted(skipped.items())), **series
    )


class _Columns:
    """The samples of one series as they are read: a compact array a column."""

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.names = [f.name for f in fields(cls)]
        self.columns = [array('B' if name in _DTYPES else 'd') for name in self.names]

    def __len__(self) -> int:
        return len(self.columns[0])

    def append(self, row: tuple) -> None:
        for column, value in zip(self.columns, row):
            column.append(value)

    def series(self) -> Any:
        return self.cls(
            **{
                name: np.frombuffer(column, dtype=_DTYPES.get(name, float))
                for name, column in zip(self.names, self.columns)
            }
        )


def _value_row(message: Any, timestamp_ns: int) -> tuple:
    return (timestamp_ns * 1e-9, float(message.data))


_DRIVE_SOURCES = frozenset(DriveSource)


def _state_row(message: Any, _: int) -> tuple | None:
    """The time as the live nodes compute it, and the sensors; None for a drive source the
    simulator has not."""
    if message.drive_source not in _DRIVE_SOURCES:
        return None
    return (
        stamp_s(message.header.stamp),
        float(message.travel_mm),
        float(message.chamber_pressure_kpa),
        float(message.supply_pressure_kpa),
        float(message.drive),
        message.drive_source,
    )


_MODES = frozenset(Mode)
_STATUS_FIELDS = [f.name for f in fields(StatusSeries)][1:]


def _status_row(message: Any, _: int) -> tuple | None:
    """None for a mode the controller has not, or settings it would refuse."""
    if message.mode not in _MODES or not _valid_settings(
        message.kp,
        message.ti_s,
        message.td_s,
        message.tr_s,
        message.x1_mm,
        message.x2_mm,
        message.action,
    ):
        return None
    return (stamp_s(message.header.stamp), *(getattr(message, name) for name in _STATUS_FIELDS))


@functools.lru_cache(maxsize=64)
def _valid_settings(*values: Any) -> bool:
    """The controller's own check of the settings a status carries (cached: they rarely
    change)."""
    *numbers, action = values
    if action not in range(len(ACTIONS)):
        return False
    try:
        PidSettings(*(float(number) for number in numbers), action=ACTIONS[action]).validate()
    except ControllerSettingsError:
        return False
    return True


_ROWS: dict[type, Callable[[Any, int], tuple | None]] = {
    ValueSeries: _value_row,
    StateSeries: _state_row,
    StatusSeries: _status_row,
}


def _raw_messages(
    path: Path, reader: AnyReader, connections: list
) -> Iterator[tuple[Any, int, bytes]]:
    """The bag's messages, one at a time; whatever rosbags raises on a damaged bag becomes one
    BagAnalysisError."""
    iterator = reader.messages(connections=connections)
    while True:
        try:
            message = next(iterator)
        except StopIteration:
            return
        except Exception as err:  # noqa: BLE001 - damaged data raises anything from struct to sqlite errors
            raise BagAnalysisError(
                f'{path} is truncated or corrupt: reading it failed with '
                f'{type(err).__name__}: {err}'
            ) from err
        yield message


def write_recording(rec: Recording, path: str | Path, *, storage: str = 'mcap') -> Path:
    """Write ``rec`` as a rosbag2 bag (Jazzy format, definitions embedded), the inverse of
    :func:`load_recording`."""
    path = Path(path)
    store = _typestore()
    header, stamp = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    records: list[tuple[int, str, bytes]] = []
    for topic, (msgtype, cls, attribute) in _TOPICS.items():
        series, message = getattr(rec, attribute), store.types[msgtype]
        names = [f.name for f in fields(cls)]
        # Fields a series does not carry are written as 0 (PositionerStatus.alarms:
        # diagnostics_replay recomputes them).
        absent = dict.fromkeys({f.name for f in fields(message)} - {'header', *names}, 0)
        for values in zip(*(getattr(series, name).tolist() for name in names)):
            time_ns = round(values[0] * 1e9)
            if cls is ValueSeries:
                msg = message(data=values[1])
            else:
                sec, nanosec = divmod(time_ns, 10**9)
                msg = message(
                    header=header(stamp=stamp(sec=sec, nanosec=nanosec), frame_id=''),
                    **dict(zip(names[1:], values[1:])),
                    **absent,
                )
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
