"""Method ``full``: Algorithm 1 as the paper gives it, T_down timed 95 % -> 35 % and T_up on the
second stroke (steps 6-7), which runs again when its charge cannot be vouched for (late, or its
instant unknown)."""

from __future__ import annotations

from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.methods import Fail, Method, ReadOff
from positioner_autotune.identification.record import Record, UpTry

#: The stamps are whole nanoseconds: a latency or gap equal to its budget, read through a float
#: median period, passes.
STAMP_RESOLUTION_S = 1e-9


class Full(Method):
    """T_down and T_up both timed between crossings; T_up from the step 7 whose charge is vouched
    for (:func:`charge_doubt`)."""

    name = 'full'
    second_stroke = True

    def down_end(self, cfg: IdentificationConfig) -> tuple[str, float]:
        return 'down_end', cfg.down_end_fraction

    def read_off(
        self, record: Record, t95_s: float, down_to_s: float, down_half_s: float, fail: Fail
    ) -> ReadOff:
        vouched = record.t_up_tries[-1]  # the step machine finishes only on a vouched one
        return ReadOff(
            t35_s=down_to_s,
            t_up_s=vouched.t_up_s,
            up_from_s=vouched.charge_s,
            up_to_s=vouched.charge_s + vouched.t_up_s,
            up_margin_s=record.up_half_width_s(),
        )


def charge_doubt(cfg: IdentificationConfig, tried: UpTry, period_s: float) -> str:
    """Why step 7's T_up ``tried`` cannot be vouched for, or '' when it can (``period_s``: the
    sampler's period).

    The stem keeps discharging below 5 % until the charge takes effect, and the charge from the
    lower pressure takes longer: measured on the simulator's presets in virtual time, each ms of
    latency adds 0.26 % to T_up on AT63SR5, 0.24 % on F79E003M, 0.09 % on 3271 and about 0.025 % on
    R250 and the 0.93 s actuators; a saturated host delays the charge by tens of ms. Allowed are
    ``late_charge_periods`` sample periods after the request (a quiet cell applies it within one)
    or ``late_charge_fraction`` of T_up if longer, which keeps that bias under about 2.5 % on every
    preset. The readings missing where the charge took effect leave its instant, where T_up starts,
    unknown by as much, one to one: ``charge_gap_periods`` periods or ``max_gap_fraction`` of T_up
    pass.
    """
    late_s, allowed_late_s = (
        tried.latency_s,
        max(cfg.late_charge_periods * period_s, cfg.late_charge_fraction * tried.t_up_s),
    )
    if late_s > allowed_late_s + STAMP_RESOLUTION_S:
        return (
            f'its charge took effect {1e3 * late_s:.1f} ms after the request (at most '
            f'{1e3 * allowed_late_s:.1f} ms allowed against T_up {tried.t_up_s:.3f} s): the stem '
            'discharged below 5 % meanwhile, which times T_up long'
        )
    unknown_s = tried.unknown_s(period_s)
    allowed_unknown_s = max(cfg.charge_gap_periods * period_s, cfg.max_gap_fraction * tried.t_up_s)
    if unknown_s > allowed_unknown_s + STAMP_RESOLUTION_S:
        return (
            f'{1e3 * unknown_s:.1f} ms of readings missing where its charge took effect (at most '
            f'{1e3 * allowed_unknown_s:.1f} ms allowed): the instant T_up starts at is unknown by '
            'as much'
        )
    return ''
