"""Each Python package's package.xml declares what its code imports, so that ``rosdep install`` on
a full ROS 2 install gives a working package; and declares nothing its code does not use.

The imports are read from the source (ast), not from a running interpreter, so an import inside a
function or a launch file counts as much as one at the top of a module; the message types the
recorder loads by name count too. ``setup.py`` is left out: setuptools is the ament_python build
tool that colcon brings. positioner_msgs (CMake, interfaces only) has no Python and declares its
interface dependencies for rosidl.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON_PACKAGES = sorted(p.parent.name for p in ROOT.glob('positioner_*/setup.py'))

# The rosdep key of every top-level module the packages import, beyond the standard library and the
# packages of this repository. ROS packages are their own key; the others are rosdistro's
# rosdep/python.yaml keys (rosbags and foxglove-sdk have no system package: their keys install
# them with pip).
ROSDEP_KEY_OF_IMPORT = {
    **{
        name: name
        for name in (
            'action_msgs',
            'ament_index_python',
            'builtin_interfaces',
            'diagnostic_msgs',
            'launch',
            'launch_ros',
            'rcl_interfaces',
            'rclpy',
            'rosgraph_msgs',
            'std_msgs',
            'std_srvs',
            'unique_identifier_msgs',
        )
    },
    'numpy': 'python3-numpy',
    'numba': 'python3-numba',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'rosbags': 'python3-rosbags-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
    'lz4': 'python3-lz4',
    'aiohttp': 'python3-aiohttp',
}


def imported_modules(package_dir: Path) -> set[str]:
    """Top-level names of the absolute imports in every Python file of ``package_dir`` but
    setup.py."""
    names: set[str] = set()
    for path in package_dir.rglob('*.py'):
        if path.name == 'setup.py':
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def loaded_by_name(package: str) -> set[str]:
    """Interface packages ``package`` loads by name: the classes of the recorder's default topics,
    the definitions in the bag type store."""
    if package == 'positioner_bags':
        from positioner_bags.typestore import INTERFACE_PACKAGES

        return set(INTERFACE_PACKAGES)
    if package != 'positioner_bringup':
        return set()
    from positioner_bringup.recorder_node import DEFAULT_TOPICS, parse_topic

    return {parse_topic(spec)[1].split('/')[0] for spec in DEFAULT_TOPICS}


def required_keys(package: str, root: Path = ROOT) -> set[str]:
    """The keys ``package`` must declare: one per import outside the standard library and
    itself."""
    own_packages = {p.name for p in root.glob('positioner_*') if (p / 'package.xml').is_file()}
    external = (
        (imported_modules(root / package) | loaded_by_name(package))
        - set(sys.stdlib_module_names)
        - {package}
    )
    unknown = sorted(name for name in external - own_packages if name not in ROSDEP_KEY_OF_IMPORT)
    assert not unknown, (
        f'{package} imports {unknown}: add their rosdep keys to ROSDEP_KEY_OF_IMPORT'
    )
    return {name if name in own_packages else ROSDEP_KEY_OF_IMPORT[name] for name in external}


def declared_run_keys(package: str, root: Path = ROOT) -> set[str]:
    xml = ET.parse(root / package / 'package.xml').getroot()
    return {element.text.strip() for tag in ('exec_depend', 'depend') for element in xml.iter(tag)}


def test_every_python_package_is_checked():
    assert set(PYTHON_PACKAGES) == {
        p.parent.name for p in ROOT.glob('positioner_*/package.xml')
    } - {'positioner_msgs'}


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_package_xml_declares_exactly_what_the_code_imports(package):
    required, declared = required_keys(package), declared_run_keys(package)
    assert not required - declared, (
        f'{package}/package.xml lacks exec_depend {sorted(required - declared)}'
    )
    assert not declared - required, (
        f'{package}/package.xml declares {sorted(declared - required)}, never imported'
    )


def test_an_import_in_a_function_of_a_subfolder_counts(tmp_path):
    package = tmp_path / 'positioner_demo'
    (package / 'positioner_demo' / 'sub').mkdir(parents=True)
    (package / 'positioner_demo' / 'sub' / 'late.py').write_text(
        'def f():\n    import yaml.constructor\n'
    )
    (package / 'setup.py').write_text('import setuptools\n')
    (package / 'package.xml').write_text(
        '<package format="3"><exec_depend>rclpy</exec_depend></package>'
    )
    assert required_keys('positioner_demo', tmp_path) == {'python3-yaml'}
    assert declared_run_keys('positioner_demo', tmp_path) == {'rclpy'}
