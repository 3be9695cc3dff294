"""The fail position of every Table 1 preset, reached by the fail action itself, on the
controller's CV scale.

Each actuator, noise-free, is charged to its x2 and then de-energised (FAIL_SAFE, as the simulator
does when the drive is lost) until it rests; where it rests is compared with the x1 and x2 that
Algorithm 1 identifies for the controller, so the CV figures are measured, not assumed: the fail
position is CV 0 % under direct action (CV 0..100 % is x1..x2) and CV 100 % under reverse action
(x2..x1). docs/safety.md holds the table :func:`markdown_table` makes (``tools/fail_positions.py
--write``).
"""

from __future__ import annotations

from dataclasses import dataclass

from positioner_lab.virtual import CONTROL_PERIOD_S, identify_actuator
from positioner_sim.model import ActuatorSim, DriveSource
from positioner_sim.presets import load_preset, preset_table

#: What the vented valve is, by the Table 1 action: air-to-close opens without air, air-to-open
#: closes.
VALVE_AT_FAIL = {'normal': 'open (air-to-close)', 'reverse': 'closed (air-to-open)'}
_REST_TIME_CONSTANTS = (
    8  # charge and vent for this many T_up and T_down: the stem has come to rest
)


@dataclass(frozen=True)
class FailPosition:
    """One preset's fail position and its identified travel range, mm, and the fail position's CV,
    %."""

    actuator: str
    action: str
    fail_mm: float
    x1_mm: float
    x2_mm: float

    def cv_pct(self, controller_action: str) -> float:
        """The fail position on the CV scale of a controller with ``controller_action`` 'direct' or
        'reverse'."""
        fraction = (self.fail_mm - self.x1_mm) / (self.x2_mm - self.x1_mm)
        return 100.0 * (fraction if controller_action == 'direct' else 1.0 - fraction)


def fail_position(name: str) -> FailPosition:
    """Charge the noise-free preset, de-energise it, and measure where it rests."""
    params, info = load_preset(name), next(i for i in preset_table() if i.name == name)
    sim = ActuatorSim(params, noise=False)
    for source, seconds in (
        (DriveSource.CHARGE, info.t_up_s),
        (DriveSource.FAIL_SAFE, info.t_down_s),
    ):
        sim.set_drive_source(source)
        for _ in range(round(_REST_TIME_CONSTANTS * seconds / CONTROL_PERIOD_S)):
            sim.advance(CONTROL_PERIOD_S)
    identified = identify_actuator(params, noise=False)
    return FailPosition(name, info.action, sim.stem_travel_mm, identified.x1_mm, identified.x2_mm)


def markdown_table() -> str:
    """The fail positions of all presets as the Markdown table of docs/safety.md."""
    lines = [
        '| Actuator | Table 1 action | valve at fail | fail travel, mm | x1, mm | x2, mm '
        '| CV at fail, direct | CV at fail, reverse |',
        '|---|---|---|---:|---:|---:|---:|---:|',
    ]
    for info in preset_table():
        f = fail_position(info.name)
        direct, reverse = (
            round(f.cv_pct(action), 1) + 0.0 for action in ('direct', 'reverse')
        )  # no '-0.0'
        lines.append(
            f'| {f.actuator} | {f.action} | {VALVE_AT_FAIL[f.action]} | {f.fail_mm:.2f} | '
            f'{f.x1_mm:.2f} '
            f'| {f.x2_mm:.2f} | {direct:.1f} % | {reverse:.1f} % |'
        )
    return '\n'.join(lines) + '\n'
