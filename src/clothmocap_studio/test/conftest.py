"""Shared fixtures: small sequences generated once per test session into a temporary folder."""

import os

import pytest

from clothmocap_studio.sequence import Manifest, generate

SMALL = {
    'motion': {'type': 'walking', 'standing_frames': 10},
    'garment': {'type': 'skirt'},
    'frames': 14, 'fps': 25, 'seed': 5,
    'rig': {'width': 320, 'height_px': 240, 'focal': [260, 290]},
}


@pytest.fixture(scope='session')
def small_seq(tmp_path_factory):
    """A 14-frame, 4-camera, 320x240 skirt sequence with dark, dropped and duplicated images."""
    out = str(tmp_path_factory.mktemp('seq') / 'small')
    doc = dict(SMALL, faults={'dark': [{'camera': 'cam1', 'start': 11, 'frames': 2}],
                              'drop': [{'camera': 'cam0', 'frames': [12]}],
                              'duplicate': [{'camera': 'cam3', 'frames': [13]}]})
    summary = generate(Manifest(doc, where='small.yaml'), out)
    return out, summary


@pytest.fixture(scope='session')
def clean_seq(tmp_path_factory):
    """A clean 12-frame full-size (640x480) shorts sequence in sqlite3 storage."""
    out = str(tmp_path_factory.mktemp('seq') / 'clean')
    doc = dict(SMALL, frames=12, garment={'type': 'shorts'}, storage='sqlite3', seed=9,
               rig={}, motion={'type': 'knee_pulling', 'standing_frames': 10})
    generate(Manifest(doc, where='clean.yaml'), out)
    return out


def pytest_configure(config):
    os.environ.setdefault('NUMBA_CACHE_DIR', os.path.join(os.path.expanduser('~'), '.cache',
                                                          'numba'))
