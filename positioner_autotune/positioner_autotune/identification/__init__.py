"""Algorithm 1 of the heterogenic autotuner: identify T_up and T_down from the stem travel alone.

:class:`Identifier` is an event-driven state machine fed with samples; it runs live (the autotune
node), in virtual time (the lab) and offline over a recording (:func:`identify_samples`). The
method, its detectors and the quick read-off are described in docs/algorithm.md. Modules:
``config`` and ``results`` (what goes in and out), ``steps`` (the steps and drive requests),
``trace``, ``record``, ``fits`` and ``detectors`` (the measurements), ``methods``, ``full`` and
``quick`` (the read-offs), ``machine`` (the step machine).
"""

from positioner_autotune.errors import FailureReason, IdentificationError
from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.machine import (
    METHODS,
    Identifier,
    identify_samples,
    method_of,
)
from positioner_autotune.identification.results import IdentificationResult
from positioner_autotune.identification.steps import STEP_NAMES, DriveRequest, Step

__all__ = [
    'DriveRequest',
    'FailureReason',
    'IdentificationConfig',
    'IdentificationError',
    'IdentificationResult',
    'Identifier',
    'METHODS',
    'STEP_NAMES',
    'Step',
    'identify_samples',
    'method_of',
]
