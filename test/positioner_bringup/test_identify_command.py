"""``positioner identify``: Algorithm 1 on the simulator in virtual time, full or --quick."""

from __future__ import annotations

import json

import pytest

from positioner_bringup.cli import main


def identify(capsys, *options: str) -> dict:
    assert main(['identify', '--actuator', '37-9 Masoneilan', '--json', *options]) == 0
    return json.loads(capsys.readouterr().out)


def test_identify_quick_prints_the_keys_of_full_in_less_time(capsys):
    full, quick = identify(capsys), identify(capsys, '--quick')
    assert (
        list(quick)
        == list(full)
        == ['actuator', 'x1_mm', 'x2_mm', 't_up_s', 't_down_s', 'duration_s', 'step_durations_s']
    )
    assert quick['t_up_s'] == pytest.approx(full['t_up_s'], rel=0.03)
    assert quick['t_down_s'] == pytest.approx(full['t_down_s'], rel=0.03)
    assert quick['duration_s'] <= 0.6 * full['duration_s']
    assert quick['step_durations_s'][5:] == [0.0, 0.0] and min(full['step_durations_s'][1:]) > 0.0
