"""The Jazzy type store with this workspace's interface packages, and the definitions bags store.

Every connection of a bag carries its type's full definition, so the bags open in ``ros2 bag``,
Foxglove and any rosbag2 reader without this workspace: the definitions come from rosbags' Jazzy
type store plus the interface packages (positioner_msgs) read from their installed share
directories.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosbags.interfaces import Nodetype
from rosbags.typesys import (
    Stores,
    TypesysError,
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
)

from positioner_bags.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator

    from rosbags.interfaces.typing import Typesdict
    from rosbags.typesys.store import Typestore

__all__ = [
    'INTERFACE_PACKAGES',
    'definition',
    'definition_encoding',
    'ensure_type',
    'jazzy_typestore',
    'share_directory',
]

INTERFACE_PACKAGES = ('positioner_msgs',)
IDL_SEPARATOR = '=' * 80 + '\n'
# rosbags' IDL parser stops at preprocessor lines; a bag's IDL definition carries the included
# files itself.
IDL_INCLUDE = re.compile(r'^#include .*$', re.MULTILINE)


def share_directory(package: str) -> Path:
    """The installed share directory of ``package`` (from the ament index)."""
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError as err:
        prefixes = os.environ.get('AMENT_PREFIX_PATH', '')
        raise BagError(
            f'interface package {package!r} is not installed in AMENT_PREFIX_PATH={prefixes!r}'
        ) from err


def interface_types(package: str, share_dir: Path) -> Typesdict:
    """The rosbags type definitions of one interface package's messages, services and actions.

    Messages come from ``msg/*.msg``. Services and actions come from the ``.idl`` files rosidl
    installs beside them, which name the parts as ROS does (``pkg/srv/Name_Request``,
    ``pkg/action/Name_Goal``); rosbags' .msg parser cannot name ``/srv/`` types.
    """
    types: Typesdict = {}
    try:
        for path in sorted((share_dir / 'msg').glob('*.msg')):
            types.update(get_types_from_msg(path.read_text(), f'{package}/msg/{path.stem}'))
        for kind in ('srv', 'action'):
            for path in sorted((share_dir / kind).glob('*.idl')):
                types.update(get_types_from_idl(read_idl(path)))
    except TypesysError as err:
        raise BagError(
            f'cannot parse the interfaces of {package!r} in {share_dir}: {err}'
        ) from err
    return types


def read_idl(path: Path) -> str:
    """An installed .idl file without its ``#include`` lines."""
    return IDL_INCLUDE.sub('', path.read_text())


def register_package(store: Typestore, package: str) -> None:
    """Add an installed interface package's types to ``store``."""
    try:
        store.register(interface_types(package, share_directory(package)))
    except TypesysError as err:
        raise BagError(f'the types of {package!r} clash with the type store: {err}') from err


def jazzy_typestore(packages: Iterable[str] = INTERFACE_PACKAGES) -> Typestore:
    """rosbags' ROS 2 Jazzy type store plus the installed interface ``packages``.

    Named explicitly: ``Stores.LATEST`` follows rosbags to later distributions.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    for package in packages:
        register_package(store, package)
    return store


def ensure_type(store: Typestore, msgtype: str) -> None:
    """Make sure ``store`` defines ``msgtype``, registering its package on first sight."""
    parts = msgtype.split('/')
    if len(parts) != 3:
        raise BagError(f'type {msgtype!r} is not a ROS 2 type name (package/msg/Name)')
    if msgtype not in store.fielddefs:
        register_package(store, parts[0])
    if msgtype not in store.fielddefs:
        raise BagError(
            f'type {msgtype!r} is neither in the Jazzy type store nor among the '
            f'.msg/.idl interfaces of {parts[0]!r}'
        )


def definition(store: Typestore, msgtype: str) -> str:
    """The definition a bag stores for ``msgtype``: its .msg text, or for a service its IDL.

    Services as IDL: rosbags' readers cannot parse a .msg definition of a /srv/ type.
    """
    if msgtype.split('/')[1] == 'srv':
        return _idl_definition(store, msgtype)
    return store.generate_msgdef(msgtype, ros_version=2)[0]


def definition_encoding(msgtype: str) -> str:
    """The encoding of :func:`definition`'s text for ``msgtype``, as MCAP and Foxglove name it."""
    return 'ros2idl' if msgtype.split('/')[1] == 'srv' else 'ros2msg'


def _nested_types(store: Typestore, msgtype: str) -> Iterator[str]:
    """Every type ``msgtype`` contains, depth first, each once."""
    seen: set[str] = set()

    def walk(name: str) -> Iterator[str]:
        for _, (nodetype, args) in store.fielddefs[name][1]:
            # A named type is a string; base types are (name, size) tuples, also inside arrays.
            ref = args[0][1] if nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE) else args
            if isinstance(ref, str) and ref not in seen:
                seen.add(ref)
                yield ref
                yield from walk(ref)

    return walk(msgtype)


def _idl_definition(store: Typestore, msgtype: str) -> str:
    """The ``ros2idl`` definition rosbag2 stores: the type's .idl file, then those of its fields'
    types."""
    package, kind, name = msgtype.split('/')
    interface = name.rsplit('_', 1)[0] if kind == 'srv' else name
    sections = [(package, kind, interface)] + [
        tuple(ref.split('/')) for ref in _nested_types(store, msgtype)
    ]
    texts = []
    for ref_package, ref_kind, ref_name in sections:
        path = share_directory(ref_package) / ref_kind / f'{ref_name}.idl'
        try:
            texts.append(
                f'{IDL_SEPARATOR}IDL: {ref_package}/{ref_kind}/{ref_name}\n{read_idl(path)}'
            )
        except OSError as err:
            raise BagError(f'cannot read the definition of {msgtype!r}: {err}') from err
    return ''.join(texts)
