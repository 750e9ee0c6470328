#!/usr/bin/env python3
"""
Rewrite the wheel builder's paths in the ROS wheels' exported CMake files.

The ros-jazzy-* wheels are built under /opt/python/cpXY-cpXY, and their exported CMake files
(``<venv>/share/*/cmake/*.cmake``) name that builder's Python include directory and numpy
include directory. CMake then fails in ``rosidl_generate_interfaces`` because those paths do
not exist here. This rewrites them to this interpreter's ``sysconfig`` include directory and
``numpy.get_include()``. Idempotent: a patched file no longer contains the builder prefix.

Usage: python tools/patch_ros_cmake.py [PREFIX]   (PREFIX defaults to sys.prefix)
"""

import glob
import os
import re
import sys
import sysconfig

import numpy

BUILDER = re.compile(r'/opt/python/cp3\d+-cp3\d+')
NUMPY_INC = re.compile(
    r'/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/(?:_?core)/include')
PYTHON_INC = re.compile(r'/opt/python/cp3\d+-cp3\d+/include/python3\.\d+')


def patch(prefix):
    """Patch every exported CMake file under prefix; return (files patched, files left)."""
    python_inc = sysconfig.get_paths()['include']
    numpy_inc = numpy.get_include()
    if not os.path.isfile(os.path.join(python_inc, 'Python.h')):
        sys.exit(f'{python_inc}: Python.h missing (install the Python development headers)')
    patched, left = [], []
    files = glob.glob(os.path.join(prefix, 'share', '*', 'cmake', '*.cmake'))
    files += glob.glob(os.path.join(prefix, 'lib', 'cmake', '*', '*.cmake'))
    for path in files:
        with open(path, encoding='utf-8') as f:
            text = f.read()
        if '/opt/python/' not in text:
            continue
        new = NUMPY_INC.sub(numpy_inc, text)
        new = PYTHON_INC.sub(python_inc, new)
        if BUILDER.search(new):
            left.append(path)
        if new != text:
            with open(path, 'w', encoding='utf-8') as f:
                f.write(new)
            patched.append(path)
    return patched, left


def main():
    prefix = sys.argv[1] if len(sys.argv) > 1 else sys.prefix
    patched, left = patch(prefix)
    if patched:
        print(f'patch_ros_cmake: rewrote builder paths in {len(patched)} CMake files')
    for path in left:
        print(f'patch_ros_cmake: warning: {path}: unknown /opt/python path left', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
