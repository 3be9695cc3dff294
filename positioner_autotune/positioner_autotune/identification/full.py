"""Method ``full``: Algorithm 1 as the paper gives it, T_down timed 95 % -> 35 % and T_up on the
second stroke (steps 6-7), which runs again when its charge took effect late."""

from __future__ import annotations

from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.methods import Fail, Method, ReadOff
from positioner_autotune.identification.record import Record


class Full(Method):
    """T_down and T_up both timed between crossings; T_up from the most timely step-7 charge."""

    name = 'full'
    second_stroke = True

    def down_end(self, cfg: IdentificationConfig) -> tuple[str, float]:
        return 'down_end', cfg.down_end_fraction

    def read_off(
        self, record: Record, t95_s: float, down_to_s: float, down_half_s: float, fail: Fail
    ) -> ReadOff:
        _, t_up_s, up_from = min(record.t_up_tries)  # the most timely charge
        return ReadOff(
            t35_s=down_to_s,
            t_up_s=t_up_s,
            up_from_s=up_from,
            up_to_s=up_from + t_up_s,
            up_margin_s=record.up_half_width_s(),
        )


def charge_in_time(
    cfg: IdentificationConfig, tries: list[tuple[float, float, float]], latencies_s: list[float]
) -> bool:
    """Keep the last step 7's T_up (``tries``: charge latency s, T_up s, charge t of each step 7);
    False when its charge came late and steps 6-7 should run again.

    The stem keeps discharging below 5 % until the charge takes effect, and the charge from the
    lower pressure takes longer: on AT63SR5, 20 ms of latency add 4 % to T_up. A remote actuator
    applies requests late now and then (a loaded host), so a charge that took effect
    ``late_charge_s`` (or ``late_charge_fraction`` of T_up) later than the quickest charge of this
    experiment (``latencies_s``: request -> in force, of each charge reported) is timed again. A
    constant latency is no reason to repeat and is not corrected.
    """
    latency_s, t_up_s, _ = tries[-1]
    late_s = latency_s - min(latencies_s, default=latency_s)
    return (
        late_s <= max(cfg.late_charge_s, cfg.late_charge_fraction * t_up_s)
        or len(tries) > cfg.late_charge_retries
    )
