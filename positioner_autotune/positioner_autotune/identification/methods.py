"""The interface between the step machine and a method's read-off (full, quick).

The machine runs the steps; a :class:`Method` says where step 5 ends, whether the second stroke
(steps 6-7) runs, how steps 2-3 judge the stem at rest, and reads T_up and T_down off the record.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from positioner_autotune.errors import FailureReason, IdentificationError
from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.record import Record

#: Builds the error of the present step (its number and name in the message).
Fail = Callable[[FailureReason, str], IdentificationError]


@dataclass(frozen=True)
class ReadOff:
    """A method's result: the 35 % time of the discharge and T_up with the span that timed it
    (``up_margin_s``: the half-width of the fits at its ends)."""

    t35_s: float
    t_up_s: float
    up_from_s: float
    up_to_s: float
    up_margin_s: float


class Method(ABC):
    """How one identification method reads the time constants off the experiment."""

    name: ClassVar[str]
    """As users select it (METHODS) and as the result reports what ran."""

    second_stroke: ClassVar[bool]
    """Steps 6-7 run after step 5, and T_up is timed there (see :mod:`.full`)."""

    def quiet_window_s(self, record: Record, t_s: float, pressure_given: bool) -> float:
        """How long step 2 waits without motion before it takes x1."""
        return record.config.quiet_s

    def x1_settle_max_s(self, cfg: IdentificationConfig) -> float:
        """Longest settle window that judges the stem at rest at x1."""
        return cfg.settle_max_s

    def end_stop_window_s(self, record: Record, t_s: float, onset_t: float) -> float | None:
        """Step 3: a shorter settle window once the stem is seen at its end stop, else None."""
        return None

    def after_x2(self, record: Record, entry_index: int, onset_t: float) -> Method:
        """Step 3 found x2 (its readings from ``entry_index``, its motion from ``onset_t``): the
        method to go on with."""
        return self

    @abstractmethod
    def down_end(self, cfg: IdentificationConfig) -> tuple[str, float]:
        """The crossing event that ends step 5, and its fraction."""

    @abstractmethod
    def read_off(
        self, record: Record, t95_s: float, down_to_s: float, down_half_s: float, fail: Fail
    ) -> ReadOff:
        """T_up and the 35 % time, from the 95 % and step 5's last crossings (timed with fits of
        half-width ``down_half_s``)."""
