"""`positioner demo` end to end on a fast preset: cell + recorder, autotune, steps, analysis of the bag."""
from __future__ import annotations

import json
import subprocess

import pytest

from positioner_lab.bag_analysis import analyze

pytestmark = pytest.mark.ros

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def test_demo_writes_bag_summary_and_plots_and_the_bag_agrees_with_the_live_autotune(tmp_path):
    output = tmp_path / 'demo_output'
    done = subprocess.run(['positioner', 'demo', '--actuator', 'AT63SR5 Air Torque', '-o', str(output)],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert 'T_up s' in done.stdout and 'aperiodic' in done.stdout
    summary = json.loads((output / 'summary.json').read_text())
    live, offline = summary['live'], summary['offline']
    for key in ('t_up_s', 't_down_s'):
        assert offline[key] == pytest.approx(live[key], rel=0.01), key  # same core, same samples
        assert live[key] == pytest.approx(summary['table2'][key], rel=0.05), key
    assert live['duration_s'] <= summary['fig21_duration_s']
    assert len(summary['steps']) == 9  # 8 staircase steps of 10 % (the first command is no step) + the large one
    for figure in summary['figures']:
        assert open(figure, 'rb').read(8) == PNG_SIGNATURE
    report = analyze(output / 'bag')  # the bag itself opens and holds the whole session
    assert report.counts['actuator/state'] > 400 * 10 and report.experiments[0].ok
