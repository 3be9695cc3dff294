"""The errors of positioner_controller: one base, one class per core that can fail on its input."""

from __future__ import annotations


class ControllerError(ValueError):
    """Base of the positioner_controller errors."""


class ControllerSettingsError(ControllerError):
    """Settings outside their ranges; the message names every offending value."""


class ControllerInputError(ControllerError):
    """A sample the controller refuses (not finite, CV out of range, non-positive dt)."""


class DiagnosticsError(ControllerError):
    """Invalid thresholds or inputs of the diagnostics core."""
