"""The frozen-sensor rule that the identifier and the controller's diagnostics share."""

from __future__ import annotations

import numpy as np

from positioner_runtime.travel_sensor import FROZEN_MIN_READINGS, IdenticalRun, shows_noise


def run_of(times_s) -> IdenticalRun:
    run = IdenticalRun()
    run.update(5.0, -0.01)  # another value first: the run starts at times_s[0]
    for t_s in times_s:
        run.update(7.0, t_s)
    return run


def test_a_run_is_frozen_once_it_lasted_the_window_with_enough_readings():
    run = run_of(np.arange(FROZEN_MIN_READINGS) * 0.01)  # 40 readings over 0.39 s
    assert run.value == 7.0 and run.readings == FROZEN_MIN_READINGS
    assert not run.frozen(0.2, window_s=0.25)
    assert run.frozen(0.39, window_s=0.25)


def test_a_few_identical_readings_over_the_window_are_not_frozen():
    """A lossy link delivers a handful of readings in the window; a quiet sensor's few may
    agree."""
    run = run_of([0.0, 0.1, 0.2, 0.3, 0.4])
    assert run.lasted_s(0.4) == 0.4 and not run.frozen(0.4, window_s=0.25)


def test_a_new_value_starts_a_new_run():
    run = run_of([0.0, 0.1])
    run.update(7.5, 0.2)
    assert (run.value, run.start_s, run.readings) == (7.5, 0.2, 1)
    run.update(float('nan'), 0.3)
    run.update(float('nan'), 0.4)  # NaN never equals itself: no run of NaN readings
    assert run.readings == 1


def test_noise_is_three_levels_or_more_with_most_readings_differing():
    assert shows_noise(np.array([1.0, 1.1, 1.0, 1.2, 1.1, 1.0]))
    assert not shows_noise(
        np.array([1.0, 1.0, 1.0, 1.1, 1.1, 1.1])
    )  # mostly equal neighbours: a step
    assert not shows_noise(np.array([1.0, 1.1, 1.0, 1.1]))  # two levels: quantisation flicker
