"""The cell runner: what ``ros2 launch positioner_bringup cell.launch.py`` does, without
``launch``.

Each node runs as its own process, started from its installed executable
(``<prefix>/lib/<package>/<executable>``, exactly what ``ros2 run`` starts) with ``--ros-args``, so
the processes, names, namespaces and parameters are the same as under a full Jazzy install.

The nodes die with the runner however it dies. Each runs in a session of its own (a Ctrl-C in the
terminal reaches the runner only, which stops the nodes in order), so the terminal's signals do not
reach them; instead the kernel sends each one SIGTERM when the runner ends, even by SIGKILL (Linux
``PR_SET_PDEATHSIG``), and they stop cleanly on it: the recorder still closes its bag.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from rclpy.exceptions import InvalidNamespaceException
from rclpy.validate_namespace import validate_namespace

from positioner_bringup.errors import CellError
from positioner_runtime.names import CLOCK_TOPIC
from positioner_runtime.processes import STOP_TIMEOUT_S, stop_processes
from positioner_runtime.write_protect import PARAMETER as WRITE_PROTECT


@dataclass(frozen=True)
class NodeSpec:
    """One node process: which executable, and its ROS arguments."""

    package: str
    executable: str
    parameters: dict[str, object] = field(default_factory=dict)
    params_file: str | None = None  # file name in positioner_bringup/config
    arguments: tuple[
        str, ...
    ] = ()  # the node's own options, before --ros-args (e.g. --executor single)
    label: str = ''  # the process's name in a Cell; default package/executable
    follows_sim_time: bool = (
        True  # takes the Cell's use_sim_time (not the simulator: it makes the clock)
    )
    #: the clock it follows on sim time, /clock remapped to it: the cell's (in its namespace); the
    #: suite's nodes follow their cell's clock themselves, the recorder by this remap
    clock_topic: str = CLOCK_TOPIC

    @property
    def name(self) -> str:
        return self.label or f'{self.package}/{self.executable}'

    def command(self, namespace: str | None, use_sim_time: bool) -> list[str]:
        """The process's command line; ``namespace`` None: no namespace remap (a plant host names
        each node's)."""
        executable = (
            Path(get_package_prefix(self.package)) / 'lib' / self.package / self.executable
        )
        if not executable.is_file():
            raise CellError(
                f'{self.package}/{self.executable} is not installed at {executable} (run make '
                'setup)'
            )
        args = [str(executable), *self.arguments, '--ros-args']
        if namespace is not None:
            args += ['-r', f'__ns:={namespace_path(namespace)}']
        if self.params_file:
            args += ['--params-file', str(config_path(self.params_file))]
        if use_sim_time:
            args += ['-r', f'/clock:={self.clock_topic}']
        return args + parameter_args(
            {**self.parameters, **({'use_sim_time': True} if use_sim_time else {})}
        )


#: The Fast DDS profile of ``config/`` whose participants announce themselves every 0.25 s
#: (docs/usage.md, "Discovery"): opt-in for users, the test suite's default.
FAST_DISCOVERY_PROFILE = 'fast_discovery.xml'


def config_path(file_name: str) -> Path:
    """A file of positioner_bringup's ``config/`` (a params file, the DDS profile), installed."""
    return Path(get_package_share_directory('positioner_bringup')) / 'config' / file_name


def parameter_args(parameters: dict[str, object]) -> list[str]:
    """``-p name:=value`` for each parameter, as a node's ``--ros-args`` take them."""
    return [
        arg
        for name, value in parameters.items()
        for arg in ('-p', f'{name}:={ros_arg_value(value)}')
    ]


def namespace_path(namespace: str) -> str:
    """``valve_01`` -> ``/valve_01``; '' -> ``/``; CellError for a name ROS refuses (before any
    node starts)."""
    path = '/' + namespace.strip('/')
    try:
        validate_namespace(path)
    except InvalidNamespaceException as err:
        raise CellError(
            f'namespace {namespace!r} is not a ROS namespace: use letters, digits, _ and /, '
            'not starting with a digit'
        ) from err
    return path


def ros_arg_value(value: object) -> str:
    """A parameter value as ``-p name:=value`` parses it (YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_arg_value(v) for v in value) + ']'
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return repr(value)


def cell_nodes(
    actuator: dict[str, object],
    *,
    real_time_factor: float = 1.0,
    use_sim_time: bool = False,
    record: str | None = None,
    storage: str = 'mcap',
    write_protect: bool = False,
) -> list[NodeSpec]:
    """The nodes of one cell, a process each: simulator, controller, autotune (and the recorder
    with ``record``, into ``storage``); with ``write_protect``, each started write protected."""
    protect = protection(write_protect)
    sim_parameters = {
        **actuator,
        'real_time_factor': real_time_factor,
        'publish_clock': use_sim_time,
        **protect,
    }
    nodes = [
        NodeSpec(
            'positioner_sim',
            'actuator_sim',
            sim_parameters,
            'actuator_sim.yaml',
            follows_sim_time=False,
        ),
        NodeSpec(
            'positioner_controller',
            'positioner_controller',
            dict(protect),
            'positioner_controller.yaml',
        ),
        NodeSpec(
            'positioner_autotune', 'positioner_autotune', dict(protect), 'positioner_autotune.yaml'
        ),
    ]
    if record:
        nodes.append(
            NodeSpec(
                'positioner_bringup',
                'bag_recorder',
                {'output': record, 'storage': storage, **protect},
            )
        )
    return nodes


def protection(write_protect: bool) -> dict[str, object]:
    """The parameters that start a node write protected (none when not: the node's default)."""
    return {WRITE_PROTECT: True} if write_protect else {}


def params_file(kind: str) -> str:
    """The params file (config/) of a node kind (its executable name)."""
    return next(node.params_file for node in cell_nodes({}) if node.executable == kind)


def whole_cell_hosts(cell_count: int) -> int:
    """How many hosts of whole cells a plant gets by default: one per core, as the cells go.

    A host runs its cells' loops one after the other in one thread, handed over in-process, so
    a core per host keeps them off each other's interpreter lock (docs/performance.md, "Many
    cells on one machine")."""
    return max(1, min(os.cpu_count() or 1, cell_count))


def plant_nodes(
    cells: dict[str, dict[str, object]],
    *,
    hosts: int | None = None,
    by_kind: bool = False,
    kinds: Sequence[str] | None = None,
    real_time_factor: float = 1.0,
    use_sim_time: bool = False,
    record: str | None = None,
    storage: str = 'mcap',
    params_files: Mapping[str, str] | None = None,
    write_protect: bool = False,
) -> list[NodeSpec]:
    """The processes of a plant: ``plant_host`` processes hosting the nodes of its cells.

    ``cells`` maps each namespace to its actuator_sim parameters (as :func:`cell_nodes` takes
    them), so each hosted node has the parameters it would have in a cell of its own. The cells
    are dealt out in turn to ``hosts`` hosts of whole cells (default: :func:`whole_cell_hosts`), so
    that a cell's 400 Hz state and drive stay within one process and its simulator hands each
    state to its controller there (positioner_runtime.handover): the cheapest layout, and a host
    that dies takes only its own cells. ``by_kind``: one host per node kind instead, hosting that
    node of every cell. ``kinds`` (executable names) keeps only those nodes, by kind unless
    ``hosts`` is given: the plant's share of one machine when the others run the rest. With
    ``record``, one recorder takes every cell's topics into one bag. ``params_files`` (kind ->
    path) replaces config/'s params file of those kinds. ``write_protect`` starts every node write
    protected.
    """
    if hosts is not None and hosts < 1:
        raise CellError(f'a plant needs at least one host, got {hosts}')
    if by_kind and hosts is not None:
        raise CellError('a plant is hosted by node kind or in hosts of whole cells, not both')
    if hosts is None and not by_kind and kinds is None:
        hosts = whole_cell_hosts(len(cells))
    per_cell = {
        namespace: cell_nodes(
            actuator,
            real_time_factor=real_time_factor,
            use_sim_time=use_sim_time,
            write_protect=write_protect,
        )
        for namespace, actuator in cells.items()
    }
    chosen = [
        node.executable for node in cell_nodes({}) if kinds is None or node.executable in kinds
    ]

    def overrides(nodes: list[NodeSpec], kind: str) -> dict[str, object]:
        node = next(n for n in nodes if n.executable == kind)
        return {
            **node.parameters,
            **({'use_sim_time': True} if use_sim_time and node.follows_sim_time else {}),
        }

    def host(host_kinds: list[str], namespaces: list[str], label: str) -> NodeSpec:
        hosted = [
            arg
            for namespace in namespaces
            for arg in (
                '--cell',
                namespace_path(namespace),
                json.dumps({kind: overrides(per_cell[namespace], kind) for kind in host_kinds}),
            )
        ]
        files = [
            arg
            for kind in host_kinds
            if kind in (params_files or {})
            for arg in ('--params', kind, str(params_files[kind]))
        ]
        return NodeSpec(
            'positioner_bringup',
            'plant_host',
            {},
            None,
            (*host_kinds, *hosted, *files),
            label=label,
            follows_sim_time=False,
        )

    names = list(cells)
    if hosts is None:
        specs = [host([kind], names, f'plant_host {kind}') for kind in chosen]
    else:
        shares = [names[i::hosts] for i in range(min(hosts, len(names)))]
        specs = [host(chosen, share, f'plant_host {i + 1}') for i, share in enumerate(shares)]
    if record and use_sim_time and len(cells) > 1:
        raise CellError(
            'cells on sim time each run on their own simulator\'s clock (<namespace>/clock), so '
            'one recorder of several has no one clock: record each cell on its own, or run the '
            'plant on system time'
        )
    if record:
        from positioner_bringup.recorder_node import DEFAULT_TOPICS  # rosbags: only when recording

        topics = [
            topic if topic.startswith('/') else f"{namespace_path(namespace).rstrip('/')}/{topic}"
            for namespace in cells
            for topic in DEFAULT_TOPICS
        ]
        specs.append(
            NodeSpec(
                'positioner_bringup',
                'bag_recorder',
                {
                    'output': record,
                    'storage': storage,
                    'topics': list(dict.fromkeys(topics)),
                    **protection(write_protect),
                },
                clock_topic=f"{namespace_path(next(iter(cells))).rstrip('/')}/{CLOCK_TOPIC}",
            )
        )
    return specs


# prctl(2) option: the signal a process gets when the thread that started it ends.
PR_SET_PDEATHSIG = 1


def die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that has the child sent SIGTERM when its starter ends (Linux); None
    elsewhere.

    It runs between fork and exec, so it only calls what was looked up before the fork. The signal
    comes when the *thread* that started the child ends: start cells from a thread that lives as
    long as they should.
    """
    if not sys.platform.startswith('linux'):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    parent, sigterm = os.getpid(), int(signal.SIGTERM)

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, sigterm)
        if os.getppid() != parent:  # the starter died before the request took effect
            os.kill(os.getpid(), sigterm)

    return preexec


class Cell:
    """The running processes of one cell; a context manager that always stops what it started."""

    def __init__(
        self,
        nodes: Sequence[NodeSpec],
        *,
        namespace: str | None = None,
        use_sim_time: bool = False,
        env: dict[str, str] | None = None,
    ) -> None:
        self._commands = [
            (n.name, n.command(namespace, use_sim_time and n.follows_sim_time)) for n in nodes
        ]
        self._env = {**os.environ, **(env or {})}
        self.processes: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> Cell:
        preexec = die_with_parent()
        try:
            for name, command in self._commands:
                self.processes[name] = subprocess.Popen(
                    command, env=self._env, start_new_session=True, preexec_fn=preexec
                )
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()

    def dead(self) -> list[tuple[str, int]]:
        """Nodes that have exited, with their exit status."""
        return [(name, p.returncode) for name, p in self.processes.items() if p.poll() is not None]

    def wait(self, poll_s: float = 0.2) -> None:
        """Block until a node exits (then raise) or the caller is interrupted."""
        while True:
            dead = self.dead()
            if dead:
                raise CellError(
                    'node(s) exited: ' + ', '.join(f'{n} (status {rc})' for n, rc in dead)
                )
            time.sleep(poll_s)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGINT every node (they close cleanly: the recorder finishes its bag), then SIGKILL
        stragglers."""
        stop_processes(self.processes.values(), signal.SIGINT, timeout_s)
