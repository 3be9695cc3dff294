"""The errors of positioner_lab: one base, one class per module that can fail on its input."""

from __future__ import annotations


class LabError(Exception):
    """Base of every positioner_lab error."""


class MetricsError(LabError, ValueError):
    """The samples cannot give the figure asked for (too few, not increasing in time, ...)."""


class ClosedLoopError(LabError, ValueError):
    """A programme or loop set the closed loop cannot run; the message names the values."""


class ExpertError(LabError, ValueError):
    """A search or test asked for with impossible values (no candidates, no replicas, wrong
    settings)."""


class BagAnalysisError(LabError, ValueError):
    """A bag cannot be analysed (missing, empty, corrupt, not a cell's); the message names path and
    topic."""
