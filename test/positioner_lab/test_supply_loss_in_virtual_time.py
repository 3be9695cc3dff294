"""A supply lost at any moment of Algorithm 1 is named as such: the simulator core and the
identifier in virtual time, the supply cut in each step (and just after each charge began, when the
stem stops short of x2 or never moves: a stuck stem or a small range to the travel alone)."""

from __future__ import annotations

import pytest

from positioner_autotune.identification import (
    FailureReason,
    IdentificationConfig,
    IdentificationError,
    Identifier,
)
from positioner_lab.virtual import CONTROL_PERIOD_S, VirtualIo, run_identifier
from positioner_sim.model import ActuatorSim, Faults, Reading
from positioner_sim.presets import load_preset


def identify_cutting_the_supply(
    actuator: str, step: int, delay_s: float
) -> tuple[IdentificationError, float]:
    """Run Algorithm 1, cutting the supply ``delay_s`` after ``step`` began; the error and how long
    after the cut."""
    sim = ActuatorSim(load_preset(actuator))
    io = VirtualIo(sim)
    identifier = Identifier()
    cut_at_s = cut_s = None

    def advance() -> Reading:
        nonlocal cut_at_s, cut_s
        if identifier.step == step and cut_at_s is None:
            cut_at_s = sim.time_s + delay_s
        if cut_s is None and cut_at_s is not None and sim.time_s >= cut_at_s:
            sim.set_faults(Faults(supply_factor=0.0))
            cut_s = sim.time_s
        return io.advance(CONTROL_PERIOD_S)

    run_identifier(identifier, io, advance)
    assert identifier.error is not None, identifier.result
    return identifier.error, sim.time_s - cut_s


@pytest.mark.parametrize(
    ('actuator', 'step', 'delay_s', 'failing_step'),
    [
        ('AT63SR5 Air Torque', 2, 0.0, 3),
        ('AT63SR5 Air Torque', 3, 0.0, 3),
        (
            'AT63SR5 Air Torque',
            3,
            0.02,
            3,
        ),  # the pressure rose, then fell back, the stem never moved: no 'stuck stem'
        (
            'AT63SR5 Air Torque',
            3,
            0.05,
            3,
        ),  # the stem stops at once, 0.01 mm from x1: no 'range too small'
        ('AT63SR5 Air Torque', 5, 0.0, 7),
        ('AT63SR5 Air Torque', 7, 0.05, 7),  # the stem stops short of 65 %: no 'stuck stem'
        (
            'R1-400 Polna',
            3,
            0.1,
            3,
        ),  # below the spring bench, the stem never moves: no 'stuck stem'
    ],
)
def test_a_supply_cut_at_any_moment_fails_the_identification_as_supply_lost(
    actuator, step, delay_s, failing_step
):
    error, after_s = identify_cutting_the_supply(actuator, step, delay_s)
    assert error.reason is FailureReason.SUPPLY_LOST, error
    assert f'step {failing_step} ' in str(error)
    config = IdentificationConfig()
    assert (
        after_s <= config.quiet_s + config.supply_check_s + 0.1
    )  # never the 20 s motion_start_timeout_s
