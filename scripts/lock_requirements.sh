#!/usr/bin/env bash
# Resolve requirements.in into the exact lock requirements.txt (every distribution pip installs).
# `pip freeze` cannot do this: the ROS wheels carry egg-info of inner packages (rclpy, action_msgs, ...)
# that are not distributions on PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
python3 -m venv "$scratch/venv"
"$scratch/venv/bin/pip" install --quiet --dry-run --ignore-installed --report "$scratch/report.json" -r requirements.in
{
  echo "# Exact lock of requirements.in, made by scripts/lock_requirements.sh; edit requirements.in instead."
  python3 -c "import json, sys; r = json.load(open(sys.argv[1])); \
print('\n'.join(sorted(f\"{i['metadata']['name']}=={i['metadata']['version']}\" for i in r['install'])))" "$scratch/report.json"
} > requirements.txt
echo "requirements.txt: $(grep -c '==' requirements.txt) pinned distributions"
