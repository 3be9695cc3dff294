"""The simulated expert: its acceptance criteria (a)-(e), its ramp rule, and a small search on a
fast preset."""

from __future__ import annotations

import math

import pytest

from positioner_controller.pid import PidSettings
from positioner_lab.errors import ExpertError
from positioner_lab.expert import (
    ACCEPTANCE_LEVELS,
    RESERVE_SCENARIOS,
    SCENARIOS,
    Acceptance,
    Margins,
    Scenario,
    ScenarioResult,
    SearchGrid,
    accept,
    acceptance_programme,
    expert_search,
    ramped_candidates,
    reachable_fraction,
    response_time_s,
    scaled,
)
from positioner_lab.metrics import StepMetrics
from positioner_lab.virtual import identify_actuator
from positioner_sim.presets import load_preset

AT63 = load_preset('AT63SR5 Air Torque')
AT63_ID = identify_actuator(AT63, noise=False)
GOOD = PidSettings(
    kp=18.0, ti_s=114.0, td_s=0.01, tr_s=0.19, x1_mm=AT63_ID.x1_mm, x2_mm=AT63_ID.x2_mm
)


def test_scenarios_are_three_supplies_each_nominal_and_every_setting_halved_and_raised_by_half():
    assert len(SCENARIOS) == 27 == len({s.name for s in SCENARIOS})
    assert {s.supply_factor for s in SCENARIOS} == {0.8, 1.0, 1.2}
    assert sum(s.strict for s in SCENARIOS) == 3
    assert Scenario(1.2, 'ti_s', 0.5).name == 'supply 120 %, ti_s x0.5'


def test_a_scaled_setting_stays_within_the_controller_range():
    assert scaled(GOOD, Scenario(1.0, 'kp', 1.5)).kp == pytest.approx(27.0)
    assert scaled(GOOD.replace(kp=80.0), Scenario(1.0, 'kp', 1.5)).kp == 100.0
    assert scaled(GOOD, Scenario(0.8)) is GOOD


def test_holds_leave_room_for_the_slowest_ramp_and_the_steady_state_window():
    programme = acceptance_programme(t_down_s=2.0, tr_max_s=10.0)
    assert programme.levels == ACCEPTANCE_LEVELS
    for (start, end), hold_s in zip(programme.steps, programme.hold_s[1:]):
        assert hold_s == pytest.approx(
            1.0 + abs(end - start) * 10.0 + (2.0 if abs(end - start) > 0.5 else 1.0) * 2.0
        )


def test_response_time_is_the_geometric_mean_with_an_unsettled_step_counted_as_its_hold():
    assert response_time_s([1.0, 4.0], [5.0, 5.0]) == pytest.approx(2.0)
    assert response_time_s([1.0, math.nan], [5.0, 4.0]) == pytest.approx(2.0)


def test_good_settings_pass_every_scenario_and_a_weak_p_controller_misses_the_steady_state_error():
    weak = GOOD.replace(
        kp=2.0, ti_s=5000.0
    )  # P alone stops where the drive is inside the I/P dead band
    good, bad = accept(AT63, [GOOD, weak], t_down_s=AT63_ID.t_down_s, seed=3)
    assert good.passed and good.failures == 0
    assert min(vars(good.margins).values()) > 0.0
    assert (
        len(good.scenarios) == len(SCENARIOS) + 1
    )  # the nominal scenario twice: two noise replicas
    assert not bad.passed and bad.margins.d_ss_error_pct < -0.1
    nominal = bad.scenarios[len(SCENARIOS) // 3]
    assert (
        nominal.scenario == Scenario(1.0)
        and not nominal.passed
        and abs(nominal.ss_error_pct) > 0.2
    )
    assert good.response_time_s < bad.response_time_s


def test_a_lowered_supply_excuses_only_the_steps_it_cannot_reach():
    params = load_preset(
        'F79E003M Keystone'
    )  # bench 300-500 kPa on 600 kPa: at 480 kPa the top is out of reach
    identified = identify_actuator(params, noise=False)
    settings = PidSettings(
        kp=40.0, ti_s=31.0, td_s=0.005, tr_s=0.42, x1_mm=identified.x1_mm, x2_mm=identified.x2_mm
    )
    assert 0.9 < reachable_fraction(params, settings, 0.8) < 0.95
    assert reachable_fraction(params, settings, 1.2) == 1.0
    (result,) = accept(
        params,
        [settings],
        t_down_s=identified.t_down_s,
        scenarios=(Scenario(0.8), Scenario(1.2)),
        replicas=1,
    )
    low, high = result.scenarios
    assert low.counts == tuple(
        end < 0.85 for _, end in zip(ACCEPTANCE_LEVELS, ACCEPTANCE_LEVELS[1:])
    )
    assert all(high.counts)


def synthetic(
    kp: float, tr_s: float, large_settle_s: float, failures: int = 0, response_s: float = 1.0
) -> Acceptance:
    """An acceptance whose 70 % steps settled (+-0.5 %) in ``large_settle_s``, the 10 % ones in 0.1
    s."""
    steps = list(zip(ACCEPTANCE_LEVELS, ACCEPTANCE_LEVELS[1:]))
    figures = tuple(
        StepMetrics(0.0, 100.0 * a, 100.0 * b, 0.0, 0.0, 0.1, 0.1, True) for a, b in steps
    )
    wide = tuple(large_settle_s if abs(b - a) > 0.5 else 0.1 for a, b in steps)
    nominal = ScenarioResult(
        Scenario(1.0), figures, (5.0,) * len(steps), wide, (True,) * len(steps), failures
    )
    settings = GOOD.replace(kp=kp, tr_s=tr_s)
    return Acceptance(settings, (nominal,), response_s, Margins(*(1.0,) * 7))


def test_each_gain_gets_the_slowest_ramp_that_spares_the_large_steps_and_misses_fewest_criteria():
    ramps = [
        synthetic(40.0, 1.0, 1.0),
        synthetic(40.0, 2.0, 1.05),
        synthetic(40.0, 3.0, 1.2),
        synthetic(40.0, 4.0, 1.0),  # slower ramps past the first too slow one do not count
        synthetic(20.0, 1.0, 1.0, response_s=0.5),
        synthetic(20.0, 2.0, 1.0, failures=2, response_s=0.5),
    ]
    chosen = ramped_candidates(ramps)
    assert [(r.settings.kp, r.settings.tr_s) for r in chosen] == [(20.0, 1.0), (40.0, 2.0)]


def test_the_expert_on_a_small_grid_takes_an_accepted_candidate_of_the_grid():
    grid = SearchGrid(
        kp=(18.0, 27.0),
        ti_per_t_up=(1024.0,),
        td_s=(0.005,),
        tr_per_t_down=(0.25, 0.75),
        verify=2,
        rounds=1,
    )
    result = expert_search(AT63, grid, identified=AT63_ID)
    assert result.passed and result.searched == 4 and result.verified == 2
    assert result.settings.kp in (18.0, 27.0) and result.settings.tr_s in (
        0.25 * AT63_ID.t_down_s,
        0.75 * AT63_ID.t_down_s,
    )
    assert result.loops == 4 + 2 * (
        len(SCENARIOS) + len(RESERVE_SCENARIOS) + 1
    )  # the grid, then 2 verified
    assert result.response_time_s < 0.5 * AT63_ID.t_down_s


def test_without_any_passing_candidate_the_expert_reports_the_least_failing_one():
    grid = SearchGrid(
        kp=(1.0, 4.0),
        ti_per_t_up=(1024.0,),
        td_s=(0.005,),
        tr_per_t_down=(0.5,),
        verify=2,
        rounds=1,
    )
    result = expert_search(AT63, grid, identified=AT63_ID)
    assert not result.passed and result.acceptance.failures > 0
    assert (
        result.settings.kp == 4.0
    )  # the stronger of two weak P controllers misses fewer steps (kp 1 misses all)


def test_accept_refuses_nothing_to_test():
    with pytest.raises(ExpertError, match='at least one candidate'):
        accept(AT63, [], t_down_s=AT63_ID.t_down_s)
    with pytest.raises(ExpertError, match=r'replicas=0 must be >= 1'):
        accept(AT63, [GOOD], t_down_s=AT63_ID.t_down_s, replicas=0)
