"""Repair the ROS wheels' exported CMake files inside a venv.

The ros-jazzy-* wheels are built in a manylinux container, and their exported CMake targets name
include directories of that container (``/opt/python/cp3XX-cp3XX/...``: Python and numpy headers).
CMake refuses targets whose include directories do not exist, so building an interface package
against the venv fails. This rewrites those paths to this interpreter's real include directories.
Idempotent: a second run finds nothing to rewrite.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

import numpy

_BUILD_PREFIX = re.compile(r'/opt/python/cp3\d+-cp3\d+')


def replacements() -> dict[str, str]:
    """Map each container include path pattern to the directory that exists in this venv."""
    return {
        r'/include/python3\.\d+': sysconfig.get_paths()['include'],
        r'/lib/python3\.\d+/site-packages/numpy/_core/include': numpy.get_include(),
        r'/lib/python3\.\d+/site-packages/numpy/core/include': numpy.get_include(),
    }


def repair(prefix: Path) -> int:
    """Rewrite every ``*.cmake`` file under ``prefix`` naming the build container; return the
    count."""
    patterns = [
        (re.compile(_BUILD_PREFIX.pattern + tail), real) for tail, real in replacements().items()
    ]
    changed = 0
    for path in sorted(prefix.rglob('*.cmake')):
        text = path.read_text(encoding='utf-8', errors='surrogateescape')
        if '/opt/python/' not in text:
            continue
        new = text
        for pattern, real in patterns:
            new = pattern.sub(real.replace('\\', '/'), new)
        leftover = _BUILD_PREFIX.search(new)
        if leftover:
            raise SystemExit(
                f'{path}: unknown build-container path near '
                f'{new[leftover.start() : leftover.start() + 80]!r}'
            )
        path.write_text(new, encoding='utf-8', errors='surrogateescape')
        changed += 1
    return changed


if __name__ == '__main__':
    venv = Path(sys.argv[1] if len(sys.argv) > 1 else sys.prefix)
    print(f'fix_ros_cmake_paths: rewrote {repair(venv)} CMake file(s) under {venv}')
