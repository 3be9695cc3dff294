"""The one wait of the test suite (``pytest.ini`` puts this folder on sys.path): tests wait for a
condition, never for a guessed time. Tests take it as the ``wait`` fixture, or import it for helpers."""
from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(predicate: Callable[[], object], timeout_s: float = 10.0, poll_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout_s``; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
