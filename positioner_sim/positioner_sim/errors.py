"""The one error class of positioner_sim."""

from __future__ import annotations


class SimError(ValueError):
    """Invalid actuator parameters, preset, fault or input; the message names the offending
    values."""
