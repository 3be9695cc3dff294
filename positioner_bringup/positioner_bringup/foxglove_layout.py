"""The Foxglove layout of one valve: what a controls engineer looks at, live (``positioner
foxglove``) or in a bag of the cell (the same topic names).

Built with the SDK's own layout types (``foxglove.layouts``), so the app reads what the SDK writes.
Left, the loop: travel against set point and command (the status, % of x1..x2), the 400 Hz stem
travel, the drive the controller sends and the one applied, the chamber and supply pressures.
Right, the alarms (the status's ALARM bits), the diagnostics of the cell's nodes, the autotune's
diagnostics (its step while it runs), and the autotune and signature service calls (served with
``--allow-writes`` only). The file is positioner's own: it carries
:func:`positioner_runtime.files.embedded_marker` as a layout variable, JSON having no comments.
"""

from __future__ import annotations

from pathlib import Path

import foxglove.layouts as fl
from ament_index_python.packages import get_package_share_directory

from positioner_runtime.files import embedded_marker, write_owned
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    SIGNATURE_SERVICE,
    STATE_TOPIC,
    STATUS_TOPIC,
)

__all__ = ['LAYOUT_KIND', 'cell_layout', 'layout_json', 'shipped_layout', 'write_layout']

#: The kind in the layout file's marker (positioner_runtime.files).
LAYOUT_KIND = 'foxglove layout'
#: The layout variable that holds the marker.
MARKER_VARIABLE = 'written_by_positioner'
#: The layout of a cell at the root namespace, as installed (share/positioner_bringup/foxglove).
SHIPPED_LAYOUT = 'foxglove/cell_layout.json'
#: The plots' window: about 60 s of a step test or a ramp.
WINDOW_S = 60.0


def _name(namespace: str, relative: str) -> str:
    """``relative`` (a names.py name) resolved in ``namespace``, as the cell's nodes resolve it."""
    if relative.startswith('/'):
        return relative
    return f"{('/' + namespace.strip('/')).rstrip('/')}/{relative}"


def _plot(title: str, unit: str, *series: tuple[str, str]) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=path, label=label) for path, label in series],
            y_axis_label=unit,
            show_legend=True,
            time_window_mode='sliding',
            following_view_width=WINDOW_S,
            is_synced=True,
        ),
    )


def _split(direction: str, *items: tuple[float, object]) -> fl.SplitContainer:
    return fl.SplitContainer(
        direction=direction,
        items=[fl.SplitItem(proportion=share, content=content) for share, content in items],
    )


def cell_layout(namespace: str = '') -> fl.Layout:
    """The layout of the cell in ``namespace`` ('' = the root)."""
    state = _name(namespace, STATE_TOPIC)
    status = _name(namespace, STATUS_TOPIC)
    autotune_node = _name(namespace, AUTOTUNE_NODE)
    loop = _split(
        'column',
        (
            2,
            _plot(
                'Travel vs set point and command',
                '% of x1..x2',
                (f'{status}.command_pct', 'command'),
                (f'{status}.setpoint_pct', 'set point'),
                (f'{status}.travel_pct', 'travel'),
            ),
        ),
        (1, _plot('Stem travel (400 Hz)', 'mm', (f'{state}.travel_mm', 'travel'))),
        (
            1,
            _plot(
                'Drive',
                '-1 discharge .. +1 charge',
                (f'{_name(namespace, DRIVE_TOPIC)}.data', 'controller'),
                (f'{state}.drive', 'applied'),
            ),
        ),
        (
            1,
            _plot(
                'Pressures',
                'kPa gauge',
                (f'{state}.chamber_pressure_kpa', 'chamber'),
                (f'{state}.supply_pressure_kpa', 'supply'),
            ),
        ),
    )
    alarms = fl.IndicatorPanel(
        title='Alarms',
        config=fl.IndicatorConfig(
            path=f'{status}.alarms',
            style='background',
            rules=[fl.IndicatorRule(operator='=', raw_value='0', color='#2e7d32', label='OK')],
            fallback_color='#c62828',
            fallback_label='ALARM (see the diagnostics)',
        ),
    )
    watch = _split(
        'column',
        (0.4, alarms),
        (
            2,
            fl.DiagnosticsSummaryPanel(
                title='Diagnostics',
                config=fl.DiagnosticsSummaryConfig(
                    topic_to_render=DIAGNOSTICS_TOPIC,
                    hardware_id_filter=('/' + namespace.strip('/'))
                    if namespace.strip('/')
                    else None,
                    sort_by_level=True,
                ),
            ),
        ),
        (
            1.5,
            fl.DiagnosticsDetailPanel(
                title='Autotune progress',
                config=fl.DiagnosticsDetailConfig(
                    topic_to_render=DIAGNOSTICS_TOPIC,
                    selected_hardware_id=autotune_node,
                    selected_name=f'{autotune_node}: autotune',
                ),
            ),
        ),
        (
            1,
            _split(
                'row',
                *(
                    (
                        1,
                        fl.ServiceCallPanel(
                            title=f'Run {service}',
                            config=fl.ServiceCallConfig(
                                service_name=_name(namespace, service),
                                request_payload=payload,
                                button_text=f'Run {service}',
                                timeout_seconds=300,
                            ),
                        ),
                    )
                    for service, payload in (
                        (AUTOTUNE, '{"apply": true, "basis": "", "method": ""}'),
                        (SIGNATURE_SERVICE, '{"ramp_kpa_s": 0, "area_cm2": 0}'),
                    )
                ),
            ),
        ),
        (
            1,
            fl.RawMessagesPanel(
                title='Controller status',
                config=fl.RawMessagesConfig(topic_path=status, expansion='all'),
            ),
        ),
    )
    return fl.Layout(
        content=_split('row', (3, loop), (2, watch)),
        variables={MARKER_VARIABLE: embedded_marker(LAYOUT_KIND)},
    )


def layout_json(namespace: str = '') -> str:
    """The layout's JSON as the SDK writes it, the marker's hash not yet filled in."""
    return cell_layout(namespace).to_json()


def write_layout(path: str | Path, namespace: str = '', *, force: bool = False) -> None:
    """Write the layout at ``path``: a new file, or one positioner wrote (FileError otherwise,
    NotOursError for a file of someone else's that ``force`` may replace)."""
    write_owned(path, layout_json(namespace), LAYOUT_KIND, force=force)


def shipped_layout() -> Path:
    """The installed layout of a cell at the root namespace."""
    return Path(get_package_share_directory('positioner_bringup')) / SHIPPED_LAYOUT
