"""Offline analysis of a recorded cell: what the autotune identified, how the loop answered.

A rosbag2 bag (MCAP or sqlite3, as ``positioner record`` writes it) is read into a
:class:`positioner_lab.recording.Recording`, one numpy series per topic of one cell. On it:

* :func:`find_experiments` - every span of ``actuator/state`` whose drive is forced (charge,
  discharge, hold) is one run of Algorithm 1. Its samples, from the one before the first forced
  drive, are replayed through the autotune's own :func:`identify_samples`, exactly as the live node
  fed them (header stamp, travel, chamber pressure, charge in force), so the offline figures are
  the live ones.
* :func:`find_steps` - command steps in AUTO, measured by
  :func:`positioner_lab.metrics.step_metrics` on the travel of ``actuator/state`` (every sample)
  put on the CV scale by the travel range and action the status carries, each from the first status
  showing the new command (the controller publishes one at each change) up to the next change.
* :func:`static_characteristic` - travel against command where the bag holds a sweep up and down.

Times are those of the recording (header stamps; the bag's receive time on ``std_msgs/Float64``
topics). The percentages are those of ``positioner/status``: the CV scale, 0..100 % of the
identified range x1..x2 (by the controller's own
:meth:`~positioner_controller.pid.PidSettings.travel_cv`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from positioner_autotune.identification import (
    FailureReason,
    IdentificationConfig,
    IdentificationError,
    IdentificationResult,
    identify_samples,
)
from positioner_autotune.rules import SETTINGS
from positioner_controller.pid import ACTIONS, Mode, PidSettings
from positioner_lab.errors import BagAnalysisError
from positioner_lab.metrics import StepMetrics, step_metrics
from positioner_lab.recording import Recording, StateSeries, StatusSeries, load_recording
from positioner_sim.model import DriveSource


# --- identification experiments -----------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentReport:
    """One run of Algorithm 1: its forced-drive span and what replaying it gave."""

    t_start_s: float  # first sample with a forced drive
    t_end_s: float  # last one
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


def _quick_replay(
    samples: np.ndarray, sources: np.ndarray, config: IdentificationConfig | None
) -> IdentificationResult | None:
    """The result of a quick experiment recorded in ``samples`` (the sample before its span, then
    the span, whose forced drives are ``sources``), or None if the span is no successful quick
    one."""
    sequence = [
        int(v) for v in sources[np.concatenate(([True], np.diff(sources.astype(np.int64)) != 0))]
    ]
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


def find_experiments(
    rec: Recording, config: IdentificationConfig | None = None
) -> list[ExperimentReport]:
    """Replay every forced-drive span of ``rec.states`` through :func:`identify_samples`.

    The live identifier started at the last sample before its first request took effect, so the
    replay starts at the sample before the span; a span at the very start of the bag has none. A
    span whose forced drives end discharge, charge, discharge may be a quick experiment (a full one
    ends on a charge unless it failed in steps 4-6): it is one if its quick replay succeeds and
    ends where the span does. Anything else replays as full (a quick one that failed before its
    second discharge too, which repeats it unless its step 2 ended early on an empty chamber).
    """
    s = rec.states
    reports = []
    for start, stop in _runs(s.drive_source != DriveSource.CONTROLLER):
        span = (float(s.t_s[start]), float(s.t_s[stop - 1]))
        if start == 0:
            reports.append(
                ExperimentReport(
                    *span,
                    None,
                    FailureReason.INCOMPLETE,
                    'the bag starts during this experiment: its beginning is missing',
                )
            )
            continue
        samples = _samples(s.select(slice(start - 1, stop)))
        quick = _quick_replay(samples, s.drive_source[start:stop], config)
        if quick is not None:
            reports.append(ExperimentReport(*span, quick))
            continue
        try:
            reports.append(ExperimentReport(*span, identify_samples(samples, config)))
        except IdentificationError as err:
            reports.append(ExperimentReport(*span, None, err.reason, err.message))
    return reports


def _samples(states: StateSeries) -> np.ndarray:
    """The identifier's samples of ``states``: time, travel, chamber pressure, charge in force (the
    columns the live autotune node feeds it)."""
    return np.column_stack(
        (
            states.t_s,
            states.travel_mm,
            states.chamber_pressure_kpa,
            states.drive_source == DriveSource.CHARGE,
        )
    )


class Response(NamedTuple):
    """A full-drive response on the x1..x2 scale, oriented so that it runs from 0 toward 1."""

    t_s: np.ndarray  # since the stem left its start by onset_fraction: dead time removed
    fraction: np.ndarray
    dead_time_s: float  # drive switch to that onset


def normalised_responses(
    rec: Recording, experiment: ExperimentReport, onset_fraction: float = 0.01
) -> tuple[Response, Response]:
    """The charge (step 3, x1 -> x2) and discharge (steps 4-6, x2 -> 5 %) responses of an
    experiment (Fig. 5)."""
    if experiment.result is None:
        raise BagAnalysisError(
            f'the experiment at {experiment.t_start_s:.3f} s failed '
            f'({experiment.failure.value}): it has no x1..x2 to normalise by'
        )
    s = rec.states
    first, last = np.searchsorted(s.t_s, (experiment.t_start_s, experiment.t_end_s))
    switches = np.flatnonzero(np.diff(s.drive_source[first : last + 1])) + first + 1
    bounds = [int(first), *switches.tolist(), int(last) + 1]
    segments = list(zip(bounds[:-1], bounds[1:]))
    kinds = [int(s.drive_source[start]) for start, _ in segments]
    try:
        charge = kinds.index(DriveSource.CHARGE)
        discharge = kinds.index(DriveSource.DISCHARGE, charge + 1)
    except ValueError:
        raise BagAnalysisError(
            f'the experiment at {experiment.t_start_s:.3f} s has no charge followed by '
            f'a discharge (drive sources {kinds})'
        ) from None
    result = experiment.result
    f = (s.travel_mm - result.x1_mm) / (result.x2_mm - result.x1_mm)
    return (
        _response(s.t_s, f, segments[charge], onset_fraction),
        _response(s.t_s, 1.0 - f, segments[discharge], onset_fraction),
    )


def _response(
    t_s: np.ndarray, y: np.ndarray, segment: tuple[int, int], onset_fraction: float
) -> Response:
    """``y`` over ``segment`` from the last sample before it, timed from where it left its
    start."""
    start, stop = segment
    t, y = t_s[start - 1 : stop], y[start - 1 : stop]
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
    """One command step in AUTO, measured up to the next command change, with the settings in
    force."""

    t_end_s: float  # last sample of the window
    metrics: StepMetrics
    kp: float
    ti_s: float
    td_s: float
    tr_s: float


def _travel_pct(
    rec: Recording, index: int, t_from_s: float, t_to_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and travel on the CV scale (%) of the states stamped in [t_from_s, t_to_s), by
    the travel range and action of status ``index``."""
    st, states = rec.status, rec.states
    lo, hi = np.searchsorted(states.t_s, (t_from_s, t_to_s), side='left')
    settings = PidSettings(
        **{name: float(getattr(st, name)[index]) for name in (*SETTINGS, 'x1_mm', 'x2_mm')},
        action=ACTIONS[int(st.action[index])],
    )
    return states.t_s[lo:hi], 100.0 * settings.travel_cv(states.travel_mm[lo:hi])


def _window_end_s(st: StatusSeries, stop: int) -> float:
    """Where a run of one command ends: at the status that changed it, or with the recording."""
    return float(st.t_s[stop]) if stop < len(st) else math.inf


def find_steps(
    rec: Recording, *, min_step_pct: float = 1.0, min_hold_s: float = 1.0
) -> list[StepReport]:
    """Every change of the command in AUTO by at least ``min_step_pct``, held at least
    ``min_hold_s``.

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
        reports.append(
            StepReport(
                float(t[-1]), metrics, *(float(getattr(st, name)[start]) for name in SETTINGS)
            )
        )
    return reports


@dataclass(frozen=True)
class StaticReport:
    """Travel against command (Fig. 18): the settled travel of each command level, by approach
    direction."""

    command_up_pct: np.ndarray  # levels reached from below, ascending (duplicates averaged)
    travel_up_pct: np.ndarray
    command_down_pct: np.ndarray  # levels reached from above, ascending
    travel_down_pct: np.ndarray
    hysteresis_pct: (
        float  # widest gap between the branches at one command, over their common range
    )
    hysteresis_at_pct: float  # the command where it is
    max_deviation_pct: (
        float  # largest |travel - command| of any level: distance from the ideal line
    )
    t_start_s: float
    t_end_s: float


def _branch(command: list[float], travel: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Levels sorted by command, travels of equal commands averaged."""
    unique, inverse = np.unique(np.array(command), return_inverse=True)
    return unique, np.bincount(inverse, weights=travel) / np.bincount(inverse)


def static_characteristic(
    rec: Recording,
    *,
    min_levels: int = 10,
    min_span_pct: float = 20.0,
    settled_fraction: float = 0.25,
) -> StaticReport | None:
    """The static characteristic where the bag sweeps the command up and down, else None.

    Each command level (AUTO) counts with the mean travel over its last ``settled_fraction``, on
    the rising branch if the command came from below, else the falling one. A sweep needs at least
    ``min_levels`` levels on each branch and branches overlapping over ``min_span_pct``. hysteresis
    = max over the common range of |x_up(c) - x_down(c)| (linear interpolation).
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
    return StaticReport(
        cu,
        xu,
        cd,
        xd,
        float(gap.max()),
        float(grid[np.argmax(gap)]),
        float(deviation.max()),
        used[0][0],
        used[-1][1],
    )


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
    skipped: dict[str, int] = field(default_factory=dict)  # malformed messages, per topic

    def as_dict(self) -> dict[str, Any]:
        """Plain values for JSON; nan (a figure never reached) becomes None."""
        experiments = [
            {
                't_start_s': e.t_start_s,
                't_end_s': e.t_end_s,
                'ok': e.ok,
                'failure': e.failure.value if e.failure else None,
                'message': e.message,
                **(asdict(e.result) if e.result else dict.fromkeys(_RESULT_FIELDS)),
            }
            for e in self.experiments
        ]
        steps = [
            {
                **asdict(s.metrics),
                't_end_s': s.t_end_s,
                'passes': s.metrics.passes(),
                **{name: getattr(s, name) for name in SETTINGS},
            }
            for s in self.steps
        ]
        static = None
        if self.static is not None:
            st = self.static
            static = {
                'hysteresis_pct': st.hysteresis_pct,
                'hysteresis_at_pct': st.hysteresis_at_pct,
                'max_deviation_pct': st.max_deviation_pct,
                'levels_up': len(st.command_up_pct),
                'levels_down': len(st.command_down_pct),
                't_start_s': st.t_start_s,
                't_end_s': st.t_end_s,
            }
        return _plain(
            {
                'bag': str(self.path) if self.path else None,
                'namespace': self.namespace or '/',
                'start_s': self.start_s,
                'duration_s': self.duration_s,
                'messages': self.counts,
                'skipped_messages': self.skipped,
                'experiments': experiments,
                'steps': steps,
                'static': static,
            }
        )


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
    return BagReport(
        rec.path,
        rec.namespace,
        rec.start_s,
        rec.duration_s,
        rec.counts(),
        tuple(find_experiments(rec, config)),
        tuple(find_steps(rec)),
        static_characteristic(rec),
        dict(rec.skipped),
    )


def analyze(
    path: str | Path, namespace: str | None = None, config: IdentificationConfig | None = None
) -> BagReport:
    """:func:`analyze_recording` of the bag at ``path``."""
    return analyze_recording(load_recording(path, namespace), config)
