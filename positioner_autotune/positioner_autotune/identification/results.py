"""What an identification measured."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class IdentificationResult:
    """What Algorithm 1 measured: the travel range and the two effective time constants."""

    x1_mm: float  # stem position after full discharge (0 %)
    x2_mm: float  # stem position after full charge (100 %)
    t_up_s: float  # charge command at 5 % -> 65 % crossing (quick: read back from step 3)
    t_down_s: float  # 95 % -> 35 % crossing while discharging (quick: 35 % read off a fit)
    duration_s: float  # whole experiment, start() to RELEASE
    step_durations_s: tuple[float, ...]  # steps 1..7 (quick: step 5 to 65 %, 0 for steps 6, 7)
    method: str = 'full'  # what was run: 'quick' without the chamber pressure runs 'full'
    # full: the step 7s it took to time a T_up it vouches for (more than 1: late charges repeated);
    # quick: 0
    t_up_tries: int = 1
