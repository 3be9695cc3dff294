"""Every Python file of the repository passes pyflakes: no unused imports, undefined names, dead locals."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_pyflakes_finds_nothing():
    files = [str(p) for p in ROOT.rglob('*.py')
             if not {'.venv', 'build', 'install', 'log'} & set(p.relative_to(ROOT).parts)]
    assert len(files) > 20
    done = subprocess.run([sys.executable, '-m', 'pyflakes', *files], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
