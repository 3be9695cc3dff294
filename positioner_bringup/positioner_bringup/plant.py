"""A plant: many cells, each a namespace with its actuator. Which cells, from a count or a plant
file.

A plant file is YAML, one entry per cell: its namespace, then a Table 1 preset by name, or a
mapping with ``actuator`` (a preset) or the geometry, and optionally the noise ``seed`` (an
example: docs/usage.md, "A plant"). Every entry is checked (the namespace, the actuator) before any
node starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import yaml

from positioner_bringup.cell import namespace_path
from positioner_bringup.errors import CellError, PlantError
from positioner_sim.model import SimError
from positioner_sim.selection import OPTIONAL_GEOMETRY, REQUIRED_GEOMETRY, node_parameters

#: What a plant file's cell may set besides its actuator.
CELL_OPTIONS = ('seed',)


def default_namespace(index: int) -> str:
    """The k-th cell's namespace, from 1: ``valve_01``, ``valve_02``, ..."""
    return f'valve_{index:02d}'


def cells_from_count(count: int, actuators: Sequence[str] = ()) -> dict[str, dict[str, object]]:
    """``count`` cells ``valve_01``.., the preset names ``actuators`` cycled over them (default
    preset if none)."""
    if count < 1:
        raise PlantError(f'a plant has at least one cell, got {count}')
    return {
        default_namespace(k + 1): _checked(
            default_namespace(k + 1),
            {'actuator': actuators[k % len(actuators)]} if actuators else {},
        )
        for k in range(count)
    }


def cells_from_file(path: Path) -> dict[str, dict[str, object]]:
    """The cells of a plant file (see the module docstring)."""
    try:
        entries = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise PlantError(f'cannot read the plant file {str(path)!r}: {err}') from err
    if not isinstance(entries, dict) or not entries:
        raise PlantError(
            f'plant file {str(path)!r}: expected a mapping of namespaces to actuators'
        )
    cells = {}
    for namespace, entry in entries.items():
        spec = {'actuator': entry} if isinstance(entry, str) else entry
        if not isinstance(spec, dict):
            raise PlantError(
                f'cell {namespace!r}: expected a preset name or a mapping, got {entry!r}'
            )
        cells[str(namespace)] = _checked(str(namespace), spec)
    if len({namespace_path(ns) for ns in cells}) != len(cells):
        raise PlantError(f'plant file {str(path)!r}: a namespace is given twice')
    return cells


def _as_float(value: object) -> object:
    """YAML's ``25`` as the node's double parameters take it (an integer would not match their
    type)."""
    if isinstance(value, list):
        return tuple(_as_float(v) for v in value)
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


def _checked(namespace: str, spec: dict[str, object]) -> dict[str, object]:
    """The cell's actuator_sim parameters; PlantError naming the cell for a bad namespace or
    actuator."""
    known = ('actuator', *REQUIRED_GEOMETRY, *OPTIONAL_GEOMETRY, *CELL_OPTIONS)
    unknown = sorted(set(spec) - set(known))
    try:
        namespace_path(namespace)
        if unknown:
            raise SimError(f"unknown key(s) {', '.join(unknown)} (known: {', '.join(known)})")
        geometry = {
            key: _as_float(value)
            for key, value in spec.items()
            if key in REQUIRED_GEOMETRY + OPTIONAL_GEOMETRY
        }
        parameters = node_parameters(spec.get('actuator'), **geometry)
    except (CellError, SimError, TypeError) as err:
        raise PlantError(f'cell {namespace!r}: {err}') from err
    if 'seed' in spec:
        seed = spec['seed']
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**31:
            raise PlantError(
                f'cell {namespace!r}: seed must be an integer in [0, 2^31), got {seed!r}'
            )
        parameters['seed'] = seed
    return parameters
