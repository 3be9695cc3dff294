"""The method end to end: expert, fit, autotune check; and what the shipped rules achieve on
actuators."""

from __future__ import annotations

import pytest

from positioner_autotune.rules import default_expert_rows, default_rules
from positioner_lab.calibration import (
    RESPONSE_RATIO_LIMIT,
    calibrate,
    expert_row,
    fit,
    rules_settings,
    step_test,
)
from positioner_lab.calibration_plots import write_plots
from positioner_lab.errors import ExpertError
from positioner_lab.expert import SearchGrid, expert_search
from positioner_lab.reference import GEOMETRY_ACTUATORS
from positioner_lab.virtual import identify_actuator
from positioner_sim.model import params_from_geometry
from positioner_sim.presets import load_preset, preset_names

FAST = ('AT63SR5 Air Torque', 'F79E003M Keystone', '3271 Samson')
SMALL_GRID = SearchGrid(
    kp=(18.0, 40.0),
    ti_per_t_up=(128.0,),
    td_s=(0.005,),
    tr_per_t_down=(0.25, 0.75),
    verify=2,
    rounds=1,
)
BELOW_TABLE_1 = (
    '25 cm2 x 15 mm, T_up 0.085 s: the expert meets (a)-(e) with kp 18, Td 10 ms; the rules give '
    'kp 20, '
    'Td 9.7 ms, and at supply +20 % a 10 % up-step overshoots by 0.6 %'
)
# Expected to fail its check only: a crash there (any other exception) is no known limit.
BELOW_TABLE_1_LIMIT = pytest.mark.xfail(strict=True, raises=AssertionError, reason=BELOW_TABLE_1)
# Not presets: sizes between and around Table 1's.
GEOMETRIES = [
    pytest.param(
        geometry,
        id=name,
        marks=[BELOW_TABLE_1_LIMIT] if name == 'smaller than AT63SR5, longer stroke' else [],
    )
    for name, geometry in GEOMETRY_ACTUATORS.items()
]
TOO_FAST = dict(
    stroke_mm=10.0, area_cm2=20.0, volume_dm3=0.02, supply_kpa=600.0, bench_kpa=(100.0, 300.0)
)
"""T_up 0.057 s, half AT63SR5's: near the 10 ms I/P lag and the 2.5 ms sample time no setting of
the expert's grid meets (a)-(e)."""


def test_rules_settings_are_the_rules_at_the_identified_time_constants_on_the_identified_range():
    identified = identify_actuator(load_preset('R1-400 Polna'), noise=False)
    settings = rules_settings(default_rules(), identified, 'up')
    tuned = default_rules().settings(identified.t_up_s, None, 'up')
    assert (settings.kp, settings.ti_s, settings.td_s, settings.tr_s) == (
        tuned.kp,
        tuned.ti_s,
        tuned.td_s,
        tuned.tr_s,
    )
    assert (settings.x1_mm, settings.x2_mm) == (identified.x1_mm, identified.x2_mm)


def test_step_test_with_given_settings_runs_them_on_the_measured_travel_range():
    params = load_preset('AT63SR5 Air Torque')
    (test,) = step_test(params, {'kp': 18.0, 'ti_s': 114.0, 'td_s': 0.01, 'tr_s': 0.19}, seed=2)
    assert test.rules is None and test.passed
    assert test.settings.x1_mm == pytest.approx(test.identified.x1_mm)
    assert (
        abs(test.identified.x1_mm - 19.4) < 0.1 and abs(test.identified.x2_mm - 0.6) < 0.1
    )  # the stops


def test_step_test_refuses_settings_that_are_not_the_four_tuned_ones():
    with pytest.raises(
        ExpertError, match=r"exactly the settings \['kp', 'ti_s', 'td_s', 'tr_s'\], got \['kp'\]"
    ):
        step_test(load_preset('AT63SR5 Air Torque'), {'kp': 27.0})


def test_a_reduced_calibration_runs_end_to_end_and_draws_its_figures(tmp_path):
    lines = []
    calibration = calibrate(FAST, grid=SMALL_GRID, model='power', say=lines.append)
    assert [e.actuator for e in calibration.experts] == list(FAST)
    assert [row.actuator for row in calibration.rows] == [
        e.actuator for e in calibration.experts if e.passed
    ]
    assert len(calibration.rows) == 3 and calibration.rules.model == 'power'
    assert [stat.n for stat in calibration.quality.stats] == [3] * 8
    assert calibration.leave_one_out == ()  # two others are too few to fit
    for expert, check in zip(calibration.experts, calibration.checks):
        assert (
            check.test.actuator == expert.actuator
            and check.expert_response_time_s == expert.response_time_s
        )
        assert check.response_ratio > 0.0
    assert len(lines) == 6 and lines[0].startswith('expert AT63SR5 Air Torque: kp ')
    assert expert_row(calibration.experts[0]).kp == calibration.experts[0].settings.kp
    paths = write_plots(calibration, tmp_path)
    assert sorted(p.name for p in paths) == sorted(
        [
            'fig10_kp_vs_t_up.png',
            'fig11_kp_vs_t_down.png',
            'fig12_ti_s_vs_t_up.png',
            'fig13_ti_s_vs_t_down.png',
            'fig14_td_s_vs_t_up.png',
            'fig15_td_s_vs_t_down.png',
            'fig16_tr_s_vs_t_up.png',
            'fig17_tr_s_vs_t_down.png',
            'fig21_tuning_time.png',
        ]
    )
    assert all(p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' for p in paths)


def test_the_shipped_rules_are_the_fit_of_the_shipped_expert_table():
    shipped = default_rules()
    rules, _ = fit(default_expert_rows(), shipped.model, 'the shipped table')
    assert rules.limits == shipped.limits
    for basis in ('up', 'down'):
        for setting, law in getattr(shipped, basis).items():
            refitted = getattr(rules, basis)[setting]
            assert (refitted.a, refitted.b) == pytest.approx((law.a, law.b), rel=1e-4), (
                basis,
                setting,
            )


EXPERT = {row.actuator: row for row in default_expert_rows()}


@pytest.mark.parametrize('preset', preset_names())
def test_shipped_rules_autotune_every_preset_within_the_criteria_and_near_the_experts_speed(
    preset,
):
    row = EXPERT[preset]
    # One batch for both: it costs little more than one of them (numpy's cost is per call).
    expert, autotuned = step_test(
        load_preset(preset),
        [{'kp': row.kp, 'ti_s': row.ti_s, 'td_s': row.td_s, 'tr_s': row.tr_s}, default_rules()],
        seed=4,
    )
    assert expert.rules is None and autotuned.rules is not None
    assert expert.passed and autotuned.passed, [
        r.scenario.name for r in autotuned.acceptance.scenarios if not r.passed
    ]
    assert (
        autotuned.acceptance.response_time_s
        <= RESPONSE_RATIO_LIMIT * expert.acceptance.response_time_s
    )


@pytest.mark.parametrize('geometry', GEOMETRIES)
def test_shipped_rules_autotune_actuators_that_are_no_preset(geometry):
    (autotuned,) = step_test(params_from_geometry(**geometry), seed=5)
    failing = [r.scenario.name for r in autotuned.acceptance.scenarios if not r.passed]
    assert autotuned.passed, failing


def test_an_actuator_twice_as_fast_as_at63sr5_is_beyond_this_positioner_not_only_the_rules():
    params = params_from_geometry(**TOO_FAST)
    expert = expert_search(params)
    assert expert.identified.t_up_s < 0.06 and not expert.passed
    (autotuned,) = step_test(params, seed=5)
    assert not autotuned.passed
