"""``positioner presets``: the Table 1 presets as a table or JSON."""

from __future__ import annotations

import json

from positioner_bringup.cli import main
from positioner_sim.presets import preset_names


def test_presets_json_lists_all_ten_with_table_data(capsys):
    assert main(['presets', '--json']) == 0
    document = json.loads(capsys.readouterr().out)
    assert document['default'] == 'R1-400 Polna'
    assert tuple(p['name'] for p in document['presets']) == preset_names()
    r1000 = document['presets'][-1]
    assert (
        r1000['area_cm2'],
        r1000['supply_kpa'],
        r1000['action'],
        r1000['t_up_s'],
        r1000['t_down_s'],
        r1000['bench_kpa'],
    ) == (1000, 400, 'reverse', 7.88, 23.98, [80.0, 240.0])


def test_presets_table_marks_the_default(capsys):
    assert main(['presets']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 + 10 + 1
    assert lines[2 + preset_names().index('R1-400 Polna')].startswith('* R1-400 Polna')
