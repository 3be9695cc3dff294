"""The ten actuators of Table 1 with their Table 2 time constants and calibration
(data/presets.yaml)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from positioner_sim.errors import SimError
from positioner_sim.model import ActuatorParams, params_from_geometry

DATA_FILE = Path(__file__).with_name('data') / 'presets.yaml'
DEFAULT_PRESET = 'R1-400 Polna'
_TABLE1 = ('stroke_mm', 'diameter_mm', 'area_cm2', 'volume_dm3', 'supply_kpa', 'action')
_TABLE2 = ('t_up_s', 't_down_s')


@dataclass(frozen=True)
class PresetInfo:
    """One row of Table 1 (geometry, supply, action) with its Table 2 time constants."""

    name: str
    stroke_mm: float
    diameter_mm: float
    area_cm2: float
    volume_dm3: float
    supply_kpa: float
    action: str
    t_up_s: float
    t_down_s: float
    bench_kpa: tuple[float, float]
    """Not in the tables: the bench range chosen for the preset (Figs. 19 and 20 where given)."""


@functools.cache
def _presets() -> dict[str, tuple[PresetInfo, ActuatorParams]]:
    """All presets by lower-case name, parsed and validated once."""
    try:
        document = yaml.safe_load(DATA_FILE.read_text(encoding='utf-8'))
        entries = document['presets']
        presets = {}
        for entry in entries:
            presets[entry['name'].lower()] = _parse(entry)
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise SimError(f'{DATA_FILE}: malformed preset data ({err!r})') from err
    return presets


def _parse(entry: dict[str, Any]) -> tuple[PresetInfo, ActuatorParams]:
    name, table1, table2 = entry['name'], entry['table1'], entry['table2']
    overrides = {**entry.get('assumption', {}), **entry.get('calibration', {})}
    missing = [key for key in _TABLE1 if key not in table1] + [
        k for k in _TABLE2 if k not in table2
    ]
    if missing:
        raise SimError(f'{DATA_FILE}: preset {name!r} lacks {missing}')
    geometry = {key: table1[key] for key in _TABLE1 if key != 'diameter_mm'}
    params = params_from_geometry(name=name, **geometry, **overrides)
    info = PresetInfo(
        name=name,
        **{key: table1[key] for key in _TABLE1},
        **{key: float(table2[key]) for key in _TABLE2},
        bench_kpa=params.bench_kpa,
    )
    return info, params


def preset_names() -> tuple[str, ...]:
    """The actuator types of Table 1, in its order."""
    return tuple(info.name for info, _ in _presets().values())


def preset_table() -> tuple[PresetInfo, ...]:
    """Table 1 and Table 2 rows of all presets, in Table 1 order."""
    return tuple(info for info, _ in _presets().values())


def load_preset(name: str) -> ActuatorParams:
    """The calibrated parameters of a preset; the name is case-insensitive."""
    try:
        return _presets()[name.strip().lower()][1]
    except KeyError:
        raise SimError(f'unknown preset {name!r}; valid: {", ".join(preset_names())}') from None
