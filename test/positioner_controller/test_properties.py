"""Properties of the PID core through its public API, for any input (hypothesis): settings are
valid or refused with ControllerSettingsError; any finite sequence of measurements, commands, time
steps and mode changes gives a finite drive in [-1, 1] (None outside AUTO) and finite percentages;
a refused sample leaves the controller exactly as it was."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from positioner_controller.errors import ControllerInputError, ControllerSettingsError
from positioner_controller.pid import (
    ACTIONS,
    FIELD_RANGES,
    HOLD_DRIVE,
    MIN_SPAN_MM,
    TRAVEL_LIMITS_MM,
    Mode,
    PidSettings,
    PositionerController,
)

anything = st.one_of(st.floats(), st.integers(), st.text(max_size=3), st.none())


@settings(max_examples=200, deadline=None)
@given(
    values=st.fixed_dictionaries({name: anything for name in FIELD_RANGES}),
    action=st.one_of(st.sampled_from(ACTIONS), st.text(max_size=8)),
)
def test_settings_are_valid_or_refused_naming_the_value(values, action):
    candidate = PidSettings(**values, action=action)
    try:
        assert candidate.validate() is candidate
    except ControllerSettingsError as err:
        assert 'invalid controller settings' in str(err)
        return
    for name, (low, high) in FIELD_RANGES.items():
        assert low <= values[name] <= high
    assert abs(candidate.span_mm) >= MIN_SPAN_MM and action in ACTIONS


def in_range(name: str) -> st.SearchStrategy[float]:
    low, high = FIELD_RANGES[name]
    return st.floats(low, high)


@st.composite
def valid_settings(draw) -> PidSettings:
    x1_mm = draw(in_range('x1_mm'))
    low, high = TRAVEL_LIMITS_MM
    x2_mm = draw(st.floats(low, high).filter(lambda x2: abs(x2 - x1_mm) >= MIN_SPAN_MM))
    return PidSettings(
        **{
            name: draw(in_range(name))
            for name in ('kp', 'ti_s', 'td_s', 'tr_s', 'derivative_filter_n', 'integral_deadband')
        },
        x1_mm=x1_mm,
        x2_mm=x2_mm,
        action=draw(st.sampled_from(ACTIONS)),
    )


travel = st.floats(*TRAVEL_LIMITS_MM)
cycle = st.tuples(
    st.floats(1e-6, 1.0),  # dt_s
    st.one_of(st.none(), st.floats(0.0, 100.0)),  # command_pct
    travel,
    st.one_of(st.none(), st.sampled_from(list(Mode))),  # a mode change before the cycle
    st.one_of(st.none(), valid_settings()),
)  # new settings before the cycle


@settings(max_examples=150, deadline=None)
@given(initial=valid_settings(), cycles=st.lists(cycle, max_size=80))
def test_any_finite_sequence_gives_a_finite_drive_within_limits(initial, cycles):
    controller = PositionerController(initial)
    for dt_s, command_pct, travel_mm, mode, new_settings in cycles:
        if mode is not None:
            controller.set_mode(mode)
        if new_settings is not None:
            controller.set_settings(new_settings)
        out = controller.update(dt_s, command_pct, travel_mm)
        if controller.mode is Mode.AUTO:
            assert (
                out.drive is not None and math.isfinite(out.drive) and -1.0 <= out.drive <= 1.0
            ), out
        else:
            assert out.drive == HOLD_DRIVE
        assert all(math.isfinite(v) for v in (out.setpoint_pct, out.travel_pct, out.error_pct)), (
            out
        )
        assert out.error_pct == pytest.approx(
            out.setpoint_pct - out.travel_pct, abs=1e-6 * (1 + abs(out.travel_pct))
        )


bad_cycle = st.one_of(
    st.tuples(
        st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0]), st.just(50.0), st.just(5.0)
    ),  # dt_s
    st.tuples(
        st.just(0.0025),
        st.one_of(
            st.sampled_from([math.nan, math.inf, -math.inf]),
            st.floats(min_value=100.0, exclude_min=True),
            st.floats(max_value=0.0, exclude_max=True),
        ),
        st.just(5.0),
    ),  # command
    st.tuples(st.just(0.0025), st.just(50.0), st.sampled_from([math.nan, math.inf, -math.inf])),
)  # travel


@settings(max_examples=150, deadline=None)
@given(
    initial=valid_settings(),
    before=st.lists(cycle.map(lambda c: c[:3]), max_size=20),
    bad=bad_cycle,
    after=st.lists(cycle.map(lambda c: c[:3]), min_size=1, max_size=20),
)
def test_a_refused_sample_leaves_the_controller_exactly_as_it_was(initial, before, bad, after):
    controller, twin = PositionerController(initial), PositionerController(initial)
    for inputs in before:
        assert controller.update(*inputs) == twin.update(*inputs)
    with pytest.raises(ControllerInputError):
        controller.update(*bad)
    for inputs in after:
        assert controller.update(*inputs) == twin.update(*inputs)
