"""The vocabulary of Algorithm 1's step machine: its steps and what it asks of the actuator."""

from __future__ import annotations

from enum import Enum, IntEnum


class DriveRequest(Enum):
    """What the identifier wants done to the actuator's I/P transducer."""

    CHARGE = 'charge'  # full supply into the chamber
    DISCHARGE = 'discharge'  # chamber to exhaust
    # Both paths closed (for callers that freeze the actuator; Algorithm 1 never asks).
    HOLD = 'hold'
    RELEASE = 'release'  # hand the actuator back to its controller: the experiment is over


class Step(IntEnum):
    """The steps of Algorithm 1, valued as the paper numbers them; messages and feedback show the
    number."""

    NOT_STARTED = 0
    DISCHARGE = 1  # initialise: discharge the chamber
    FIND_X1 = 2  # wait for the discharged stem to stop: x1
    FIND_X2 = 3  # charge, wait for the stem to stop: x2
    DISCHARGE_TO_95 = 4  # discharge until f = 0.95
    TIME_T_DOWN = 5  # T_down: 0.95 -> 0.35
    DISCHARGE_TO_5 = 6  # on to f = 0.05
    TIME_T_UP = 7  # charge at once, T_up: 0.05 -> 0.65


#: What each step does, as users read it (feedback, messages), indexed by ``step - 1``.
STEP_NAMES = (
    'initialise: discharge',
    'find x1: wait for the discharged stem to stop',
    'find x2: charge, wait for the stem to stop',
    'discharge to 95 %',
    'time T_down: 95 % -> 35 %',
    'discharge to 5 %',
    'time T_up: charge, 5 % -> 65 %',
)
