"""The params files in positioner_bringup's config/ restate what each node does without them: every
value there is the node's own default, so a file that drifted from the code cannot change a cell
silently, and a user who edits one starts from the truth. Its Fast DDS profile loads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from ament_index_python.packages import get_package_share_directory

from positioner_bringup.cell import FAST_DISCOVERY_PROFILE, config_path

pytestmark = pytest.mark.ros

NODES = {  # params file: (package, executable = node name)
    'actuator_sim.yaml': ('positioner_sim', 'actuator_sim'),
    'positioner_controller.yaml': ('positioner_controller', 'positioner_controller'),
    'positioner_autotune.yaml': ('positioner_autotune', 'positioner_autotune'),
}


def flattened(parameters: dict, prefix: str = '') -> dict[str, object]:
    """Nested YAML maps as ROS parameter names (``diagnostics.leak_drive``)."""
    names: dict[str, object] = {}
    for key, value in parameters.items():
        if isinstance(value, dict):
            names.update(flattened(value, f'{prefix}{key}.'))
        else:
            names[f'{prefix}{key}'] = value
    return names


def test_every_installed_params_file_is_checked():
    config = Path(get_package_share_directory('positioner_bringup')) / 'config'
    assert sorted(path.name for path in config.glob('*.yaml')) == sorted(NODES)


@pytest.mark.parametrize('params_file', sorted(NODES))
def test_a_params_file_holds_its_nodes_defaults(params_file, launch, probe, namespace, services):
    package, node = NODES[params_file]
    path = Path(get_package_share_directory('positioner_bringup')) / 'config' / params_file
    in_file = flattened(yaml.safe_load(path.read_text(encoding='utf-8'))['/**']['ros__parameters'])
    launch(package, node, namespace=namespace)  # no params file: the node's own defaults
    defaults = dict(zip(in_file, services(probe, namespace).get_parameters(node, *in_file)))
    assert defaults == in_file
    assert all(type(defaults[name]) is type(value) for name, value in in_file.items()), {
        name: (type(value).__name__, type(defaults[name]).__name__)
        for name, value in in_file.items()
    }


def test_the_installed_fast_discovery_profile_loads_where_a_broken_one_is_reported(tmp_path):
    """Fast DDS reads the profile when the first participant is made and only prints its errors
    (an ``XMLPARSER Error`` line), so the check is that line: absent with the installed file,
    present with a broken copy."""
    installed = config_path(FAST_DISCOVERY_PROFILE)
    broken = tmp_path / 'broken.xml'
    broken.write_text(installed.read_text().replace('</profiles>', ''))

    def participant_output(profile: Path) -> str:
        done = subprocess.run(
            [
                sys.executable,
                '-c',
                "import rclpy; rclpy.init(); rclpy.create_node('profile_check').destroy_node()",
            ],
            env={**os.environ, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)},
            capture_output=True,
            text=True,
            timeout=60.0,
        )
        assert done.returncode == 0, done.stdout + done.stderr
        return done.stdout + done.stderr

    assert 'XMLPARSER' in participant_output(broken)
    assert 'XMLPARSER' not in participant_output(installed)
