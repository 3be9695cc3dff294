"""A live cell for the autotune node's tests: `positioner cell` in the test's namespace, and calls
into it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from positioner_msgs.srv import Autotune
from positioner_runtime.names import AUTOTUNE, CONTROLLER_NODE
from positioner_runtime.processes import stop_processes

#: How long a cell may take to stop on Ctrl-C before it is killed (it finishes its bag and its
#: nodes).
CELL_STOP_TIMEOUT_S = 20.0


@pytest.fixture
def calls(probe, namespace, services):
    """Service calls into the test's namespace (each service found within 10 s)."""
    return services(probe, namespace, available_s=10.0)


@pytest.fixture
def cell(namespace, wait, probe, calls):
    """`positioner cell` running in ``namespace``; yields a function that starts it with options,
    and returns its process once its autotune service and its controller answer."""
    processes: list[subprocess.Popen] = []

    def start(*options: str) -> subprocess.Popen:
        processes.append(
            subprocess.Popen(
                [
                    sys.executable,
                    '-m',
                    'positioner_bringup.cli',
                    'cell',
                    '-n',
                    namespace,
                    *options,
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
        client = probe.create_client(Autotune, f'{namespace}/{AUTOTUNE}')
        assert client.wait_for_service(timeout_sec=30.0), 'the cell did not come up'
        assert wait(lambda: len(calls.get_parameters(CONTROLLER_NODE, 'mode')) == 1, 10.0)
        return processes[-1]

    yield start
    stop_processes(processes, timeout_s=CELL_STOP_TIMEOUT_S)
