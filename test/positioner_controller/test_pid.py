"""The PID core against hand-derived and analytic references on first-order and integrating
plants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from positioner_controller.errors import ControllerInputError, ControllerSettingsError
from positioner_controller.pid import (
    HOLD_DRIVE,
    SETTING_RANGES,
    Mode,
    PidSettings,
    PositionerController,
)

DT_S = 0.0025
PAPER = PidSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2, x1_mm=0.0, x2_mm=20.0)
PI = PidSettings(
    kp=5.0, ti_s=1.0, td_s=0.0, tr_s=0.0, x1_mm=0.0, x2_mm=20.0, integral_deadband=0.0
)


class FirstOrderPlant:
    """y' = (u - y) / T on the x1 -> x2 fraction, discretised exactly for a held drive (ZOH)."""

    def __init__(
        self, settings: PidSettings, time_constant_s: float = 1.0, y: float = 0.0
    ) -> None:
        self.settings, self.y = settings, y
        self.a = math.exp(-DT_S / time_constant_s)

    @property
    def travel_mm(self) -> float:
        return self.settings.x1_mm + self.settings.span_mm * self.y

    def step(self, drive: float) -> None:
        self.y = self.a * self.y + (1.0 - self.a) * drive


class IntegratingPlant(FirstOrderPlant):
    """y' = u / T: a chamber that holds its pressure at drive 0."""

    def __init__(
        self, settings: PidSettings, time_constant_s: float = 1.0, y: float = 0.0
    ) -> None:
        super().__init__(settings, time_constant_s, y)
        self.time_constant_s = time_constant_s

    def step(self, drive: float) -> None:
        self.y += DT_S / self.time_constant_s * drive


def run(
    controller: PositionerController, plant: FirstOrderPlant, command_pct: float, duration_s: float
):
    """Close the loop for ``duration_s``; return the outputs and the travel fraction before each
    cycle."""
    outputs, travel = [], []
    for _ in range(round(duration_s / DT_S)):
        travel.append(plant.y)
        out = controller.update(DT_S, command_pct, plant.travel_mm)
        outputs.append(out)
        plant.step(out.drive)
    return outputs, np.array(travel)


def test_setting_ranges_are_the_ones_the_autotune_clamps_to():
    assert dict(SETTING_RANGES) == {
        'kp': (0.01, 100.0),
        'ti_s': (0.01, 10000.0),
        'td_s': (0.0, 10.0),
        'tr_s': (0.0, 600.0),
    }


def test_paper_setting_is_valid_and_replace_returns_a_changed_copy():
    assert PAPER.validate() is PAPER
    changed = PAPER.replace(kp=2.0, action='reverse')
    assert (changed.kp, changed.action, changed.ti_s, PAPER.kp) == (2.0, 'reverse', 61.0, 9.6)


@pytest.mark.parametrize(
    ('changes', 'message'),
    [
        ({'kp': math.nan}, r'kp=nan outside \[0.01, 100.0\]'),
        ({'kp': 0.0}, r'kp=0.0 outside'),
        ({'ti_s': -1.0}, r'ti_s=-1.0 outside'),
        ({'td_s': math.inf}, r'td_s=inf outside'),
        ({'tr_s': -0.5}, r'tr_s=-0.5 outside'),
        ({'x1_mm': 2000.0}, r'x1_mm=2000.0 outside \[-1000.0, 1000.0\]'),
        ({'x2_mm': 0.0}, r'x1_mm=0.0 and x2_mm=0.0 span less than 0.1 mm'),
        ({'x2_mm': 0.05}, r'x2_mm=0.05 span less than'),
        ({'action': 'sideways'}, r"action='sideways' not one of"),
        ({'integral_deadband': 0.2}, r'integral_deadband=0.2 outside'),
    ],
)
def test_validate_names_the_offending_value(changes, message):
    with pytest.raises(ControllerSettingsError, match=message):
        PAPER.replace(**changes).validate()


def test_validate_lists_every_offending_value_at_once():
    with pytest.raises(ControllerSettingsError, match=r'kp=-1.*ti_s=0.0.*action=.up'):
        PAPER.replace(kp=-1, ti_s=0.0, action='up').validate()


def test_step_on_first_order_plant_matches_the_discrete_closed_loop():
    # Plant y[k+1] = a y[k] + b u[k]; PI u = kp e + I, I[k] = I[k-1] + c e[k].
    # Closed loop y/r = b (kp (z-1) + c z) / ((z-1)(z-a) + b (kp (z-1) + c z)).
    plant = FirstOrderPlant(PI, time_constant_s=1.0)
    a, b, c = plant.a, 1.0 - plant.a, PI.kp * DT_S / PI.ti_s
    num = b * np.array([PI.kp + c, -PI.kp])
    den = np.polyadd(np.polymul([1.0, -1.0], [1.0, -a]), num)
    _, travel = run(PositionerController(PI), plant, 10.0, 1.0)
    _, expected = signal.dlsim((num, den, DT_S), np.full(travel.size, 0.1))
    np.testing.assert_allclose(travel, expected[:, 0], atol=1e-12)
    # With Ti = T the PI cancels the plant pole: the loop is first order with tau = T / kp.
    t = DT_S * np.arange(travel.size)
    np.testing.assert_allclose(travel, 0.1 * (1.0 - np.exp(-t * PI.kp / 1.0)), atol=1e-3)


def test_p_control_of_integrating_plant_approaches_setpoint_with_time_constant_t_over_kp():
    settings = PI.replace(ti_s=10000.0)
    _, travel = run(
        PositionerController(settings), IntegratingPlant(settings, 1.0, y=0.5), 60.0, 1.0
    )
    t = DT_S * np.arange(travel.size)
    np.testing.assert_allclose(travel, 0.5 + 0.1 * (1.0 - np.exp(-t * settings.kp)), atol=5e-4)


def test_ramp_moves_the_setpoint_100_percent_per_tr():
    controller = PositionerController(PI.replace(tr_s=10.0))
    outputs = [controller.update(DT_S, 100.0, 0.0) for _ in range(round(12.0 / DT_S))]
    setpoint = np.array([out.setpoint_pct for out in outputs])
    t = DT_S * np.arange(1, setpoint.size + 1)
    np.testing.assert_allclose(setpoint, np.minimum(100.0 * t / 10.0, 100.0), atol=1e-9)


def test_zero_tr_steps_the_setpoint_to_the_command():
    controller = PositionerController(PI)
    assert controller.update(DT_S, 73.0, 0.0).setpoint_pct == 73.0


def test_ramp_following_error_of_p_controlled_integrating_plant_is_rate_times_t_over_kp():
    settings = PI.replace(ti_s=10000.0, tr_s=10.0)
    outputs, _ = run(PositionerController(settings), IntegratingPlant(settings, 1.0), 100.0, 5.0)
    # Type-1 loop following a ramp of v = 1/tr: e_ss = v / Kv with Kv = kp / T.
    np.testing.assert_allclose(
        outputs[-1].error_pct, 100.0 * (1.0 / 10.0) * 1.0 / settings.kp, rtol=2e-3
    )


def test_integral_does_not_wind_up_while_the_drive_is_saturated():
    controller = PositionerController(PI.replace(ti_s=2.0))
    blocked = [
        controller.update(DT_S, 60.0, 4.0) for _ in range(round(10.0 / DT_S))
    ]  # stem stuck at 20 %
    assert all(out.saturated and out.drive == 1.0 for out in blocked)
    # Freed at the setpoint: P is 0, so the drive is the integral, which saturation left at 0.
    assert controller.update(DT_S, 60.0, 12.0).drive == pytest.approx(0.0, abs=1e-12)


def test_saturated_step_settles_without_windup_overshoot():
    plant = FirstOrderPlant(PI, time_constant_s=1.0, y=0.05)
    outputs, travel = run(PositionerController(PI), plant, 60.0, 8.0)
    assert (
        sum(out.saturated for out in outputs) * DT_S > 0.4
    )  # a windup of kp/Ti * 0.4 s * e > 0.5
    assert travel.max() < 0.60 + 0.005  # criterion (c): overshoot below 0.5 %
    assert travel[-1] == pytest.approx(0.60, abs=1e-3)


def test_integral_holds_inside_the_dead_band_and_integrates_outside():
    settings = PI.replace(integral_deadband=0.01)
    inside = PositionerController(settings)
    inside.reset(10.0)
    drives = [inside.update(DT_S, 50.5, 10.0).drive for _ in range(3)]
    np.testing.assert_allclose(drives, settings.kp * 0.005, atol=1e-12)
    outside = PositionerController(settings)
    outside.reset(10.0)
    drives = [outside.update(DT_S, 52.0, 10.0).drive for _ in range(3)]
    np.testing.assert_allclose(
        np.diff(drives), settings.kp * DT_S / settings.ti_s * 0.02, atol=1e-12
    )


def stick_slip_reversals(integral_deadband: float) -> tuple[int, float]:
    """Count stem reversals in the last 20 s of a PI loop on a sticky first-order actuator.

    The force (pressure - stem) must exceed static friction 1 % to move the stem, which then slips
    to kinetic friction 0.4 %: every breakaway jumps 0.6 %, so an integral that never rests hunts.
    """
    settings = PI.replace(kp=2.0, ti_s=1.0, integral_deadband=integral_deadband)
    controller = PositionerController(settings)
    pressure = stem = 0.2
    history = []
    for _ in range(round(60.0 / DT_S)):
        drive = controller.update(DT_S, 50.0, settings.span_mm * stem).drive
        pressure += (drive - pressure) * DT_S / 0.5
        if abs(pressure - stem) > 0.01:
            stem = pressure - math.copysign(0.004, pressure - stem)
        history.append(stem)
    moves = np.diff(history[-round(20.0 / DT_S) :])
    moves = moves[moves != 0.0]
    return int(np.sum(moves[1:] * moves[:-1] < 0.0)), abs(history[-1] - 0.5)


def test_integral_dead_band_stops_stiction_hunting():
    reversals, _ = stick_slip_reversals(0.0)
    assert reversals >= 3
    reversals, error = stick_slip_reversals(0.003)
    assert reversals == 0 and error < 0.003


def test_manual_and_out_of_service_hold_the_stem_and_track_the_measurement():
    """The drive is a flow the actuator keeps: a mode that drives nothing must say hold (0)."""
    controller = PositionerController(PAPER, Mode.MANUAL)
    out = controller.update(DT_S, 80.0, 5.0)
    assert out == (HOLD_DRIVE, 25.0, 25.0, 0.0, False) and HOLD_DRIVE == 0.0
    controller.set_mode(Mode.OUT_OF_SERVICE)
    assert controller.update(DT_S, 80.0, 6.0).drive == HOLD_DRIVE


def test_the_manual_drive_acts_in_manual_only_and_a_bad_one_is_refused():
    controller = PositionerController(PAPER, Mode.MANUAL)
    assert controller.update(DT_S, 80.0, 5.0, manual_drive=-0.25).drive == -0.25
    assert controller.update(DT_S, 80.0, 5.0).drive == HOLD_DRIVE  # the owner stopped: hold
    for bad in (math.nan, math.inf, 1.5, -1.01):
        with pytest.raises(ControllerInputError, match='manual_drive'):
            controller.update(DT_S, 80.0, 5.0, manual_drive=bad)
    controller.set_mode(Mode.OUT_OF_SERVICE)
    assert controller.update(DT_S, 80.0, 5.0, manual_drive=0.5).drive == HOLD_DRIVE
    controller.set_mode(Mode.AUTO)
    auto = controller.update(DT_S, 25.0, 5.0, manual_drive=0.5)  # at the setpoint: the PID's, ~0
    assert abs(auto.drive) < 1e-3


def test_return_to_auto_starts_at_hold_and_ramps_from_the_measured_travel():
    controller = PositionerController(PAPER, Mode.MANUAL)
    for k in range(400):  # the stem moves at 4 mm/s under someone else's drive
        controller.update(DT_S, 80.0, 4.0 + 4.0 * DT_S * k)
    controller.set_mode(Mode.AUTO)
    travel_mm = 4.0 + 4.0 * DT_S * 400
    out = controller.update(DT_S, 80.0, travel_mm)
    step_pct = 100.0 * DT_S / PAPER.tr_s
    assert out.setpoint_pct == pytest.approx(
        100.0 * (travel_mm - 4.0 * DT_S) / 20.0 + step_pct, abs=1e-9
    )
    # No integral carried over: the drive is P of one ramp step plus D braking the moving stem.
    velocity = 4.0 / 20.0  # of the range per s
    assert out.drive == pytest.approx(
        PAPER.kp * (step_pct / 100.0 - PAPER.td_s * velocity), rel=0.05
    )


def test_a_return_to_auto_while_the_stem_moves_leaves_no_offset_once_it_rests():
    """The end of an autotune: released while charging. Once the stem stands at the setpoint the
    drive is 0 again; an integral that had absorbed the derivative would hold -D for Ti's
    minutes."""
    slow = PAPER.replace(ti_s=5000.0)
    controller = PositionerController(slow, Mode.MANUAL)
    for k in range(400):
        controller.update(DT_S, None, 4.0 + 4.0 * DT_S * k)
    controller.set_mode(Mode.AUTO)
    for _ in range(
        400
    ):  # the stem stops where it was released (one sample on); the setpoint holds
        out = controller.update(DT_S, None, 4.0 + 4.0 * DT_S * 400)
    assert abs(out.error_pct) <= 0.05 + 1e-9  # inside the integral dead band: P alone remains
    assert out.drive == pytest.approx(slow.kp * out.error_pct / 100.0, abs=1e-5)  # D had left 0.13


def test_gain_change_is_bumpless():
    settings = PI.replace(td_s=0.0)
    controller = PositionerController(settings)
    controller.reset(4.0)
    before = controller.update(DT_S, 25.0, 4.0)  # e = 0.05: P alone would jump by (kp' - kp) e
    new = settings.replace(kp=2.0, ti_s=5.0)
    controller.set_settings(new)
    after = controller.update(DT_S, 25.0, 4.0)
    assert after.drive == pytest.approx(before.drive + new.kp * DT_S / new.ti_s * 0.05, abs=1e-12)


def test_gain_change_in_closed_loop_with_derivative_leaves_no_step_in_the_drive():
    plant = FirstOrderPlant(PAPER, 1.0, y=0.2)
    controller = PositionerController(PAPER)
    first, _ = run(controller, plant, 80.0, 1.0)  # on the ramp: error and stem velocity non-zero
    controller.set_settings(PAPER.replace(kp=3.0, ti_s=5.0, td_s=0.3))
    second, _ = run(controller, plant, 80.0, 0.01)
    jump = second[0].drive - first[-1].drive
    assert abs(first[-1].error_pct) > 1.0  # a gain step of 6.6 on this error would jump > 0.066
    assert abs(jump) < 2e-3


def test_settings_pushed_in_manual_on_a_moving_stem_leave_the_return_to_auto_at_rest():
    """The end of an autotune: the stem still moving in MANUAL, new settings (another range, gains
    and Td) pushed, then AUTO with no cycle between them. The first AUTO cycle holds (drive 0 at
    the stem), rather than inheriting the jump of D on the moving stem as an integral."""
    controller = PositionerController(PAPER, Mode.MANUAL)
    for k in range(200):  # 100 mm/s, as a fast actuator's charge
        controller.update(DT_S, None, 1.0 + 0.25 * k)
    stem_mm = 1.0 + 0.25 * 199
    tuned = PAPER.replace(kp=22.8, ti_s=45.9, td_s=0.0092, x1_mm=60.0, x2_mm=0.6)
    controller.set_settings(tuned)
    controller.set_mode(Mode.AUTO)
    out = controller.update(DT_S, None, stem_mm)
    assert out.setpoint_pct == pytest.approx(out.travel_pct, abs=1e-9)
    for _ in range(
        40
    ):  # 0.1 s at rest: D's filtered velocity dies out; no integral is left behind
        rest = controller.update(DT_S, None, stem_mm)
    assert abs(rest.drive) < 0.005, rest


def test_travel_range_change_keeps_the_setpoint_in_mm_and_the_drive():
    controller = PositionerController(PI)
    controller.reset(4.0)
    before = controller.update(DT_S, 25.0, 4.0)  # setpoint 5 mm
    controller.set_settings(PI.replace(x1_mm=20.0, x2_mm=-20.0, action='reverse'))
    after = controller.update(DT_S, None, 4.0)
    # 5 mm is 37.5 % of the way from 20 to -20 mm, CV 62.5 % in reverse; 4 mm is 40 %: e = -0.025.
    assert after.setpoint_pct == pytest.approx(62.5, abs=1e-9)
    assert after.drive == pytest.approx(before.drive + PI.kp * DT_S / PI.ti_s * -0.025, abs=1e-12)


def test_reverse_action_maps_cv_0_to_x2_and_100_to_x1():
    settings = PI.replace(action='reverse')
    plant = FirstOrderPlant(settings, 1.0, y=0.5)
    outputs, travel = run(PositionerController(settings), plant, 30.0, 6.0)
    assert travel[-1] == pytest.approx(0.7, abs=1e-3)
    assert outputs[0].drive > 0.0  # toward x2
    assert outputs[-1].travel_pct == pytest.approx(30.0, abs=0.1)


def test_x1_above_x2_still_drives_positive_toward_x2():
    settings = PI.replace(x1_mm=25.0, x2_mm=5.0)  # normal action: travel falls on charge
    plant = FirstOrderPlant(settings, 1.0, y=0.1)
    outputs, _ = run(PositionerController(settings), plant, 60.0, 6.0)
    assert outputs[0].drive > 0.0
    assert plant.travel_mm == pytest.approx(25.0 - 0.6 * 20.0, abs=2e-2)


@pytest.mark.parametrize(
    ('args', 'message'),
    [
        ((DT_S, 50.0, math.nan), r'travel_mm=nan is not finite'),
        ((DT_S, math.inf, 5.0), r'command_pct=inf is not finite'),
        ((math.nan, 50.0, 5.0), r'dt_s=nan is not finite'),
        ((0.0, 50.0, 5.0), r'dt_s=0.0 must be positive'),
        ((DT_S, 100.5, 5.0), r'command_pct=100.5 outside \[0, 100\]'),
    ],
)
def test_bad_inputs_are_rejected_and_leave_the_state_untouched(args, message):
    fed, clean = PositionerController(PAPER), PositionerController(PAPER)
    for controller in (fed, clean):
        controller.update(DT_S, 70.0, 5.0)
    with pytest.raises(ControllerInputError, match=message):
        fed.update(*args)
    assert fed.update(DT_S, 70.0, 5.1) == clean.update(DT_S, 70.0, 5.1)


def test_invalid_settings_change_is_refused_and_the_old_settings_stay():
    controller = PositionerController(PAPER)
    with pytest.raises(ControllerSettingsError, match=r'ti_s=-61.0'):
        controller.set_settings(PAPER.replace(ti_s=-61.0))
    assert controller.settings is PAPER


def test_derivative_acts_on_the_filtered_measurement_not_on_the_setpoint():
    with_d, without_d = (PositionerController(PI.replace(td_s=0.1)), PositionerController(PI))
    for controller in (with_d, without_d):
        controller.reset(10.0)
    kick = with_d.update(DT_S, 55.0, 10.0).drive - without_d.update(DT_S, 55.0, 10.0).drive
    assert kick == 0.0  # a setpoint step reaches P only
    # Measurement ramp of 2 mm/s: tf v' + v = 2 by backward Euler, v[k] = 2 (1 - (tf / (tf +
    # dt))^k).
    tf_s, span_mm = 0.1 / 10.0, 20.0
    differences = []
    for k in range(1, 41):
        travel_mm = 10.0 + 2.0 * DT_S * k
        differences.append(
            with_d.update(DT_S, 55.0, travel_mm).drive
            - without_d.update(DT_S, 55.0, travel_mm).drive
        )
    velocity = 2.0 * (1.0 - (tf_s / (tf_s + DT_S)) ** np.arange(1, 41))
    np.testing.assert_allclose(differences, -PI.kp * 0.1 * velocity / span_mm, atol=1e-12)
