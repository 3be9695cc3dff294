"""The HMI's step test of a live valve in AUTO: which set points it sends, when a step has settled
and each step's figures from the travel the statuses recorded. Plain Python, no ROS.

The programme is the acceptance's (:data:`positioner_lab.expert.ACCEPTANCE_LEVELS`: approach 10 %,
then 10 % steps at both ends of the range both ways, and 70 % up and down), each step held until
the travel has stayed within +-WIDE_BAND_PCT (0.5 %) of its target for SETTLED_S, or for the
acceptance's own hold of that step (:func:`positioner_lab.expert.acceptance_programme`: the ramp,
1 T_down for a 10 % step or 2 for a 70 % one, then 1 s), whichever is first. The figures are the
acceptance's on the recorded travel: :func:`positioner_lab.metrics.step_metrics` (overshoot,
steady-state error over the last 0.5 s, settling into +-0.1 %), the settling into +-0.5 %, and
criteria (c), (d) by :func:`positioner_lab.expert.meets` with the nominal settings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from positioner_lab.closed_loop import WIDE_BAND_PCT
from positioner_lab.errors import MetricsError
from positioner_lab.expert import Scenario, acceptance_programme, meets
from positioner_lab.metrics import step_metrics

#: A step has settled when the travel stayed this long within +-WIDE_BAND_PCT of its target: at
#: least the steady-state window (0.5 s) of step_metrics.
SETTLED_S = 1.0
#: T_down when no autotune of the valve is known: the slowest preset's (R1000 Polna, 24 s); a
#: step ends as soon as it has settled.
DEFAULT_T_DOWN_S = 24.0
#: No step is held longer than this, whatever T_down says.
MAX_STEP_S = 30.0
#: A recorded sample: (t s, command %, set point after the ramp %, travel %).
Sample = tuple[float, float, float, float]
NOMINAL = Scenario(1.0)


@dataclass(frozen=True)
class Step:
    """One set point of the test: ``to_pct`` from ``from_pct`` (None: the approach, not
    measured), held at most ``timeout_s``."""

    from_pct: float | None
    to_pct: float
    timeout_s: float


def plan(t_down_s: float | None, tr_s: float) -> tuple[Step, ...]:
    """The steps for a valve of ``t_down_s`` (None or not finite: DEFAULT_T_DOWN_S) and ramp
    ``tr_s``; the approach from wherever the valve is gets the longest hold."""
    t_down = t_down_s if t_down_s is not None and math.isfinite(t_down_s) and t_down_s > 0 else 0
    tr = tr_s if math.isfinite(tr_s) and tr_s > 0 else 0.0
    programme = acceptance_programme(t_down or DEFAULT_T_DOWN_S, tr)
    levels = [100.0 * level for level in programme.levels]
    holds = [min(hold, MAX_STEP_S) for hold in programme.hold_s]
    holds[0] = max(holds)
    return tuple(
        Step(None if index == 0 else levels[index - 1], level, hold)
        for index, (level, hold) in enumerate(zip(levels, holds))
    )


def step_start(samples: Sequence[Sample], to_pct: float, after_s: float) -> float | None:
    """When the controller took the step: the stamp of the first status after ``after_s`` whose
    command is ``to_pct``; None before."""
    for t, command, _setpoint, _travel in samples:
        if t > after_s and abs(command - to_pct) < 1e-9:
            return t
    return None


def settled(samples: Sequence[Sample], to_pct: float, t0_s: float) -> bool:
    """Whether the travel has stayed within +-WIDE_BAND_PCT of ``to_pct`` over the last
    SETTLED_S of the samples after ``t0_s`` (and they cover that long)."""
    after = [(t, travel) for t, _c, _s, travel in samples if t >= t0_s]
    if not after or after[-1][0] - after[0][0] < SETTLED_S:
        return False
    since = after[-1][0] - SETTLED_S
    return all(abs(travel - to_pct) <= WIDE_BAND_PCT for t, travel in after if t >= since)


def figures(samples: Sequence[Sample], step: Step, t0_s: float, end_s: float) -> dict:
    """The step's figures on the travel recorded from ``t0_s`` to ``end_s``: overshoot %,
    steady-state error %, t63 s, settling s into +-0.5 % (``settle_s``) and +-0.1 %
    (``settle_tight_s``), aperiodic, and ``meets`` (criteria (c), (d) and settled); NaN and a
    ``problem`` when the samples do not give them."""
    t = np.array([p[0] for p in samples if t0_s <= p[0] <= end_s])
    travel = np.array([p[3] for p in samples if t0_s <= p[0] <= end_s])
    data = {'from_pct': step.from_pct, 'to_pct': step.to_pct, 'duration_s': end_s - t0_s}
    try:
        if step.from_pct is None:
            raise MetricsError('the approach is not measured')
        tight = step_metrics(t, travel, t0_s=t0_s, from_pct=step.from_pct, to_pct=step.to_pct)
        wide = step_metrics(
            t,
            travel,
            t0_s=t0_s,
            from_pct=step.from_pct,
            to_pct=step.to_pct,
            band_pct=WIDE_BAND_PCT,
        ).settle_s
    except MetricsError as err:
        nan = math.nan
        return data | {
            'overshoot_pct': nan,
            'ss_error_pct': nan,
            't63_s': nan,
            'settle_s': nan,
            'settle_tight_s': nan,
            'aperiodic': False,
            'meets': False,
            'problem': str(err),
        }
    return data | {
        'overshoot_pct': tight.overshoot_pct,
        'ss_error_pct': tight.ss_error_pct,
        't63_s': tight.t63_s,
        'settle_s': wide,
        'settle_tight_s': tight.settle_s,
        'aperiodic': tight.aperiodic,
        'meets': meets(NOMINAL, tight, wide),
        'problem': '',
    }


def summary(steps: Sequence[dict]) -> str:
    """One line of the measured steps' worst figures."""
    measured = [s for s in steps if not s['problem']]
    if not measured:
        return 'no step measured'
    settle = [s['settle_s'] for s in measured]
    slowest = (
        'a step did not settle'
        if any(math.isnan(value) for value in settle)
        else f'slowest settle {max(settle):.2f} s'
    )
    return (
        f'{sum(s["meets"] for s in measured)} of {len(measured)} steps meet (c), (d); '
        f'worst overshoot {max(s["overshoot_pct"] for s in measured):.2f} %, {slowest}, '
        f'largest |ss error| {max(abs(s["ss_error_pct"]) for s in measured):.3f} %'
    )


def plot_data(samples: Sequence[Sample]) -> dict:
    """The recorded response for the page's plot: times from the first sample."""
    start = samples[0][0] if samples else 0.0
    return {
        't_s': [p[0] - start for p in samples],
        'command_pct': [p[1] for p in samples],
        'setpoint_pct': [p[2] for p in samples],
        'travel_pct': [p[3] for p in samples],
    }
