"""
The clothmocap_msgs interface definitions for rosbags.

Pure helpers (no rclpy import): find the package's own ``.msg`` files and register them in a
rosbags typestore, so bags with ClothMesh / Wind / TrackingStatus can be written and read
without a ROS installation.
"""

import glob
import os

PACKAGE = 'clothmocap_msgs'


def msg_dir():
    """
    Return the directory holding the clothmocap_msgs ``.msg`` files.

    The installed share directory (``share/clothmocap_msgs/msg``, found through the ament
    index) comes first; the source tree (``src/clothmocap_msgs/msg`` next to this package)
    is the fallback, so the helper also works from PYTHONPATH before a build.
    """
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(get_package_share_directory(PACKAGE), 'msg'))
    except (ImportError, LookupError, ValueError):
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    src = os.path.dirname(os.path.dirname(os.path.realpath(here)))
    candidates.append(os.path.join(src, PACKAGE, 'msg'))
    for path in candidates:
        if glob.glob(os.path.join(path, '*.msg')):
            return path
    raise FileNotFoundError(f'{PACKAGE}: no .msg files found (looked in {candidates})')


def msg_definitions(directory=None):
    """
    Return the clothmocap_msgs message definitions.

    Returns
    -------
    dict of str to str
        ``'clothmocap_msgs/msg/<Name>'`` -> the text of ``<Name>.msg``.
    """
    directory = directory or msg_dir()
    defs = {}
    for path in sorted(glob.glob(os.path.join(directory, '*.msg'))):
        name = os.path.splitext(os.path.basename(path))[0]
        with open(path, encoding='utf-8') as f:
            defs[f'{PACKAGE}/msg/{name}'] = f.read()
    if not defs:
        raise FileNotFoundError(f'{directory}: no .msg files')
    return defs


def register_types(typestore, directory=None):
    """
    Register the clothmocap_msgs types in a rosbags typestore; return the typestore.

    ``typestore`` is a ``rosbags.typesys.store.Typestore``, e.g.
    ``get_typestore(Stores.ROS2_JAZZY)``.
    """
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in msg_definitions(directory).items():
        try:
            types.update(get_types_from_msg(text, name))
        except Exception as exc:  # rosbags raises several parser error types
            raise ValueError(f'{name}.msg: cannot parse: {exc}') from exc
    typestore.register(types)
    return typestore


def typestore(directory=None):
    """Return a ROS 2 Jazzy rosbags typestore with the clothmocap_msgs types registered."""
    from rosbags.typesys import get_typestore, Stores

    return register_types(get_typestore(Stores.ROS2_JAZZY), directory)
