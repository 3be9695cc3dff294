#!/usr/bin/env bash
# Install the exact lock, requirements.txt, into the venv whose interpreter is PYTHON:
#
#   scripts/install_requirements.sh PYTHON
#
# With uv (pinned here, installed into the project's .venv by pip), which took 18 s where pip took
# 48-69 s; with pip when uv cannot run. uv copies the files from its cache rather than hard-linking
# them: fix_ros_cmake_paths.py then rewrites files of the venv, which must not rewrite the cache's.
# `make setup` runs it for .venv; the suite for the upstream ros2 CLI's venv (test/conftest.py).
set -euo pipefail
cd "$(dirname "$0")/.."
python="${1:?give the interpreter of the venv to install into}"
uv=.venv/bin/uv
pip=(-m pip install --quiet --disable-pip-version-check --no-input)

[ -x "$uv" ] || .venv/bin/python "${pip[@]}" uv==0.13.8 || true
if [ -x "$uv" ] && "$uv" pip install --quiet --link-mode copy --compile-bytecode \
    --python "$python" -r requirements.txt; then
  exit 0
fi
echo "install_requirements: uv could not install requirements.txt; pip installs it" >&2
"$python" "${pip[@]}" -r requirements.txt
