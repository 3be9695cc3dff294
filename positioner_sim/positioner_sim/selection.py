"""Choosing the simulated actuator: a Table 1 preset, or geometry given by the user.

The node parameters and the command-line options name the same things (``stroke_mm`` /
``--stroke-mm``), so both go through :func:`select_actuator` and can never disagree.
"""

from __future__ import annotations

from positioner_sim.model import ActuatorParams, SimError, params_from_geometry
from positioner_sim.presets import DEFAULT_PRESET, load_preset

# Geometry a user may give instead of a preset; the first four are required together.
REQUIRED_GEOMETRY = ('stroke_mm', 'area_cm2', 'volume_dm3', 'supply_kpa')
OPTIONAL_GEOMETRY = ('bench_kpa', 'action')


def select_actuator(preset: str | None = None, **geometry) -> ActuatorParams:
    """The preset named, or an actuator built from ``geometry`` (values of None count as not
    given).

    With neither, the default preset. Both at once, or incomplete geometry, is a :class:`SimError`.
    """
    unknown = sorted(set(geometry) - set(REQUIRED_GEOMETRY) - set(OPTIONAL_GEOMETRY))
    if unknown:
        raise SimError(f"unknown actuator option(s) {', '.join(unknown)}")
    given = {key: value for key, value in geometry.items() if value is not None}
    if not given:
        return load_preset(preset or DEFAULT_PRESET)
    if preset:
        raise SimError(
            f"give either a preset ({preset!r}) or geometry ({', '.join(sorted(given))}), not both"
        )
    missing = [key for key in REQUIRED_GEOMETRY if key not in given]
    if missing:
        raise SimError(f"an actuator given by geometry needs {', '.join(missing)} too")
    params = params_from_geometry(name='custom', **given)
    params.validate()
    return params


def node_parameters(preset: str | None = None, **geometry) -> dict[str, object]:
    """The same choice as actuator_sim node parameters, checked first (:class:`SimError`) so errors
    come early."""
    select_actuator(preset, **geometry)
    given = {key: value for key, value in geometry.items() if value is not None}
    if not given:
        return {'actuator': preset} if preset else {}
    return {
        'actuator': '',
        **{
            key: list(value) if isinstance(value, tuple) else value for key, value in given.items()
        },
    }
