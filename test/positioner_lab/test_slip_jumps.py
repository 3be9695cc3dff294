"""Stick-slip of the presets: the slip jumps must fit inside criterion (d)'s band, as on the
paper's bench."""

from __future__ import annotations

import pytest

from positioner_lab.metrics import SS_ERROR_LIMIT_PCT
from positioner_lab.virtual import slip_jumps_pct
from positioner_sim.model import with_overrides
from positioner_sim.presets import load_preset, preset_names


@pytest.mark.parametrize('preset', preset_names())
def test_every_preset_sticks_and_slips_by_less_than_the_steady_state_band(preset):
    jumps = slip_jumps_pct(load_preset(preset))
    assert len(jumps) >= 5  # it does stick and slip while creeping
    assert (
        max(jumps) < 0.8 * SS_ERROR_LIMIT_PCT
    )  # Fig. 18: even 37-9's 10 % hysteresis is held to +-0.1 %


def test_a_larger_break_away_excess_gives_jumps_no_tuning_could_hold_in_the_band():
    params = load_preset('37-9 Masoneilan')
    healthy = max(slip_jumps_pct(params))
    sticky = slip_jumps_pct(with_overrides(params, stiction_ratio=1.2))
    assert min(sticky) > 2 * SS_ERROR_LIMIT_PCT > 2 * healthy
