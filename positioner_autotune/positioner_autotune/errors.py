"""The errors of positioner_autotune: one base, one class per core."""

from __future__ import annotations

from enum import Enum


class AutotuneError(Exception):
    """Base of every positioner_autotune error; also raised for misuse (invalid config, wrong call
    order)."""


class RulesError(AutotuneError, ValueError):
    """A rules file, expert table or rules query is invalid; the message names the key, row or
    value."""


class FailureReason(Enum):
    """Why an identification experiment ended without a result."""

    NO_MOTION = 'no_motion'  # the stem did not move on charge/discharge (stuck stem, dead sensor)
    RANGE_TOO_SMALL = 'range_too_small'  # x1..x2 is narrower than the configured minimum
    SUPPLY_LOST = 'supply_lost'  # charging did not raise the chamber pressure
    SENSOR_FROZEN = 'sensor_frozen'  # the reading stopped changing although it was noisy before
    TIMEOUT = 'timeout'  # a step took longer than its limit while the stem kept moving
    CANCELLED = 'cancelled'  # the caller cancelled
    INCOMPLETE = 'incomplete'  # an offline recording ends before the experiment does
    IMPLAUSIBLE = (
        'implausible'  # the crossings time no positive T_up / T_down (spikes in the travel?)
    )
    READINGS_LOST = (
        'readings_lost'  # a timed span misses readings (an overloaded host, a lossy link)
    )
    # step 7's charge took effect too late after its request, or among missing readings, on every
    # try (an overloaded host): the T_up it times would be long
    CHARGE_LATE = 'charge_late'


class IdentificationError(AutotuneError):
    """Algorithm 1 failed for ``reason``; ``message`` says where and with which values."""

    def __init__(self, reason: FailureReason, message: str) -> None:
        super().__init__(f'{reason.value}: {message}')
        self.reason = reason
        self.message = message


class SignatureError(AutotuneError):
    """The sweep could not produce a signature (no motion, no samples, a timeout)."""


class AutotuneNodeError(AutotuneError):
    """A step around the identification failed (a service down, the controller refusing
    settings)."""
