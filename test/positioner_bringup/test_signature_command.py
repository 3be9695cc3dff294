"""`positioner signature --virtual`: the sweep on the simulator core, no ROS, and the plot."""

from __future__ import annotations

import json
import subprocess
import sys


def positioner(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'positioner_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_virtual_signature_prints_the_service_fields_and_draws_the_plot(tmp_path):
    """3271 Samson: band h = 2 % of x1..x2, bench at the stops 41.6-117.9 kPa (see
    test_signature.py)."""
    png = tmp_path / 'sig.png'
    done = positioner(
        'signature', '--virtual', '--actuator', '3271 Samson', '--json', '--plot', str(png)
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result['success'] and result['actuator'] == '3271 Samson'
    assert 1.8 < result['hysteresis_pct'] < 2.2
    assert (
        abs(result['bench_low_kpa'] - 41.6) < 0.8 and abs(result['bench_high_kpa'] - 117.9) < 0.8
    )
    assert result['absent_reason'] == ''
    assert png.read_bytes()[:4] == b'\x89PNG'


def test_an_impossible_actuator_fails_with_one_line():
    done = positioner(
        'signature',
        '--virtual',
        '--stroke-mm',
        '20',
        '--area-cm2',
        '100',
        '--volume-dm3',
        '0.2',
        '--supply-kpa',
        '140',
        '--bench-kpa',
        '100',
        '20',
    )
    assert done.returncode == 2
    assert done.stderr.startswith('positioner signature: ') and done.stderr.count('\n') == 1, (
        done.stderr
    )


def test_a_negative_ramp_is_refused_by_the_parser():
    done = positioner('signature', '--virtual', '--ramp-kpa-s', '-1')
    assert done.returncode == 2 and '--ramp-kpa-s' in done.stderr, done.stderr
