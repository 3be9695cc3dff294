"""The batch closed loop against the scalar cores it vectorises: same equations, same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from positioner_controller.errors import ControllerInputError
from positioner_controller.pid import PidBatch, PidSettings, PositionerController
from positioner_lab.closed_loop import Loop, Programme, run_closed_loop, search_substep_s
from positioner_lab.errors import ClosedLoopError
from positioner_lab.virtual import CONTROL_PERIOD_S
from positioner_sim.model import DEFAULT_SUBSTEP_S, ActuatorSim
from positioner_sim.presets import load_preset

AT63 = load_preset('AT63SR5 Air Torque')
AT63_SETTINGS = PidSettings(kp=18.0, ti_s=14.0, td_s=0.008, tr_s=0.2, x1_mm=19.4, x2_mm=0.6)
SHORT = Programme((0.3, 0.5, 0.4), (0.8, 1.0, 1.0))


def varied_settings() -> list[PidSettings]:
    """Direct and reverse action, x1 above and below x2, with and without ramp, derivative, dead
    band."""
    return [
        PidSettings(
            kp=5.0, ti_s=1.0, td_s=0.0, tr_s=0.0, x1_mm=0.0, x2_mm=20.0, integral_deadband=0.0
        ),
        PidSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2, x1_mm=0.0, x2_mm=20.0),
        PidSettings(
            kp=40.0, ti_s=0.5, td_s=0.02, tr_s=0.5, x1_mm=25.0, x2_mm=5.0, action='reverse'
        ),
        PidSettings(
            kp=2.0,
            ti_s=3.0,
            td_s=0.3,
            tr_s=2.0,
            x1_mm=-3.0,
            x2_mm=12.0,
            action='reverse',
            derivative_filter_n=4.0,
            integral_deadband=0.01,
        ),
    ]


def test_pid_batch_gives_the_scalar_controllers_drives_cycle_by_cycle():
    settings = varied_settings()
    rng = np.random.default_rng(3)
    travel = (
        np.cumsum(rng.normal(0.0, 0.2, (2000, len(settings))), axis=0) + 8.0
    )  # saturates now and then
    command = np.where(np.arange(2000)[:, None] % 700 < 350, 0.8, 0.25) * np.ones(len(settings))
    scalars = [PositionerController(s) for s in settings]
    for controller, start_mm in zip(scalars, travel[0]):
        controller.reset(start_mm)
    batch = PidBatch(settings, travel[0])
    for k in range(1, 2000):
        drives = batch.update(CONTROL_PERIOD_S, command[k], travel[k])
        outputs = [
            c.update(CONTROL_PERIOD_S, 100.0 * command[k, i], travel[k, i])
            for i, c in enumerate(scalars)
        ]
        np.testing.assert_allclose(drives, [out.drive for out in outputs], rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(
            100.0 * batch.setpoint, [out.setpoint_pct for out in outputs], atol=1e-12
        )
        np.testing.assert_allclose(
            100.0 * batch.travel_cv(travel[k]), [out.travel_pct for out in outputs], atol=1e-12
        )
    assert np.abs(drives).max() <= 1.0


def test_pid_batch_refuses_a_travel_that_is_not_finite():
    batch = PidBatch(varied_settings()[:2], np.array([1.0, 2.0]))
    with pytest.raises(ControllerInputError, match=r'controllers \[1\] not finite: \[nan\]'):
        batch.update(CONTROL_PERIOD_S, 0.5, np.array([1.0, np.nan]))


def scalar_loop(settings: PidSettings, programme: Programme) -> np.ndarray:
    """The same loop with the scalar cores, as a node pair would run it: travel in % after each
    period."""
    sim = ActuatorSim(AT63, noise=False)
    controller = PositionerController(settings)
    controller.reset(sim.read().travel_mm)
    travel = []
    for level, hold_s in zip(programme.levels, programme.hold_s):
        for _ in range(round(hold_s / CONTROL_PERIOD_S)):
            sim.set_drive(
                controller.update(CONTROL_PERIOD_S, 100.0 * level, sim.read().travel_mm).drive
            )
            travel_mm = sim.advance(CONTROL_PERIOD_S).travel_mm
            travel.append(100.0 * settings.travel_cv(travel_mm))
    return np.array(travel)


def test_batch_closed_loop_reproduces_the_scalar_cores_in_a_loop():
    result = run_closed_loop([Loop(AT63, AT63_SETTINGS)], SHORT, noise=False, traces=True)
    np.testing.assert_allclose(result.travel_pct[0], scalar_loop(AT63_SETTINGS, SHORT), atol=1e-9)
    assert (
        result.t_s[0] == pytest.approx(CONTROL_PERIOD_S)
        and result.t_s.size == result.travel_pct.shape[1]
    )


def test_loops_in_one_batch_do_not_influence_each_other():
    other = AT63_SETTINGS.replace(kp=3.0, tr_s=0.0)
    alone = run_closed_loop([Loop(AT63, AT63_SETTINGS)], SHORT, noise=False, traces=True)
    mixed = run_closed_loop(
        [Loop(AT63, AT63_SETTINGS), Loop(AT63, other), Loop(AT63, AT63_SETTINGS)],
        SHORT,
        noise=False,
        traces=True,
    )
    # The same loop in a batch of three and alone: numpy may take other SIMD paths for arrays of
    # other lengths, which can differ in the last bits on some CPUs; any coupling between the loops
    # would show at the scale of the third check (0.5 %), far above 1e-9 %.
    np.testing.assert_allclose(mixed.travel_pct[0], alone.travel_pct[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(mixed.travel_pct[2], alone.travel_pct[0], rtol=0, atol=1e-9)
    assert np.abs(mixed.travel_pct[1] - alone.travel_pct[0]).max() > 0.5


def test_recorded_blocks_are_means_of_the_control_periods():
    fine = run_closed_loop([Loop(AT63, AT63_SETTINGS)], SHORT, noise=False, traces=True)
    coarse = run_closed_loop(
        [Loop(AT63, AT63_SETTINGS)], SHORT, noise=False, traces=True, record_every=4
    )
    np.testing.assert_allclose(
        coarse.travel_pct[0], fine.travel_pct[0].reshape(-1, 4).mean(axis=1), atol=1e-9
    )
    np.testing.assert_allclose(coarse.t_s, fine.t_s.reshape(-1, 4).mean(axis=1), atol=1e-12)


def test_every_step_is_measured_and_a_tuned_loop_settles_without_overshoot():
    result = run_closed_loop([Loop(AT63, AT63_SETTINGS)], SHORT, noise=False)
    assert [(s.from_pct, s.to_pct) for s in result.steps] == [(30.0, 50.0), (50.0, 40.0)]
    for step, settle_wide_s in zip(result.steps, result.settle_wide_s[0]):
        assert (
            step.aperiodic[0] and step.overshoot_pct[0] < 0.1 and abs(step.ss_error_pct[0]) < 0.2
        )
        assert 0.0 < settle_wide_s < 0.15  # into +-0.5 %; T_up is 0.11 s


def test_search_substep_leaves_the_step_figures_as_at_the_default_substep():
    params = load_preset('R1-400 Polna')
    substep_s = search_substep_s(params)
    assert DEFAULT_SUBSTEP_S < substep_s < CONTROL_PERIOD_S
    settings = PidSettings(kp=40.0, ti_s=300.0, td_s=0.01, tr_s=4.0, x1_mm=0.6, x2_mm=19.2)
    programme = Programme((0.2, 0.3, 0.9), (4.0, 2.5, 6.0))
    default, coarse = (
        run_closed_loop([Loop(params, settings)], programme, noise=False, substep_s=h, traces=True)
        for h in (DEFAULT_SUBSTEP_S, substep_s)
    )
    assert np.abs(coarse.travel_pct - default.travel_pct).max() < 0.2
    for a, b in zip(default.steps, coarse.steps):
        np.testing.assert_allclose(b.t63_s, a.t63_s, rtol=0.02)
        np.testing.assert_allclose(b.ss_error_pct, a.ss_error_pct, atol=0.03)


@pytest.mark.parametrize(
    ('programme', 'match'),
    [
        (Programme((0.1,), (1.0,)), 'need as many, at least 2'),
        (Programme((0.1, 1.2), (1.0, 1.0)), r'level 1.2 outside \[0, 1\]'),
        (Programme((0.1, 0.2), (1.0, 0.005)), r'hold 0.005 s must exceed 3 control periods'),
        (Programme((0.1, 0.1), (1.0, 1.0)), r'levels 0.1 -> 0.1 are no step'),
    ],
)
def test_a_programme_that_cannot_run_is_refused_with_its_values(programme, match):
    with pytest.raises(ClosedLoopError, match=match):
        run_closed_loop([Loop(AT63, AT63_SETTINGS)], programme)
