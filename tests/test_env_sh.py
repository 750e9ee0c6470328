"""
``tools/env.sh``, sourced in a fresh bash, exports what every clothmocap process runs with:
the DDS settings of ``clothmocap_bringup.dds`` and one OpenBLAS thread unless the caller
chose a number.
"""

import os
import subprocess

import pytest

from clothmocap_bringup.dds import ros_env

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV_SH = os.path.join(ROOT, 'tools', 'env.sh')


def _sourced(**preset):
    """Return the environment of a bash that sourced tools/env.sh (``preset`` set before).

    What env.sh sets is removed from the inherited environment first (pytest itself runs in
    a sourced shell), so that it can only come from this env.sh.
    """
    drop = set(ros_env(0)) | {'CLOTHMOCAP_DOMAIN_ID', 'OPENBLAS_NUM_THREADS'}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(preset)
    out = subprocess.run(['bash', '-c', f'. "{ENV_SH}" && env -0'], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return dict(item.split('=', 1) for item in out.stdout.split('\0') if '=' in item)


@pytest.fixture(scope='module', autouse=True)
def _workspace():
    if not os.path.isfile(os.path.join(ROOT, 'install', 'setup.bash')):
        pytest.skip('workspace not built (make setup)')


def test_env_sh_exports_the_dds_settings_and_one_openblas_thread():
    env = _sourced()
    assert env['OPENBLAS_NUM_THREADS'] == '1'
    assert 100 <= int(env['ROS_DOMAIN_ID']) <= 200
    for key, value in ros_env().items():
        assert env.get(key) == value, key


def test_env_sh_keeps_the_callers_openblas_threads():
    assert _sourced(OPENBLAS_NUM_THREADS='2')['OPENBLAS_NUM_THREADS'] == '2'
