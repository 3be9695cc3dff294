"""The simulated expert: the fastest PID and ramp settings of one actuator under the paper's
criteria.

The paper's expert tuned kp, Ti, Td and Tr of each actuator for the shortest response time under
its criteria (a)-(e) (listed in docs/algorithm.md, "Where the shipped rules come from"). Here the
same task runs in virtual time on the closed loop of :mod:`positioner_lab.closed_loop`:

* :func:`accept` is the acceptance test (the ``positioner step-test`` core): the programme of
  :func:`acceptance_programme` (10 % steps at both ends of the range in both directions, and 70 %
  steps up and down) under every :data:`SCENARIOS` entry: supply 80, 100, 120 % of nominal, each
  with the nominal settings and with each setting at 50 % and 150 %. Every step must settle into
  +-0.5 % (stable, no oscillation beyond the overshoot limit persists: (a), (b)); with the nominal
  settings it must also be aperiodic with overshoot below 0.5 % (c) and end within +-0.1 % (d).
  The response time (:func:`response_time_s`) is the geometric mean of the settling times into
  +-0.5 % of the nominal steps: settling into +-0.1 % (``settle_s``, printed too) is no pass
    criterion
  and no measure of speed here, because stick-slip hops of the stem (up to 0.08 % of the range on
  the presets) and the sensor noise at its edge decide whether the travel stays in it, so that
  settling time scatters from one noise replica to the next far more than the one into +-0.5 %; (d)
  holds the final error to +-0.1 % instead.
* :func:`expert_search` is the expert: a grid of candidates at nominal supply in one batch, ranked
  by
  the steps they miss and then by response time; then the first in that order go through
  :func:`accept` with the :data:`RESERVE_SCENARIOS` (any one setting 20 % off must still meet (c)
    and
  (d), at nominal and at +20 % supply) a batch at a time, until one passes keeping :data:`RESERVE`
  of the (c), (d) limits unused. Of those, among the ones within :data:`TIE_TOLERANCE` of the
  fastest, the expert takes the one in the middle of the tied settings (:func:`_choice`). The ramp
  is his other lever: without one the 10 % steps are quickest, but a ramp the stem can follow keeps
  the drive out of saturation on large moves. So for each kp, Ti, Td he sets the slowest ramp of
  the grid that slows the 70 % steps by at most :data:`RAMP_TOLERANCE` (the gentlest that costs
  them almost nothing).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from positioner_autotune.identification import IdentificationResult
from positioner_autotune.rules import SETTINGS
from positioner_controller.pid import FIELD_RANGES, PidSettings
from positioner_lab.closed_loop import Loop, Programme, run_closed_loop, search_substep_s
from positioner_lab.errors import ExpertError
from positioner_lab.metrics import OVERSHOOT_LIMIT_PCT, SS_ERROR_LIMIT_PCT, StepMetrics
from positioner_lab.virtual import CONTROL_PERIOD_S, identify_actuator
from positioner_sim.model import ActuatorParams, Faults, with_overrides

SUPPLY_FACTORS = (0.8, 1.0, 1.2)  # criterion (e)
ROBUSTNESS_FACTORS = (0.5, 1.5)  # criterion (b)
RESERVE_FACTORS = (0.8, 1.2)  # the expert's reserve (RESERVE_SCENARIOS)
REACH_MARGIN = 0.05  # a target counts this far inside the reachable range: the last bit is
# approached only asymptotically, as the chamber nears supply pressure
RESERVE = 0.2  # of the (c), (d) limits the expert keeps unused: his settings must
# pass on another day (other noise) and as the rules approximate them
TIE_TOLERANCE = 1.03  # response times this close are a tie (see _choice)
RAMP_TOLERANCE = 1.1  # the ramp may slow the 70 % steps by 10 %
ACCEPTANCE_LEVELS = (0.1, 0.2, 0.9, 0.8, 0.9, 0.2, 0.1)
"""Approach 10 %, then 10 % up at the low end, 70 % up, 10 % down and up at the high end, 70 %
down, 10 % down at the low end: both ends of the range, where charging or venting is slowest, both
ways."""


@dataclass(frozen=True)
class Scenario:
    """One closed loop of the acceptance: a supply, and the nominal settings or one of them
    scaled."""

    supply_factor: float
    setting: str | None = None  # None: the nominal settings, criteria (a), (c), (d)
    factor: float = 1.0  # the scaled setting's multiplier, criterion (b)
    reserve: bool = False  # the expert's own check: (c), (d) still met with the setting scaled

    @property
    def name(self) -> str:
        changed = (
            'nominal settings' if self.setting is None else f'{self.setting} x{self.factor:g}'
        )
        return f'supply {100.0 * self.supply_factor:.0f} %, {changed}' + (
            ' (reserve)' if self.reserve else ''
        )

    @property
    def strict(self) -> bool:
        """Criteria (c) and (d) apply (nominal settings, or a reserve check); else only (b),
        stability."""
        return self.setting is None or self.reserve


SCENARIOS: tuple[Scenario, ...] = tuple(
    scenario
    for supply in SUPPLY_FACTORS
    for scenario in (
        Scenario(supply),
        *(Scenario(supply, name, factor) for name in SETTINGS for factor in ROBUSTNESS_FACTORS),
    )
)


RESERVE_SUPPLY_FACTORS = (1.0, 1.2)
RESERVE_SCENARIOS: tuple[Scenario, ...] = tuple(
    Scenario(supply, name, factor, reserve=True)
    for supply in RESERVE_SUPPLY_FACTORS
    for name in SETTINGS
    for factor in RESERVE_FACTORS
)
"""The expert's reserve against the rules' error: (c) and (d) must also hold with any one setting
20 % off, which is about how closely rules R1-R8 reproduce his settings; at nominal supply and at
+20 %, where charging is fastest and the overshoot largest (with the reserve at nominal supply
  only, the
rules fitted without AT63SR5 gave it a kp whose up-steps at +20 % overshot by 0.57 %)."""


def acceptance_programme(t_down_s: float, tr_max_s: float) -> Programme:
    """:data:`ACCEPTANCE_LEVELS` with holds scaled to the actuator: the ramp of the slowest ramp
    setting, then time to settle (1 T_down for 10 % steps, 2 T_down for 70 % ones; the settled
    responses of the simulated presets take at most about 0.3 and 1.3 T_down), then 1 s, of which
    the last 0.5 s are the steady-state window."""
    holds = [1.0 + 2.0 * t_down_s]
    for start, end in zip(ACCEPTANCE_LEVELS, ACCEPTANCE_LEVELS[1:]):
        size = abs(end - start)
        holds.append(1.0 + size * tr_max_s + (1.0 if size < 0.5 else 2.0) * t_down_s)
    return Programme(ACCEPTANCE_LEVELS, tuple(holds)).validate()


def scaled(settings: PidSettings, scenario: Scenario) -> PidSettings:
    """The settings of ``scenario``: one tuned setting multiplied, clamped to the controller's
    range."""
    if scenario.setting is None:
        return settings
    low, high = FIELD_RANGES[scenario.setting]
    value = getattr(settings, scenario.setting) * scenario.factor
    return settings.replace(**{scenario.setting: min(max(value, low), high)})


def supplied(params: ActuatorParams, supply_factor: float) -> tuple[ActuatorParams, Faults]:
    """The actuator with its supply pressure scaled (criterion (e)): a higher one is another
    assembly's rating, a lower one the supply fault (which may leave the top of the range
    unreachable)."""
    if supply_factor > 1.0:
        return with_overrides(params, supply_kpa=params.supply_kpa * supply_factor), Faults()
    return params, Faults(supply_factor=supply_factor)


@functools.lru_cache(maxsize=64)
def charged_travel_mm(params: ActuatorParams, supply_factor: float) -> float:
    """Where full charge takes the stem at this supply: x2 of Algorithm 1 on the noise-free
    actuator."""
    plant, faults = supplied(params, supply_factor)
    return identify_actuator(plant, noise=False, faults=faults).x2_mm


def reachable_fraction(
    params: ActuatorParams, settings: PidSettings, supply_factor: float
) -> float:
    """The part of the controller's range x1..x2 the supply can reach: 1 at nominal supply and
    above."""
    if supply_factor >= 1.0:
        return 1.0
    return (charged_travel_mm(params, supply_factor) - settings.x1_mm) / settings.span_mm


@dataclass(frozen=True)
class ScenarioResult:
    """One scenario's steps, its worst figures over the steps that count, and whether it meets its
    criteria.

    A step counts unless its target lies beyond what a lowered supply can reach (within
    REACH_MARGIN): no setting can meet a criterion there.
    """

    scenario: Scenario
    steps: tuple[StepMetrics, ...]
    hold_s: tuple[float, ...]  # of each step
    settle_wide_s: tuple[
        float, ...
    ]  # settling into +-0.5 % (closed_loop.WIDE_BAND_PCT), each step
    counts: tuple[bool, ...]  # each step
    failures: int  # counted steps that miss a criterion

    @property
    def passed(self) -> bool:
        return self.failures == 0

    def _counted(self) -> list[StepMetrics]:
        return [step for step, counts in zip(self.steps, self.counts) if counts]

    @property
    def overshoot_pct(self) -> float:
        return max(step.overshoot_pct for step in self._counted())

    @property
    def ss_error_pct(self) -> float:
        """The steady-state error of largest magnitude, with its sign."""
        return max((step.ss_error_pct for step in self._counted()), key=abs)

    @property
    def settle_s(self) -> float:
        """The slowest step's settling time into +-0.1 % (nan if one never settles)."""
        times = [step.settle_s for step in self._counted()]
        return math.nan if any(math.isnan(t) for t in times) else max(times)

    @property
    def aperiodic(self) -> bool:
        return all(step.aperiodic for step in self._counted())


def meets(scenario: Scenario, step: StepMetrics, settle_wide_s: float) -> bool:
    """Stable (settles into +-0.5 %, closed_loop.WIDE_BAND_PCT) and, with the nominal settings, (c)
    aperiodic with
    overshoot below 0.5 % and (d) |steady-state error| within 0.1 %."""
    if not math.isfinite(settle_wide_s):
        return False
    return not scenario.strict or (step.aperiodic and abs(step.ss_error_pct) <= SS_ERROR_LIMIT_PCT)


@dataclass(frozen=True)
class Margins:
    """How far the settings are from failing each criterion; all positive when they pass.

    (a) and (b): the smallest part of a hold left after settling into +-0.5 % (nominal settings at
    nominal supply for (a); a setting at 50 or 150 %, any supply, for (b)). (c) and (d): the limit
    minus the worst overshoot / |steady-state error| with the nominal settings at nominal supply,
    in % of the range. (e): the figures of (a), (c), (d) at supply 80 % and 120 %, the worst of
    both.
    """

    a_hold_fraction: float
    b_hold_fraction: float
    c_overshoot_pct: float
    d_ss_error_pct: float
    e_hold_fraction: float
    e_overshoot_pct: float
    e_ss_error_pct: float


@dataclass(frozen=True)
class Acceptance:
    """:func:`accept` of one set of settings."""

    settings: PidSettings
    scenarios: tuple[ScenarioResult, ...]
    response_time_s: float  # :func:`response_time_s` of the nominal steps' settling into +-0.5 %
    margins: Margins

    @property
    def failures(self) -> int:
        """Steps, over the scenarios of criteria (a)-(e), that miss their criteria."""
        return sum(result.failures for result in self.scenarios if not result.scenario.reserve)

    @property
    def passed(self) -> bool:
        """Criteria (a)-(e) met (the reserve checks, if run, do not count)."""
        return self.failures == 0

    @property
    def reserve_failures(self) -> int:
        """Steps of the reserve checks that miss their criteria."""
        return sum(result.failures for result in self.scenarios if result.scenario.reserve)


def _hold_fraction(result: ScenarioResult) -> float:
    return min(
        (1.0 - settle / hold) if math.isfinite(settle) else -1.0
        for settle, hold, counts in zip(result.settle_wide_s, result.hold_s, result.counts)
        if counts
    )


def _margins(results: Sequence[ScenarioResult]) -> Margins:
    nominal = [
        r for r in results if r.scenario.setting is None and r.scenario.supply_factor == 1.0
    ]
    supply = [r for r in results if r.scenario.setting is None and r.scenario.supply_factor != 1.0]
    robust = [r for r in results if not r.scenario.strict]

    def worst(group: Sequence[ScenarioResult]) -> tuple[float, float, float]:
        if not group:
            return math.nan, math.nan, math.nan
        return (
            min(_hold_fraction(r) for r in group),
            min(OVERSHOOT_LIMIT_PCT - r.overshoot_pct for r in group),
            min(SS_ERROR_LIMIT_PCT - abs(r.ss_error_pct) for r in group),
        )

    a, c, d = worst(nominal)
    e_hold, e_overshoot, e_ss = worst(supply)
    b = min((_hold_fraction(r) for r in robust), default=math.nan)
    return Margins(a, b, c, d, e_hold, e_overshoot, e_ss)


def response_time_s(settle_s: Sequence[float], hold_s: Sequence[float]) -> float:
    """Geometric mean of settling times, a step that never stays in its band counted as its whole
    hold: every step weighs by its relative speed, so the plant-limited large steps do not drown
    the small ones; nan without steps."""
    times = [
        hold if math.isnan(settle) else max(settle, 1e-3) for settle, hold in zip(settle_s, hold_s)
    ]
    return float(np.exp(np.mean(np.log(times)))) if times else math.nan


def accept(
    params: ActuatorParams,
    candidates: Sequence[PidSettings],
    *,
    t_down_s: float,
    scenarios: Sequence[Scenario] = SCENARIOS,
    replicas: int = 2,
    seed: int = 0,
    noise: bool = True,
    substep_s: float | None = None,
) -> list[Acceptance]:
    """The acceptance test of every candidate on ``params``, all in one batch.

    ``t_down_s`` scales the holds. The nominal scenario runs ``replicas`` times (independent sensor
    noise), and every replica must pass; the response time is taken over all of them.
    """
    if not candidates:
        raise ExpertError('accept needs at least one candidate')
    if replicas < 1:
        raise ExpertError(f'replicas={replicas!r} must be >= 1')
    runs = list(scenarios) + [Scenario(1.0)] * (replicas - 1)
    tr_max_s = max(scaled(s, scenario).tr_s for s in candidates for scenario in runs)
    programme = acceptance_programme(t_down_s, tr_max_s)
    plants = {
        scenario.supply_factor: supplied(params, scenario.supply_factor) for scenario in runs
    }
    loops = [
        Loop(
            plants[scenario.supply_factor][0],
            scaled(settings, scenario),
            plants[scenario.supply_factor][1],
        )
        for settings in candidates
        for scenario in runs
    ]
    result = run_closed_loop(
        loops,
        programme,
        seed=seed,
        noise=noise,
        substep_s=substep_s or search_substep_s(params),
        record_every=record_every(t_down_s),
    )
    holds = programme.hold_s[1:]
    accepted = []
    for index, settings in enumerate(candidates):
        scenario_results, nominal_settle, nominal_holds = [], [], []
        for offset, scenario in enumerate(runs):
            row = index * len(runs) + offset
            steps = tuple(step.row(row) for step in result.steps)
            stable = tuple(float(v) for v in result.settle_wide_s[row])
            reach = reachable_fraction(params, settings, scenario.supply_factor) - REACH_MARGIN
            counts = tuple(end <= reach for _, end in programme.steps)
            failures = sum(
                not meets(scenario, step, settle)
                for step, settle, c in zip(steps, stable, counts)
                if c
            )
            if scenario.setting is None and scenario.supply_factor == 1.0:
                nominal_settle += stable
                nominal_holds += holds
            scenario_results.append(
                ScenarioResult(scenario, steps, holds, stable, counts, failures)
            )
        accepted.append(
            Acceptance(
                settings,
                tuple(scenario_results),
                response_time_s(nominal_settle, nominal_holds),
                _margins(scenario_results),
            )
        )
    return accepted


def record_every(t_down_s: float) -> int:
    """Control periods per recorded sample: 2.5 ms for the fastest actuators, at most 20 ms (the
    smoothing window of the step figures), about T_down / 1000."""
    return int(min(8, max(1, round(t_down_s / 1000.0 / CONTROL_PERIOD_S))))


@dataclass(frozen=True)
class SearchGrid:
    """The candidates of the first pass. Ti scales with T_up and Tr with T_down, as the dynamics
    they shape do. kp and Td are absolute: the I/P dead band and the sensor noise bound kp whatever
    the size (P alone leaves an error of dead band / kp), and Td answers the I/P lag and the sample
    time."""

    kp: tuple[float, ...] = (8.0, 12.0, 18.0, 27.0, 40.0, 60.0)
    ti_per_t_up: tuple[float, ...] = (16.0, 128.0, 1024.0)
    td_s: tuple[float, ...] = (0.0025, 0.005, 0.01, 0.02)
    tr_per_t_down: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    verify: int = 8  # candidates per acceptance batch
    rounds: int = 3  # acceptance batches before giving up

    def candidates(self, identified: IdentificationResult) -> list[PidSettings]:
        """Every grid point as controller settings, each clamped so that 150 % of it is still
        valid."""

        def clamp(name: str, value: float) -> float:
            low, high = FIELD_RANGES[name]
            return min(max(value, low), high / max(ROBUSTNESS_FACTORS))

        return [
            PidSettings(
                kp=clamp('kp', kp),
                ti_s=clamp('ti_s', ti * identified.t_up_s),
                td_s=clamp('td_s', td),
                tr_s=clamp('tr_s', tr * identified.t_down_s),
                x1_mm=identified.x1_mm,
                x2_mm=identified.x2_mm,
            )
            for kp in self.kp
            for ti in self.ti_per_t_up
            for td in self.td_s
            for tr in self.tr_per_t_down
        ]


@dataclass(frozen=True)
class ExpertResult:
    """The expert's settings for one actuator and what they achieve.

    When no candidate meets every criterion (the physics may not allow it), the settings are the
    candidate that misses the fewest steps, then the fastest, and :attr:`passed` is False.
    """

    actuator: str
    identified: (
        IdentificationResult  # noise-free Algorithm 1: the T_up, T_down the rules are fitted on
    )
    acceptance: Acceptance  # of the chosen settings
    searched: int  # candidates of the grid
    verified: int  # candidates that went through the acceptance
    loops: int  # closed loops simulated in all

    @property
    def settings(self) -> PidSettings:
        return self.acceptance.settings

    @property
    def response_time_s(self) -> float:
        return self.acceptance.response_time_s

    @property
    def passed(self) -> bool:
        return self.acceptance.passed


def _large_steps_time_s(result: Acceptance) -> float:
    """Geometric mean of the nominal 70 % steps' settling into +-0.5 %: how fast the big moves
    are."""
    nominal = result.scenarios[0]
    large = [index for index, (start, end) in enumerate(_STEPS) if abs(end - start) >= 0.5]
    return response_time_s(
        [nominal.settle_wide_s[i] for i in large], [nominal.hold_s[i] for i in large]
    )


_STEPS = tuple(zip(ACCEPTANCE_LEVELS, ACCEPTANCE_LEVELS[1:]))


def _rank(result: Acceptance) -> tuple[int, int, float]:
    """The expert's order: fewest steps missing a criterion, then a reserve check, then the
    fastest."""
    return result.failures, result.reserve_failures, result.response_time_s


def has_reserve(result: Acceptance) -> bool:
    """Passes, with the reserve checks, keeping RESERVE of the overshoot and steady-state error
    limits of (c), (d) and (e) unused."""
    m = result.margins
    unused = min(
        m.c_overshoot_pct / OVERSHOOT_LIMIT_PCT,
        m.e_overshoot_pct / OVERSHOOT_LIMIT_PCT,
        m.d_ss_error_pct / SS_ERROR_LIMIT_PCT,
        m.e_ss_error_pct / SS_ERROR_LIMIT_PCT,
    )
    return result.passed and result.reserve_failures == 0 and unused >= RESERVE


def _choice(results: Sequence[Acceptance]) -> Acceptance:
    """Of those with reserve and as fast as the fastest within TIE_TOLERANCE, the one nearest the
    centre of their spread (each setting in log scale, relative to its spread): a setting that
    hardly matters is set in the middle of where it does not, as far as can be from where it starts
    to. Without reserve anywhere, the first in the expert's order."""
    reserved = [r for r in results if has_reserve(r)]
    if not reserved:
        return min(results, key=_rank)
    fastest = min(r.response_time_s for r in reserved)
    tied = [r for r in reserved if r.response_time_s <= TIE_TOLERANCE * fastest]
    logs = np.log([[getattr(r.settings, name) for name in SETTINGS] for r in tied])
    low, high = logs.min(axis=0), logs.max(axis=0)
    distance = np.sum(((logs - (low + high) / 2) / np.maximum(high - low, 1e-9)) ** 2, axis=1)
    return min(zip(distance, tied), key=lambda pair: (pair[0], pair[1].response_time_s))[1]


def ramped_candidates(nominal: Sequence[Acceptance]) -> list[Acceptance]:
    """Per (kp, Ti, Td), its ramp: of the ramps that slow the 70 % steps by at most RAMP_TOLERANCE
    against the fastest ramp of the grid, the slowest among those missing the fewest criteria. The
    candidates so ramped, in the expert's order (:func:`_rank`)."""
    groups: dict[tuple[float, float, float], list[Acceptance]] = {}
    for result in nominal:
        groups.setdefault(
            (result.settings.kp, result.settings.ti_s, result.settings.td_s), []
        ).append(result)
    chosen = []
    for members in groups.values():
        members.sort(key=lambda r: r.settings.tr_s)
        reference = _large_steps_time_s(members[0])
        gentle = [members[0]]
        for result in members[1:]:
            if not _large_steps_time_s(result) <= RAMP_TOLERANCE * reference:
                break
            gentle.append(result)
        chosen.append(min(gentle, key=lambda r: (r.failures, -r.settings.tr_s)))
    return sorted(chosen, key=_rank)


def expert_search(
    params: ActuatorParams,
    grid: SearchGrid = SearchGrid(),
    *,
    seed: int = 0,
    noise: bool = True,
    replicas: int = 2,
    identified: IdentificationResult | None = None,
    substep_s: float | None = None,
) -> ExpertResult:
    """Tune ``params`` as the expert: the grid at nominal supply in one batch, each (kp, Ti, Td)
    with its ramp (:func:`ramped_candidates`), then the full acceptance of the first in the
    expert's order, a batch at a time until one passes with reserve (at most ``grid.rounds``
    batches); :func:`_choice` of them wins."""
    identified = identified or identify_actuator(params, seed=seed, noise=False)
    substep_s = substep_s or search_substep_s(params)
    candidates = grid.candidates(identified)
    nominal = accept(
        params,
        candidates,
        t_down_s=identified.t_down_s,
        scenarios=(Scenario(1.0),),
        replicas=1,
        seed=seed,
        noise=noise,
        substep_s=substep_s,
    )
    queue = ramped_candidates(nominal)
    loops, tested = len(candidates), []
    for round_index in range(grid.rounds):
        batch = [
            r.settings for r in queue[round_index * grid.verify : (round_index + 1) * grid.verify]
        ]
        if not batch:
            break
        tested += accept(
            params,
            batch,
            t_down_s=identified.t_down_s,
            scenarios=SCENARIOS + RESERVE_SCENARIOS,
            replicas=replicas,
            seed=seed + 1 + round_index,
            noise=noise,
            substep_s=substep_s,
        )
        loops += len(batch) * (len(SCENARIOS) + len(RESERVE_SCENARIOS) + replicas - 1)
        if any(has_reserve(r) for r in tested):
            break
    return ExpertResult(
        params.name, identified, _choice(tested), len(candidates), len(tested), loops
    )
