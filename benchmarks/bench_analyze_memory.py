"""Peak memory of ``positioner analyze`` on a 1 h cell bag, and its wall time.

The bag is the one the recorder writes for a cell (``actuator/state`` and ``actuator/drive`` at
400 Hz, ``positioner/status`` at 25 Hz, ``positioner/command``, ``/diagnostics`` at 1 Hz a node,
MCAP chunks closed every 0.5 s): a short real recording (``positioner demo``: an autotune and nine
command steps, about two minutes; or ``--source BAG``) repeated with its header stamps, receive
and send times shifted so that the copies follow each other without a gap, written by
``positioner_bags.BagWriter`` up to ``--duration`` (3600 s) of receive time: MCAP as the source
(this benchmark repeats no sqlite3 bag), zstd chunks where the source has them. ``--bag PATH``
takes such a bag instead (or keeps the one built there when PATH does not exist yet).

``positioner analyze --json BAG`` then runs as a child process of its checkout's ``env.sh``; its
peak RSS is the kernel's ``ru_maxrss`` of that child (``os.wait4``) and its wall time is measured
around it. Its RSS is watched every 0.1 s: a run that passes ``--limit-gib`` (12) or ``--timeout``
(900 s) is stopped (SIGKILL), and its figures are printed as the lower bounds they are, with the
reason in the JSON figures' names. ``--before CHECKOUT`` first runs the same analyze from another
built checkout (e.g. a worktree of the commit before analyze streamed the bag, ``make setup``
done) and prints both side by side with their ratio, and whether the two JSON reports agree. Run
(the bag is a few hundred MB; the figures are in docs/bags.md):

    source ./env.sh && python benchmarks/bench_analyze_memory.py [--bag /tmp/cell_1h.bag]
        [--source BAG] [--duration 3600] [--before ../wt_before] [--limit-gib 12] [--timeout 900]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import signal
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from figures import Figure, add_json_option, write_json
from rosbags.interfaces import Nodetype

from positioner_bags import BagWriter, jazzy_typestore, open_reader
from positioner_bags.directory import storage_files

HERE = Path(__file__).resolve().parent
AFTER = HERE.parent
"""The checkout this script is in: the 'after' code."""
FLUSH_PERIOD_NS = 500_000_000
"""The recorder closes its MCAP chunk (flushes) every 0.5 s."""
STAMPED = ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')
"""A message whose first field is one of these has its stamp at CDR bytes 4..12 (sec, nanosec)."""


# --- the bag ------------------------------------------------------------------------------------
def record_source(workdir: Path) -> Path:
    """A short real recording: ``positioner demo`` (cell, recorder, autotune, nine steps)."""
    output = workdir / 'demo'
    print(f'recording the source: positioner demo -o {output} (about two minutes)', flush=True)
    log = workdir / 'demo.log'
    with open(log, 'w', encoding='utf-8') as out:
        rc = subprocess.run(
            ['positioner', 'demo', '-o', str(output)], stdout=out, stderr=subprocess.STDOUT
        ).returncode
    if rc != 0:
        raise SystemExit(f'positioner demo failed (exit status {rc}); see {log}')
    return output / 'bag'


def stamp_topics(typestore, connections) -> set[str]:
    """The topics whose messages start with a header or a time stamp."""
    stamped = set()
    for connection in connections:
        fields = typestore.fielddefs[connection.msgtype][1]
        if fields and fields[0][1][0] == Nodetype.NAME and fields[0][1][1] in STAMPED:
            stamped.add(connection.topic)
    return stamped


def shift_stamp(data: bytes, shift_ns: int) -> bytes:
    """The CDR message ``data`` (little endian) with the stamp at its start moved by
    ``shift_ns``."""
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    sec, nanosec = divmod(sec * 10**9 + nanosec + shift_ns, 10**9)
    out = bytearray(data)
    struct.pack_into('<iI', out, 4, sec, nanosec)
    return bytes(out)


def build_bag(source: Path, target: Path, duration_s: float) -> None:
    """Write ``target``: ``source``'s messages repeated, stamps and times shifted, for
    ``duration_s``."""
    from mcap.reader import make_reader

    typestore = jazzy_typestore()
    reader = open_reader(source, default_typestore=typestore)
    with reader:
        connections = list(reader.connections)
        file_compressed = reader.readers[0].compression_mode == 'file'
    files = storage_files(source) if source.is_dir() else [source]
    if file_compressed or any(file.suffix != '.mcap' for file in files):
        raise SystemExit(f'{source}: not an MCAP bag; this benchmark repeats MCAP bags only')
    compressed = False  # zstd chunks, as `positioner record --compression zstd` writes them
    stamped = stamp_topics(typestore, connections)
    messages = []  # (log_time, publish_time, topic, data, stamp_ns or None)
    for file in files:
        with open(file, 'rb') as stream:
            mcap = make_reader(stream)
            compressed |= any(chunk.compression for chunk in mcap.get_summary().chunk_indexes)
            for _schema, channel, message in mcap.iter_messages(log_time_order=True):
                stamp = None
                if channel.topic in stamped:
                    if message.data[:2] != b'\x00\x01':
                        raise SystemExit(f'{source}: a {channel.topic} message is not CDR_LE')
                    sec, nanosec = struct.unpack_from('<iI', message.data, 4)
                    stamp = sec * 10**9 + nanosec
                messages.append(
                    (message.log_time, message.publish_time, channel.topic, message.data, stamp)
                )
    messages.sort(key=lambda m: m[0])
    first_ns, last_ns = messages[0][0], messages[-1][0]
    # One copy's length: longer than its receive times and than each topic's stamps span, so that
    # every series goes on rising from one copy to the next; plus one 400 Hz period.
    spans = [last_ns - first_ns]
    for topic in stamped:
        stamps = [m[4] for m in messages if m[2] == topic]
        spans.append(max(stamps) - min(stamps))
    period_ns = max(spans) + 2_500_000
    end_ns = first_ns + round(duration_s * 1e9)
    copies = math.ceil((end_ns - first_ns) / period_ns)
    print(
        f'source {source}: {len(messages)} messages over {(last_ns - first_ns) / 1e9:.1f} s, '
        f'{len(stamped)} stamped topics; writing {copies} copies of {period_ns / 1e9:.3f} s to '
        f'{target}',
        flush=True,
    )
    started = time.perf_counter()
    written = 0
    with BagWriter(target, storage='mcap', compress=compressed, typestore=typestore) as writer:
        for connection in connections:
            writer.add_topic(
                connection.topic, connection.msgtype, connection.ext.offered_qos_profiles
            )
        next_flush_ns = first_ns + FLUSH_PERIOD_NS
        for copy in range(copies):
            shift_ns = copy * period_ns
            for log_ns, publish_ns, topic, data, stamp in messages:
                log_ns += shift_ns
                if log_ns >= end_ns:
                    break
                if log_ns >= next_flush_ns:
                    writer.flush()
                    next_flush_ns += FLUSH_PERIOD_NS * (
                        1 + (log_ns - next_flush_ns) // FLUSH_PERIOD_NS
                    )
                if stamp is not None and shift_ns:
                    data = shift_stamp(data, shift_ns)
                writer.write(topic, data, log_ns, publish_ns + shift_ns)
                written += 1
    print(f'wrote {written} messages in {time.perf_counter() - started:.0f} s', flush=True)


@dataclass
class BagFacts:
    messages: int
    duration_s: float
    size_mb: float
    per_topic: dict[str, int]


def bag_facts(bag: Path) -> BagFacts:
    """What rosbags reads of the bag (its summary and metadata), checked against the MCAP
    reader's statistics."""
    from mcap.reader import make_reader

    with open_reader(bag) as reader:
        facts = BagFacts(
            messages=reader.message_count,
            duration_s=reader.duration * 1e-9,
            size_mb=sum(f.stat().st_size for f in storage_files(bag)) / 1e6,
            per_topic={c.topic: c.msgcount for c in reader.connections},
        )
    counted = 0
    for file in storage_files(bag):
        with open(file, 'rb') as stream:
            counted += make_reader(stream).get_summary().statistics.message_count
    if counted != facts.messages:
        raise SystemExit(f'{bag}: rosbags reads {facts.messages} messages, mcap {counted}')
    return facts


# --- one analyze ----------------------------------------------------------------------------
@dataclass
class Run:
    checkout: Path
    commit: str
    peak_rss_mb: float
    wall_s: float
    cpu_s: float
    stopped: str  # '' when it ran to its end; else why it was stopped
    exit_status: int
    report: dict | None


def commit_of(checkout: Path) -> str:
    return subprocess.run(
        ['git', '-C', str(checkout), 'rev-parse', '--short', 'HEAD'],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


def vm_rss_kib(pid: int) -> int:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


CLEAN_ENV = {
    'PATH': '/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin',
    **{name: os.environ[name] for name in ('HOME', 'LANG', 'TMPDIR') if name in os.environ},
}
"""The environment a checkout's env.sh starts from: none of this process's own ROS or venv
paths."""


def in_checkout(checkout: Path, script: str) -> list[str]:
    """``script`` run by bash after ``checkout``'s env.sh, from a clean environment."""
    return ['bash', '-c', f'source {shlex.quote(str(checkout / "env.sh"))} && {script}']


def check_imports(checkout: Path) -> None:
    """Fail unless ``checkout``'s env.sh imports the lab from ``checkout``'s own install."""
    where = subprocess.run(
        in_checkout(checkout, 'python -c "import positioner_lab; print(positioner_lab.__file__)"'),
        env=CLEAN_ENV,
        capture_output=True,
        text=True,
    ).stdout.strip()
    if not where.startswith(f'{checkout}/'):
        raise SystemExit(f'{checkout}/env.sh imports positioner_lab from {where!r}, not from it')


def analyze(checkout: Path, bag: Path, limit_gib: float, timeout_s: float) -> Run:
    """``positioner analyze --json BAG`` of ``checkout`` in a child; its peak RSS and wall time."""
    checkout = checkout.resolve()
    check_imports(checkout)
    limit_kib = limit_gib * 2**20
    with tempfile.TemporaryFile('w+') as out, tempfile.TemporaryFile('w+') as err:
        started = time.perf_counter()
        child = subprocess.Popen(
            in_checkout(checkout, f'exec positioner analyze --json {shlex.quote(str(bag))}'),
            env=CLEAN_ENV,
            stdout=out,
            stderr=err,
            cwd=tempfile.gettempdir(),
            start_new_session=True,
        )
        stopped = ''
        while True:  # wait4, not Popen.wait: the rusage of this child alone
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if not stopped:
                if vm_rss_kib(child.pid) > limit_kib:
                    stopped = f'stopped at the {limit_gib:g} GiB limit'
                elif time.perf_counter() - started > timeout_s:
                    stopped = f'stopped after the {timeout_s:g} s timeout'
                if stopped:
                    os.killpg(child.pid, signal.SIGKILL)
            time.sleep(0.1)
        wall_s = time.perf_counter() - started
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    report = None
    if not stopped and child.returncode == 0:
        report = json.loads(stdout)
    elif not stopped:
        print(f'{checkout}: analyze exited with {child.returncode}:\n{stderr[-2000:]}')
    return Run(
        checkout=checkout,
        commit=commit_of(checkout),
        peak_rss_mb=usage.ru_maxrss / 1024,
        wall_s=wall_s,
        cpu_s=usage.ru_utime + usage.ru_stime,
        stopped=stopped,
        exit_status=child.returncode,
        report=report,
    )


def differences(before, after, where: str = '') -> list[str]:
    """Where two JSON reports differ (numbers to 1e-9 relative; keys only one of them has are
    listed as such)."""
    if isinstance(before, dict) and isinstance(after, dict):
        found = []
        for key in sorted(set(before) | set(after)):
            if key not in before or key not in after:
                found.append(f'{where}/{key}: only {"after" if key in after else "before"}')
            else:
                found += differences(before[key], after[key], f'{where}/{key}')
        return found
    if isinstance(before, list) and isinstance(after, list):
        if len(before) != len(after):
            return [f'{where}: {len(before)} items before, {len(after)} after']
        return [
            d
            for i, (b, a) in enumerate(zip(before, after))
            for d in differences(b, a, f'{where}/{i}')
        ]
    if isinstance(before, float | int) and isinstance(after, float | int):
        if before == after or (math.isnan(before) and math.isnan(after)):
            return []
        if math.isclose(before, after, rel_tol=1e-9, abs_tol=1e-12):
            return []
    elif before == after:
        return []
    return [f'{where}: {before!r} before, {after!r} after']


def summary(report: dict) -> str:
    """The report's headline: experiments with T_up/T_down, steps, alarms."""
    experiments = report.get('experiments', [])
    identified = [e for e in experiments if e.get('t_up_s') is not None]
    t_up = sorted({round(e['t_up_s'], 4) for e in identified})
    t_down = sorted({round(e['t_down_s'], 4) for e in identified})
    alarms = report.get('diagnostics', {}).get('events', [])
    return (
        f'{len(experiments)} experiments ({len(identified)} identified; T_up {t_up} s, T_down '
        f'{t_down} s), {len(report.get("steps", []))} steps, {len(alarms)} diagnostics events'
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--bag',
        type=Path,
        help='the 1 h bag: used if it exists, else built there (default: a '
        'temporary one, removed at the end)',
    )
    parser.add_argument(
        '--source',
        type=Path,
        help='short cell recording to repeat (default: record one with positioner demo)',
    )
    parser.add_argument(
        '--duration', type=float, default=3600.0, help='seconds of bag to build (default 3600)'
    )
    parser.add_argument(
        '--before', type=Path, metavar='CHECKOUT', help='also run analyze from this built checkout'
    )
    parser.add_argument(
        '--limit-gib', type=float, default=12.0, help='stop an analyze whose RSS passes this'
    )
    parser.add_argument(
        '--timeout', type=float, default=900.0, help='stop an analyze running longer (s)'
    )
    add_json_option(parser)
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix='bench_analyze_memory_'))
    try:
        write_json(args.json, measure(args, workdir))
    finally:
        shutil.rmtree(workdir)  # the recorded source, and the bag unless --bag named it


MEASURES = (
    ('peak RSS', 'peak_rss_mb', 'MB'),
    ('wall time', 'wall_s', 's'),
    ('CPU time', 'cpu_s', 's'),
)


def shown(run: Run, attribute: str) -> str:
    """A figure of ``run``, marked '+' (a lower bound) where the run was stopped."""
    return f'{getattr(run, attribute):.1f}' + ('+' if run.stopped else '')


def measure(args: argparse.Namespace, workdir: Path) -> list[Figure]:
    """Build or take the bag, run analyze on it, print the table; return the headline figures."""
    bag = args.bag or workdir / 'cell_1h.bag'
    if not bag.exists():
        build_bag(args.source or record_source(workdir), bag, args.duration)
    facts = bag_facts(bag)
    print(
        f'bag {bag}: {facts.messages} messages, {facts.duration_s:.1f} s, {facts.size_mb:.0f} MB; '
        + ', '.join(f'{topic} {count}' for topic, count in sorted(facts.per_topic.items()))
    )

    runs = {}
    for name, checkout in (('before', args.before), ('after', AFTER)):
        if checkout is None:
            continue
        print(f'{name}: positioner analyze --json from {checkout} ...', flush=True)
        runs[name] = run = analyze(checkout, bag, args.limit_gib, args.timeout)
        print(
            f'{name}: {run.commit}  peak RSS {run.peak_rss_mb:.0f} MB  wall {run.wall_s:.1f} s  '
            f'CPU {run.cpu_s:.1f} s' + (f'  {run.stopped}' if run.stopped else ''),
            flush=True,
        )
        if run.report is not None:
            print(f'  {summary(run.report)}')

    after, before = runs['after'], runs.get('before')
    title = f'analyze, {facts.duration_s:.0f} s bag'
    print(f'\n{title:<22}{"before":>14}{"after":>14}{"after/before":>14}')
    for label, attribute, unit in MEASURES:
        row = f'{label + ", " + unit:<22}{shown(before, attribute) if before else "":>14}'
        row += f'{shown(after, attribute):>14}'
        if before is not None and getattr(before, attribute) > 0:
            row += f'{getattr(after, attribute) / getattr(before, attribute):>14.3f}'
        print(row)
    for name, run in runs.items():
        if run.stopped:
            print(f'{name} was {run.stopped}: its figures are lower bounds')
    if before is not None and before.report is not None and after.report is not None:
        found = differences(before.report, after.report)
        only = [line for line in found if line.endswith((': only before', ': only after'))]
        differ = [line for line in found if line not in only]
        if differ:
            print(f'the JSON reports differ in {len(differ)} values:')
            print('\n'.join(f'  {line}' for line in differ[:20]))
        else:
            print('the JSON reports agree in every value both hold (numbers to 1e-9)')
        if only:
            print(f'keys one report has: {", ".join(only)}')

    stopped = '; '.join(f'{name} {run.stopped}' for name, run in runs.items() if run.stopped)
    note = f' ({stopped})' if stopped else ''
    bag_name = f'{facts.duration_s:.0f} s bag'
    return [
        Figure(
            f'analyze {bag_name}: peak RSS MB{note}',
            after.peak_rss_mb,
            baseline=before.peak_rss_mb if before else None,
        ),
        Figure(
            f'analyze {bag_name}: wall s{note}',
            after.wall_s,
            baseline=before.wall_s if before else None,
        ),
        Figure(f'analyze {bag_name}: messages in the bag', facts.messages),
    ]


if __name__ == '__main__':
    main()
