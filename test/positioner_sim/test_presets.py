"""The Table 1 presets: names, data as in the paper, provenance, plausible calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from positioner_sim.errors import SimError
from positioner_sim.presets import (
    DATA_FILE,
    DEFAULT_PRESET,
    load_preset,
    preset_names,
    preset_table,
)

TABLE_1 = [  # type, stroke mm, diameter mm, area cm2, volume dm3, supply kPa, action
    ('AT63SR5 Air Torque', 20.0, 63, 31.2, 0.063, 600, 'normal'),
    ('F79E003M Keystone', 20.0, 63, 31.2, 0.063, 600, 'normal'),
    ('3271 Samson', 15.0, 100, 80.0, 0.120, 600, 'normal'),
    ('37-9 Masoneilan', 12.7, 192, 290, 0.368, 140, 'normal'),
    ('R250 Polna', 20.0, 178, 250, 0.500, 240, 'reverse'),
    ('271 Samson', 15.0, 211, 350, 0.525, 140, 'normal'),
    ('R1-400 Polna', 20.0, 226, 400, 0.800, 400, 'reverse'),
    ('38-13 Masoneilan', 38.1, 320, 677, 2.581, 140, 'reverse'),
    ('37-13 Masoneilan', 38.1, 320, 677, 2.581, 200, 'normal'),
    ('R1000 Polna', 50.0, 357, 1000, 5.000, 400, 'reverse'),
]
TABLE_2 = [
    0.11,
    0.25,
    0.24,
    0.28,
    0.14,
    0.69,
    0.93,
    2.07,
    0.68,
    2.40,
    0.93,
    2.23,
    2.40,
    5.13,
    5.79,
    9.95,
    5.70,
    16.51,
    7.88,
    23.98,
]


def test_preset_names_are_table_1_first_column_in_order():
    assert preset_names() == tuple(row[0] for row in TABLE_1)
    assert DEFAULT_PRESET in preset_names()


def test_preset_table_holds_table_1_and_table_2_verbatim():
    table = preset_table()
    assert [
        (i.name, i.stroke_mm, i.diameter_mm, i.area_cm2, i.volume_dm3, i.supply_kpa, i.action)
        for i in table
    ] == TABLE_1
    assert [t for i in table for t in (i.t_up_s, i.t_down_s)] == TABLE_2


def test_presets_carry_table_1_geometry_into_the_parameters():
    for info in preset_table():
        params = load_preset(info.name)
        assert (
            params.stroke_mm,
            params.area_cm2,
            params.volume_dm3,
            params.supply_kpa,
            params.action,
            params.bench_kpa,
        ) == (
            info.stroke_mm,
            info.area_cm2,
            info.volume_dm3,
            info.supply_kpa,
            info.action,
            info.bench_kpa,
        )
        # Table 1's volume is the swept volume A x stroke.
        np.testing.assert_allclose(
            info.area_cm2 * info.stroke_mm / 1e4, info.volume_dm3, rtol=0.02
        )


def test_bench_ranges_of_figs_19_and_20():
    assert load_preset('37-13 masoneilan').bench_kpa == (20.0, 100.0)
    assert load_preset('R1-400 Polna').bench_kpa == (80.0, 240.0)
    assert load_preset('37-9 Masoneilan').hysteresis == 0.10


def test_load_preset_ignores_case_and_lists_valid_names_when_unknown():
    assert load_preset('r1000 POLNA').name == 'R1000 Polna'
    with pytest.raises(
        SimError, match=r"unknown preset 'R2D2'; valid: AT63SR5 Air Torque, .*R1000"
    ):
        load_preset('R2D2')


def test_calibration_is_physically_plausible():
    for name in preset_names():
        p = load_preset(name)
        for c in (p.charge_conductance_dm3_s_bar, p.discharge_conductance_dm3_s_bar):
            assert 0.05 <= c <= 5.0, (name, c)
        assert 0.2 <= p.charge_critical_ratio <= 0.5 and 0.2 <= p.discharge_critical_ratio <= 0.5
        assert p.bench_kpa[1] < p.supply_kpa
        assert 0 < p.stop_discharged_mm < p.stop_charged_mm < p.stroke_mm


def test_every_number_in_the_data_file_says_where_it_comes_from():
    entries = yaml.safe_load(DATA_FILE.read_text(encoding='utf-8'))['presets']
    for entry in entries:
        assert set(entry) <= {'name', 'table1', 'table2', 'assumption', 'calibration'}
        assert set(entry['calibration']) == {
            'charge_conductance_dm3_s_bar',
            'discharge_conductance_dm3_s_bar',
        }
        assert all(math.isfinite(v) for v in entry['calibration'].values())
    # The stops differ per assembly: nothing downstream may assume 0..stroke or a common ratio.
    ratios = {load_preset(n).stop_charged_mm / load_preset(n).stroke_mm for n in preset_names()}
    assert len(ratios) > 3
