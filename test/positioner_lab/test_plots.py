"""The figures of a virtual-time session are PNGs of the intended size, drawn in the intended
colours."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from positioner_autotune.rules import TunedSettings
from positioner_lab.bag_analysis import analyze_recording, find_experiments
from positioner_lab.errors import BagAnalysisError
from positioner_lab.session import simulate_session
from positioner_lab.plots import (
    DPI,
    plot_normalised_responses,
    plot_static,
    plot_time_series,
    write_figures,
)
from positioner_sim.model import Faults
from positioner_sim.presets import load_preset

ACTUATOR = load_preset('AT63SR5 Air Torque')
SETTINGS = TunedSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=0.0)
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def session():
    sweep = [(float(c), 0.15) for c in range(50, 76)] + [
        (float(c), 0.15) for c in range(74, 44, -1)
    ]
    return simulate_session(ACTUATOR, [(50.0, 1.5), (60.0, 1.5)] + sweep, settings=SETTINGS)


def pixels(png: Path, size_in: tuple[float, float]) -> np.ndarray:
    """The image as RGB rows, after checking it is a PNG of ``size_in`` inches at DPI."""
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    with Image.open(png) as image:
        assert image.format == 'PNG' and image.size == (
            round(size_in[0] * DPI),
            round(size_in[1] * DPI),
        )
        return np.asarray(image.convert('RGB')).astype(int)


def share_of(rgb: np.ndarray, colour: tuple[int, int, int]) -> float:
    """Fraction of the pixels within a small distance of ``colour``."""
    return float(np.mean(np.abs(rgb - np.array(colour)).sum(axis=2) < 60))


GREEN, RED, BLUE, ORANGE = (
    (0, 128, 0),
    (255, 0, 0),
    (31, 119, 180),
    (255, 127, 14),
)  # SP, PV, tab:blue, tab:orange


def test_the_time_series_draws_setpoint_green_and_travel_red(session, tmp_path):
    rgb = pixels(
        plot_time_series(
            session.recording, analyze_recording(session.recording), tmp_path / 'series.png'
        ),
        (10, 4.5),
    )
    assert share_of(rgb, GREEN) > 0.0005 and share_of(rgb, RED) > 0.002
    assert (tmp_path / 'series.png').stat().st_size > 20_000


def test_the_time_series_of_a_recording_without_status_draws_the_travel(session, tmp_path):
    rec = dataclasses.replace(session.recording, status=session.recording.status.select(slice(0)))
    rgb = pixels(plot_time_series(rec, analyze_recording(rec), tmp_path / 'travel.png'), (10, 4.5))
    assert share_of(rgb, RED) > 0.002 and share_of(rgb, GREEN) == 0.0


def test_the_normalised_responses_draw_charge_and_discharge(session, tmp_path):
    (experiment,) = find_experiments(session.recording)
    rgb = pixels(
        plot_normalised_responses(session.recording, experiment, tmp_path / 'responses.png'),
        (8, 4.5),
    )
    assert (
        share_of(rgb, BLUE) > 0.002 and share_of(rgb, (214, 39, 40)) > 0.002
    )  # tab:blue, tab:red


def test_the_static_characteristic_draws_both_branches(session, tmp_path):
    rgb = pixels(
        plot_static(
            session.recording, analyze_recording(session.recording), tmp_path / 'static.png'
        ),
        (7, 7),
    )
    assert share_of(rgb, BLUE) > 0.002 and share_of(rgb, ORANGE) > 0.002


def test_figures_that_the_recording_cannot_give_raise_a_clear_error(session, tmp_path):
    steps_only = simulate_session(
        ACTUATOR, [(50.0, 0.5), (60.0, 0.5)], settings=SETTINGS
    ).recording
    with pytest.raises(BagAnalysisError, match='no sweep of the command up and down'):
        plot_static(steps_only, analyze_recording(steps_only), tmp_path / 'static.png')
    failed = simulate_session(ACTUATOR, faults=Faults(supply_factor=0.0)).recording
    with pytest.raises(BagAnalysisError, match=r'failed \(supply_lost\)'):
        plot_normalised_responses(failed, find_experiments(failed)[0], tmp_path / 'responses.png')
    assert not list(tmp_path.iterdir())


def test_write_figures_puts_the_others_beside_the_main_one(session, tmp_path):
    report = analyze_recording(session.recording)
    paths = write_figures(session.recording, report, tmp_path / 'cell.png')
    assert paths == [
        tmp_path / 'cell.png',
        tmp_path / 'cell_responses.png',
        tmp_path / 'cell_static.png',
    ]
    assert all(path.read_bytes()[:8] == PNG_SIGNATURE for path in paths)
