"""The paper's method end to end in simulation: the expert tunes the presets, rules R1-R8 are
fitted to the expert's settings, and the autotune with those rules is judged by the expert's own
acceptance.

* :func:`step_test` is the acceptance as a user runs it (``positioner step-test``): Algorithm 1 on
  the noisy actuator for the travel range (and the time constants), the settings given or, for an
  autotune, the rules' settings, then :func:`positioner_lab.expert.accept`.
* :func:`calibrate` runs :func:`positioner_lab.expert.expert_search` on each preset, fits the rules
  to the presets whose expert settings pass every criterion, and checks the autotune on every
  preset with the fitted rules and, leave-one-out, with rules fitted without that preset. Each
  check also compares the response time with the expert's (:data:`RESPONSE_RATIO_LIMIT`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from positioner_autotune.identification import IdentificationResult
from positioner_autotune.rules import (
    DEFAULT_MODEL,
    SETTINGS,
    ExpertRow,
    FitQuality,
    Rules,
    default_rules,
    fit_rules,
)
from positioner_controller.pid import SETTING_RANGES, PidSettings
from positioner_lab.errors import ExpertError
from positioner_lab.expert import (
    ROBUSTNESS_FACTORS,
    Acceptance,
    ExpertResult,
    SearchGrid,
    accept,
    expert_search,
)
from positioner_lab.virtual import identify_actuator
from positioner_sim.model import ActuatorParams
from positioner_sim.presets import load_preset, preset_names

RESPONSE_RATIO_LIMIT = 1.3
"""An autotuned response time may be at most this many times the expert's for the same actuator."""


@dataclass(frozen=True)
class StepTest:
    """The acceptance of one actuator with the settings given, or autotuned."""

    actuator: str
    identified: IdentificationResult  # Algorithm 1 on the noisy actuator, as a user would run it
    settings: PidSettings
    rules: Rules | None  # the rules that gave the settings; None if they were given
    acceptance: Acceptance

    @property
    def passed(self) -> bool:
        return self.acceptance.passed


def controller_settings(
    tuned: Mapping[str, float], identified: IdentificationResult
) -> PidSettings:
    """The controller settings the autotune applies: kp, ti_s, td_s, tr_s on the identified travel
    range."""
    return PidSettings(
        **tuned, x1_mm=float(identified.x1_mm), x2_mm=float(identified.x2_mm)
    ).validate()


def rules_settings(
    rules: Rules, identified: IdentificationResult, basis: str = 'both'
) -> PidSettings:
    """The controller settings of ``rules`` at the identified T_up, T_down and range."""
    return controller_settings(
        dataclasses.asdict(rules.settings(identified.t_up_s, identified.t_down_s, basis)),
        identified,
    )


def step_test(
    params: ActuatorParams,
    tuned: Mapping[str, float] | Sequence[Mapping[str, float] | Rules] | None = None,
    *,
    basis: str = 'both',
    seed: int = 0,
    noise: bool = True,
    replicas: int = 2,
) -> list[StepTest]:
    """Identify ``params`` (Algorithm 1, ``seed``), then accept the settings: ``tuned`` (kp, ti_s,
    td_s, tr_s), or each of a sequence of such settings and rules (the rules' settings at the
    identified time constants), all in one batch, or with None the packaged default rules.

    One batch of several candidates costs little more than one: the batch model's time goes to
    numpy's cost per call, not per actuator."""
    identified = identify_actuator(params, seed=seed, noise=noise)
    each = [tuned] if isinstance(tuned, Mapping) else list(tuned or [default_rules()])
    candidates = [
        (None, given_settings(entry, identified))
        if isinstance(entry, Mapping)
        else (entry, rules_settings(entry, identified, basis))
        for entry in each
    ]
    results = accept(
        params,
        [settings for _, settings in candidates],
        t_down_s=identified.t_down_s,
        replicas=replicas,
        seed=seed + 1,
        noise=noise,
    )
    return [
        StepTest(params.name, identified, settings, rules, acceptance)
        for (rules, settings), acceptance in zip(candidates, results)
    ]


def given_settings(tuned: Mapping[str, float], identified: IdentificationResult) -> PidSettings:
    """:func:`controller_settings` of exactly the four tuned settings; ExpertError naming them if
    some are missing or others given."""
    missing = [name for name in SETTINGS if name not in tuned]
    if missing or len(tuned) != len(SETTINGS):
        raise ExpertError(
            f'step_test needs exactly the settings {list(SETTINGS)}, got {sorted(tuned)}'
        )
    return controller_settings(tuned, identified)


@dataclass(frozen=True)
class AutotuneCheck:
    """The autotune on one actuator against the expert's optimum for it."""

    test: StepTest
    expert_response_time_s: float

    @property
    def response_ratio(self) -> float:
        return self.test.acceptance.response_time_s / self.expert_response_time_s

    @property
    def passed(self) -> bool:
        """Criteria (a)-(e) met, and at most RESPONSE_RATIO_LIMIT times the expert's response
        time."""
        return self.test.passed and self.response_ratio <= RESPONSE_RATIO_LIMIT


@dataclass(frozen=True)
class Calibration:
    """Experts, fitted rules, and the checks of the autotune with them."""

    experts: tuple[ExpertResult, ...]
    rows: tuple[ExpertRow, ...]  # the experts that passed, as the fit saw them
    rules: Rules
    quality: FitQuality
    checks: tuple[AutotuneCheck, ...]  # with ``rules``, one per expert
    leave_one_out: tuple[AutotuneCheck, ...]  # with rules fitted without that actuator

    @property
    def passed(self) -> bool:
        return all(e.passed for e in self.experts) and all(
            c.passed for c in self.checks + self.leave_one_out
        )


def expert_row(expert: ExpertResult) -> ExpertRow:
    """The expert's settings with the time constants they were tuned at, as the rules fit takes
    them."""
    s = expert.settings
    return ExpertRow(
        expert.actuator,
        expert.identified.t_up_s,
        expert.identified.t_down_s,
        s.kp,
        s.ti_s,
        s.td_s,
        s.tr_s,
    )


def rule_limits() -> dict[str, tuple[float, float]]:
    """The limits of fitted rules: the controller ranges, each highest lowered so that 150 % of it
    is still a valid controller setting (criterion (b) must stay testable on every autotuned
    result)."""
    growth = max(ROBUSTNESS_FACTORS)
    return {name: (low, high / growth) for name, (low, high) in SETTING_RANGES.items()}


def fit(rows: Sequence[ExpertRow], model: str, source: str) -> tuple[Rules, FitQuality]:
    """:func:`~positioner_autotune.rules.fit_rules` within :func:`rule_limits`, the fit quality in
    the provenance."""
    rules, quality = fit_rules(rows, limits=rule_limits(), model=model, source=source)
    provenance = (
        rules.provenance + '.\nLimits: the controller ranges, the highest divided by '
        f'{max(ROBUSTNESS_FACTORS):g} so that criterion (b) (+50 %) stays within them.\nFit: '
        + ', '.join(f'{s.rule} r2 {s.r2:.3f}' for s in quality.stats)
        + '.'
    )
    return dataclasses.replace(rules, provenance=provenance), quality


def calibrate(
    presets: Sequence[str] | None = None,
    *,
    grid: SearchGrid = SearchGrid(),
    model: str = DEFAULT_MODEL,
    basis: str = 'both',
    seed: int = 0,
    check: bool = True,
    say: Callable[[str], None] = lambda line: None,
) -> Calibration:
    """The expert on each preset (Table 1 order by default), the fit of ``model``, and with
    ``check`` the autotune checks; ``say`` gets a line of progress per actuator."""
    names = list(presets) if presets else list(preset_names())
    params = {name: load_preset(name) for name in names}
    experts = []
    for name in names:
        expert = expert_search(params[name], grid, seed=seed)
        experts.append(expert)
        s = expert.settings
        say(
            f'expert {expert.actuator}: kp {s.kp:.4g}, ti_s {s.ti_s:.4g}, td_s {s.td_s:.4g}, '
            f'tr_s {s.tr_s:.4g}, '
            f'response {expert.response_time_s:.3f} s, {"passes" if expert.passed else "FAILS"} '
            '(a)-(e)'
        )
    rows = [expert_row(e) for e in experts if e.passed]
    left_out = [e.actuator for e in experts if not e.passed]
    source = (
        f'the simulated expert of positioner_lab (positioner calibrate, seed {seed}'
        + (
            f"; left out, no setting of the grid meeting (a)-(e): {', '.join(left_out)}"
            if left_out
            else ''
        )
        + ')'
    )
    rules, quality = fit(rows, model, source)
    checks, leave_one_out = [], []
    if check:
        for expert in experts:
            others = [row for row in rows if row.actuator != expert.actuator]
            # Leave-one-out only where it differs: a fitted actuator, with enough others to fit.
            loo = [fit(others, model, source)[0]] if len(others) == len(rows) - 1 >= 3 else []
            tests = step_test(params[expert.actuator], [rules] + loo, basis=basis, seed=seed)
            found = [AutotuneCheck(test, expert.response_time_s) for test in tests]
            checks.append(found[0])
            leave_one_out += found[1:]
            say(
                f'autotune {expert.actuator}: '
                + '; '.join(
                    f'{label} response x{c.response_ratio:.2f} of the expert, '
                    f'{"passes" if c.passed else "FAILS"}'
                    for label, c in zip(('rules', 'leave-one-out rules'), found)
                )
            )
    return Calibration(
        tuple(experts), tuple(rows), rules, quality, tuple(checks), tuple(leave_one_out)
    )
