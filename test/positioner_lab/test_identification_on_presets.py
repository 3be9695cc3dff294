"""Algorithm 1 (the autotune core) on every Table 1 preset of the simulator, in virtual time."""

from __future__ import annotations

import pytest

from positioner_lab.reference import GEOMETRY_ACTUATORS, fig21_tuning_time_s
from positioner_lab.virtual import identify_actuator
from positioner_sim.model import params_from_geometry
from positioner_sim.presets import load_preset, preset_table

PRESETS = {info.name: info for info in preset_table()}
SEEDS = (1, 2, 3)


@pytest.fixture(scope='module')
def noise_free():
    return {name: identify_actuator(load_preset(name), noise=False) for name in PRESETS}


@pytest.fixture(scope='module')
def full_with_noise():
    """``full_with_noise(name, seed)``: full Algorithm 1 on ``actuator(name)`` with sensor noise,
    run once for the module (the noise test and the quick method's test both take it)."""
    results = {}

    def identified(name: str, seed: int):
        if (name, seed) not in results:
            results[name, seed] = identify_actuator(actuator(name), seed=seed)
        return results[name, seed]

    return identified


@pytest.mark.parametrize('name', PRESETS)
def test_noise_free_time_constants_match_table_2_within_5_pct(noise_free, name):
    result, table = noise_free[name], PRESETS[name]
    assert result.t_up_s == pytest.approx(table.t_up_s, rel=0.05)
    assert result.t_down_s == pytest.approx(table.t_down_s, rel=0.05)
    assert result.t_down_s / result.t_up_s >= 1.0  # Rule 6


@pytest.mark.parametrize('name', PRESETS)
def test_time_constants_with_sensor_noise_stay_within_3_pct_of_the_noise_free_ones(
    noise_free, name, full_with_noise
):
    for seed in SEEDS:
        noisy = full_with_noise(name, seed)
        assert noisy.t_up_s == pytest.approx(noise_free[name].t_up_s, rel=0.03), seed
        assert noisy.t_down_s == pytest.approx(noise_free[name].t_down_s, rel=0.03), seed
        assert noisy.x1_mm == pytest.approx(noise_free[name].x1_mm, abs=0.1)
        assert noisy.x2_mm == pytest.approx(noise_free[name].x2_mm, abs=0.1)


@pytest.mark.parametrize('name', PRESETS)
def test_autotune_takes_no_longer_than_the_fig_21_line(noise_free, name):
    assert noise_free[name].duration_s <= fig21_tuning_time_s(PRESETS[name].volume_dm3)


def actuator(name: str):
    """A Table 1 preset or a geometry actuator of the tests, by name."""
    return (
        params_from_geometry(name=name, **GEOMETRY_ACTUATORS[name])
        if name in GEOMETRY_ACTUATORS
        else load_preset(name)
    )


@pytest.mark.parametrize('name', [*PRESETS, *GEOMETRY_ACTUATORS])
def test_quick_time_constants_stay_within_3_pct_of_full_algorithm_1_and_it_takes_less_time(
    name, full_with_noise
):
    for seed in SEEDS:
        full = full_with_noise(name, seed)
        quick = identify_actuator(actuator(name), seed=seed, method='quick')
        assert quick.method == 'quick'
        assert quick.t_up_s == pytest.approx(full.t_up_s, rel=0.03), seed
        assert quick.t_down_s == pytest.approx(full.t_down_s, rel=0.03), seed
        assert (quick.x1_mm, quick.x2_mm) == pytest.approx((full.x1_mm, full.x2_mm), abs=0.1)
        assert quick.duration_s <= (0.6 if full.t_down_s >= 1.0 else 0.5) * full.duration_s, seed
