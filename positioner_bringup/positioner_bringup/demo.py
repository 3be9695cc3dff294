"""The main job (``make demo``): commission a simulated valve the way a user would, then analyse
the bag.

Start the cell on the default actuator while recording, autotune it, run a staircase of 10 % steps
across the range and one large step, stop, analyse the recorded bag with the same identification
core, and write the summary and plots under the output folder. The same programme then runs in
virtual time (``positioner_lab.session``: the same cores, the drive of each sample applied over the
next period as the live simulator applies it) under the live settings, and the step figures of both
are set side by side: the simulated expert's world and the live cell must agree.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from positioner_bringup.cell import Cell, cell_nodes
from positioner_bringup.errors import DemoError
from positioner_bringup.fleet import RESULT_FIGURES
from positioner_autotune.rules import SETTINGS, TunedSettings
from positioner_lab.bag_analysis import analyze_recording
from positioner_bags import BagError, remove_bag
from positioner_lab.plots import figure_paths, write_figures
from positioner_lab.recording import load_recording
from positioner_lab.reference import fig21_tuning_time_s
from positioner_lab.session import simulate_session
from positioner_runtime.files import write_atomic
from positioner_runtime.names import (
    AUTOTUNE,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_sim.presets import DEFAULT_PRESET, load_preset, preset_table

STAIRCASE_PCT = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0)
# In the output folder: the names of what the demo wrote there (a JSON list), written before each
# of them.
OUTPUT_MARKER = '.positioner_demo'


def _written(output: Path) -> set[str] | None:
    """What the marker says the demo wrote in ``output``; None without a readable marker."""
    try:
        names = json.loads((output / OUTPUT_MARKER).read_text())
    except (OSError, ValueError):
        return None
    return (
        set(names)
        if isinstance(names, list) and all(isinstance(name, str) for name in names)
        else None
    )


def note_output(output: Path, *names: str) -> None:
    """Add ``names`` to what the marker says the demo wrote in ``output`` (before writing them)."""
    marker = output / OUTPUT_MARKER
    temporary = marker.with_suffix('.tmp')
    temporary.write_text(json.dumps(sorted((_written(output) or set()) | set(names))))
    temporary.replace(marker)


def prepare_output(output: Path) -> None:
    """Create ``output``, or empty it of the demo's own previous output; refuse a folder holding
    anything else.

    The demo deletes only what its marker file names, and only when the folder holds nothing more.
    """
    if output.is_symlink() or (output.exists() and not output.is_dir()):
        raise DemoError(f'--output {output} exists and is not a folder; name another one')
    entries = {entry.name for entry in output.iterdir()} if output.exists() else set()
    if entries:
        written = _written(output)
        if written is None:
            raise DemoError(
                f'--output {output} exists and positioner demo did not create it (no '
                f'{OUTPUT_MARKER} '
                'in it); not touching it: name another folder, or empty it yourself'
            )
        if foreign := entries - written - {OUTPUT_MARKER}:
            raise DemoError(
                f'--output {output} holds what positioner demo did not write '
                f'({", ".join(sorted(foreign))}); '
                'not touching it: name another folder, or remove those yourself'
            )
        for name in sorted(entries - {OUTPUT_MARKER}):
            path = output / name
            try:
                remove_bag(path) if path.is_dir() else path.unlink()
            except BagError as err:
                raise DemoError(f'--output {output}: {err}') from err
    output.mkdir(parents=True, exist_ok=True)
    note_output(output)


LARGE_STEP_PCT = 10.0  # from the top of the staircase
READY_TIMEOUT_S = 60.0
"""How long the cell may take to become tunable (discovery on a loaded machine) before the demo
gives up, naming what did not come."""


def hold_time_s(step_pct: float, tr_s: float, t_up_s: float) -> float:
    """How long to hold a command: the ramp (``step_pct`` of ``tr_s``), then a few T_up to
    settle."""
    return step_pct / 100.0 * tr_s + 3.0 * t_up_s + 1.0


def await_tunable(node, executor, timeout_s: float = READY_TIMEOUT_S) -> None:
    """Spin until the cell can be tuned and its tuning is recorded from the start, and no longer.

    That is: the autotune's action server is ready; the controller publishes a status that is not
    stale (it hears the actuator, and will control once the autotune hands it the settings); and
    the recorder has received both the actuator's state and the controller's status, as its
    diagnostics count them (it records what it receives, so the experiment's first samples are in
    the bag). The autotune itself waits for its own state subscription and for the actuator's drive
    services. Raises DemoError naming what did not come within ``timeout_s``.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.action import ActionClient

    from positioner_msgs.action import Autotune
    from positioner_msgs.msg import PositionerStatus
    from positioner_bringup.recorder_node import count_key
    from positioner_runtime.diagnostics import values_of

    recorded_keys = {
        count_key(node.resolve_topic_name(topic), 'received'): topic
        for topic in (STATE_TOPIC, STATUS_TOPIC)
    }
    recorded: set[str] = set()
    controlling: list[bool] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = values_of(status)
            recorded.update(
                topic for key, topic in recorded_keys.items() if int(values.get(key, 0)) > 0
            )

    action = ActionClient(node, Autotune, AUTOTUNE)
    subscriptions = [
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 10),
        node.create_subscription(
            PositionerStatus, STATUS_TOPIC, lambda s: controlling.append(not s.stale_input), 10
        ),
    ]
    waiting = {
        'the autotune action server': action.server_is_ready,
        'a status of the controller hearing the actuator': lambda: any(controlling),
        "the recorder's first actuator/state and positioner/status": lambda: (
            len(recorded) == len(recorded_keys)
        ),
    }
    deadline = time.monotonic() + timeout_s
    try:
        while (
            missing := [what for what, ready in waiting.items() if not ready()]
        ) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        for subscription in subscriptions:
            node.destroy_subscription(subscription)
        action.destroy()
    if missing:
        raise DemoError(
            f'the cell did not become tunable within {timeout_s:g} s; '
            f'still waiting for {"; ".join(missing)}'
        )


def run_demo(
    output: Path,
    *,
    actuator: str = DEFAULT_PRESET,
    real_time_factor: float = 1.0,
    storage: str = 'mcap',
    say: Callable[[str], None] = print,
) -> dict:
    """Run the whole demo into ``output`` (see :func:`prepare_output`), recording into ``storage``;
    the summary."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    from positioner_bringup.commands.autotune import call_autotune, print_progress
    from positioner_msgs.action import Autotune
    from positioner_msgs.msg import PositionerStatus

    prepare_output(output)
    bag = output / 'bag'
    note_output(output, bag.name)
    namespace = f'demo_{uuid.uuid4().hex[:6]}'
    started = time.monotonic()
    nodes = cell_nodes(
        {'actuator': actuator}, real_time_factor=real_time_factor, record=str(bag), storage=storage
    )
    with Cell(nodes, namespace=namespace):
        rclpy.init(args=['--ros-args', '-r', f'__ns:=/{namespace}'])
        try:
            node = rclpy.create_node('demo')
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            command = node.create_publisher(Float64, COMMAND_TOPIC, 10)
            await_tunable(node, executor)
            say(f'cell /{namespace} up ({actuator}); autotuning')
            result = call_autotune(
                node, executor, Autotune.Goal(apply=True), print_progress, 300.0
            )
            if not result.success:
                raise DemoError(f'autotune failed: {result.message}')
            say(result.message)

            programme: list[
                tuple[float, float]
            ] = []  # (command %, hold s) as held: the virtual run's too

            def hold(pct: float, seconds: float) -> None:
                programme.append((pct, seconds))
                command.publish(Float64(data=pct))
                say(f'  command {pct:5.1f} % for {seconds:.1f} s')
                time.sleep(seconds / real_time_factor)

            latest: list[
                PositionerStatus
            ] = []  # where the autotune left the stem: the first step's size
            status = node.create_subscription(PositionerStatus, STATUS_TOPIC, latest.append, 10)
            deadline = time.monotonic() + 5.0
            while not latest and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
            node.destroy_subscription(status)
            previous = latest[-1].travel_pct if latest else 100.0 - STAIRCASE_PCT[0]
            for pct in STAIRCASE_PCT:
                hold(pct, hold_time_s(abs(pct - previous), result.tr_s, result.t_up_s))
                previous = pct
            hold(
                LARGE_STEP_PCT,
                hold_time_s(abs(previous - LARGE_STEP_PCT), result.tr_s, result.t_up_s),
            )
            node.destroy_node()
        finally:
            rclpy.try_shutdown()
    say(f'cell stopped after {time.monotonic() - started:.0f} s; analysing {bag}')
    recording = load_recording(bag)
    report = analyze_recording(recording)
    steps_png = output / 'steps.png'
    note_output(output, 'summary.json', *(path.name for path in figure_paths(report, steps_png)))
    figures = write_figures(recording, report, steps_png)
    say('running the same programme in virtual time')
    virtual = simulate_session(
        load_preset(actuator),
        programme,
        settings=TunedSettings(result.kp, result.ti_s, result.td_s, result.tr_s),
    )
    virtual_steps = analyze_recording(virtual.recording).as_dict()['steps']
    summary = summarise(report, actuator, result, [str(f) for f in figures], virtual_steps)
    # The folder is the demo's (prepare_output): atomic, so a killed demo leaves no half summary.
    write_atomic(output / 'summary.json', json.dumps(summary, indent=2).encode())
    return summary


def summarise(report, actuator: str, live, figures: list[str], virtual_steps: list[dict]) -> dict:
    """The demo's figures: identification live and from the bag against Table 2, steps live and in
    virtual time, Fig. 21."""
    table = {info.name: info for info in preset_table()}.get(actuator)
    analysed = report.as_dict()
    offline = next((e for e in analysed['experiments'] if e['ok']), None)
    return {
        'actuator': actuator,
        'live': {name: getattr(live, name) for name in RESULT_FIGURES},
        'offline': None
        if offline is None
        else {k: offline[k] for k in ('x1_mm', 'x2_mm', 't_up_s', 't_down_s')},
        'table2': None if table is None else {'t_up_s': table.t_up_s, 't_down_s': table.t_down_s},
        'fig21_duration_s': None if table is None else fig21_tuning_time_s(table.volume_dm3),
        'steps': analysed['steps'],
        'virtual_steps': virtual_steps,
        'static': analysed['static'],
        'messages': analysed['messages'],
        'figures': figures,
    }


def format_summary(summary: dict) -> str:
    """The summary as the table the demo prints."""
    live, offline, table = summary['live'], summary['offline'], summary['table2']
    lines = [
        f"positioner demo: {summary['actuator']}",
        '',
        f"{'':10} {'live':>9} {'from bag':>9} {'Table 2':>9} {'live/T2':>8}",
    ]
    for key, label in (('t_up_s', 'T_up s'), ('t_down_s', 'T_down s')):
        ref = table[key] if table else float('nan')
        bag_value = offline[key] if offline else float('nan')
        lines.append(
            f'{label:10} {live[key]:9.3f} {bag_value:9.3f} {ref:9.3f} {live[key] / ref:8.3f}'
        )
    lines.append(f"{'x1, x2 mm':10} {live['x1_mm']:9.3f} {live['x2_mm']:9.3f}")
    lines.append('settings   ' + ', '.join(f'{k} {live[k]:.4g}' for k in SETTINGS))
    fig21 = summary['fig21_duration_s']
    lines.append(
        f"autotune   {live['duration_s']:.1f} s (Fig. 21 line: {fig21:.1f} s)"
        if fig21
        else f"autotune   {live['duration_s']:.1f} s"
    )
    lines += [
        '',
        f"{'step %':>13} {'overshoot %':>11} {'ss error %':>10} {'T63 s':>7} {'settle s':>8} "
        f"{'aperiodic':>9}"
        f" {'virtual: overshoot %':>20} {'T63 s':>7} {'T63 live/virtual':>16}",
    ]
    # the same programme, so the same steps in the same order (the first from wherever each
    # autotune ended)
    virtual = iter(summary['virtual_steps'])
    for s in summary['steps']:
        v = next((v for v in virtual if v['to_pct'] == s['to_pct']), None)
        ratio = s['t63_s'] / v['t63_s'] if v and s['t63_s'] and v['t63_s'] else None
        lines.append(
            f"{s['from_pct']:5.1f} -> {s['to_pct']:5.1f} {_figure(s['overshoot_pct'], 11, 3)} "
            f"{_figure(s['ss_error_pct'], 10, 3)} {_figure(s['t63_s'], 7, 2)} "
            f"{_figure(s['settle_s'], 8, 2)} "
            f"{str(s['aperiodic']):>9} {_figure(v and v['overshoot_pct'], 20, 3)} "
            f"{_figure(v and v['t63_s'], 7, 2)} {_figure(ratio, 16, 3)}"
        )
    return '\n'.join(lines)


def _figure(value: float | None, width: int, decimals: int) -> str:
    """A figure of the table; '-' where it was never reached (None in the JSON)."""
    return f'{value:{width}.{decimals}f}' if value is not None else f'{"-":>{width}}'
