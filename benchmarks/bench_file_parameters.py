"""What a hostile rules_file costs the autotune node: the time to refuse it and the node's memory.

Starts the installed autotune node (alone, in a namespace of its own) and sets its ``rules_file``
through the parameter service, as any peer on the domain can (after one harmless call, so that
discovery is not timed), to each of: a 1 GiB sparse file,
``/dev/zero`` and a FIFO nobody writes. Prints, per file, the wall time of the call (or that it did
not answer within ``--timeout`` s), the reason of the refusal (its first 100 characters) and the
growth of the node's peak resident memory (VmHWM). The node runs with its address space capped
(``--cap-gib``), so that code reading without a bound fails there rather than exhausting the
machine. Run: ``source ./env.sh && python benchmarks/bench_file_parameters.py [--cases huge
dev-zero fifo] [--timeout 30]``
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import Figure, add_json_option, write_json

CASES = ('huge', 'dev-zero', 'fifo')


def peak_rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        return next(int(line.split()[1]) for line in status if line.startswith('VmHWM:')) / 1024


def make_case(case: str, folder: Path) -> str:
    if case == 'huge':
        path = folder / 'huge.yaml'
        with open(path, 'wb') as stream:
            stream.truncate(1 << 30)
        return str(path)
    if case == 'fifo':
        os.mkfifo(folder / 'fifo.yaml')
        return str(folder / 'fifo.yaml')
    return '/dev/zero'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', nargs='+', choices=CASES, default=list(CASES))
    parser.add_argument('--timeout', type=float, default=30.0, help='s to wait for each answer')
    parser.add_argument('--cap-gib', type=float, default=8.0, help="the node's address space")
    add_json_option(parser)
    args = parser.parse_args()

    import rclpy
    from ament_index_python.packages import get_package_prefix
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    namespace = f'/bench_files_{os.getpid()}'
    executable = Path(get_package_prefix('positioner_autotune')) / 'lib' / 'positioner_autotune'
    cap_bytes = int(args.cap_gib * (1 << 30))
    node = subprocess.Popen(
        [str(executable / 'positioner_autotune'), '--ros-args', '-r', f'__ns:={namespace}'],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (cap_bytes, cap_bytes)),
    )
    rclpy.init()
    probe = rclpy.create_node('bench_file_parameters')
    client = probe.create_client(SetParameters, f'{namespace}/positioner_autotune/set_parameters')
    figures = []
    try:
        if not client.wait_for_service(timeout_sec=30.0):
            print('the autotune node did not come up within 30 s')
            return 1
        warm_up = SetParameters.Request(
            parameters=[Parameter('basis', value='both').to_parameter_msg()]
        )  # the first call also waits for discovery to finish both ways
        rclpy.spin_until_future_complete(probe, client.call_async(warm_up), timeout_sec=30.0)
        with tempfile.TemporaryDirectory() as folder:
            print(f"{'file':10} {'answer_s':>9} {'peak RSS +MB':>13}  reason")
            for case in args.cases:
                path = make_case(case, Path(folder))
                before_mb = peak_rss_mb(node.pid)
                request = SetParameters.Request(
                    parameters=[Parameter('rules_file', value=path).to_parameter_msg()]
                )
                started = time.monotonic()
                future = client.call_async(request)
                rclpy.spin_until_future_complete(probe, future, timeout_sec=args.timeout)
                took_s = time.monotonic() - started
                alive = node.poll() is None
                growth_mb = peak_rss_mb(node.pid) - before_mb if alive else float('nan')
                if future.done():
                    (result,) = future.result().results
                    reason = result.reason[:100]
                else:
                    reason = f'no answer within {args.timeout:g} s' + ('' if alive else ' (died)')
                    took_s = float('nan')
                print(f'{case:10} {took_s:9.3f} {growth_mb:13.1f}  {reason}')
                figures += [
                    Figure(f'rules_file {case}: refused in, s', took_s, '< 3'),
                    Figure(f'rules_file {case}: peak RSS growth, MB', growth_mb, '< 100'),
                ]
                if not future.done() or not alive:
                    break  # the node is stuck reading, or gone: nothing more to measure
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        node.kill()
        node.wait()
    write_json(args.json, figures)
    return 0


if __name__ == '__main__':
    sys.exit(main())
