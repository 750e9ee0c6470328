"""
Two processes exchange 640x480 rgb8 images at 30 Hz and a ClothMesh over DDS.

Both run tests/dds_peer.py with the environment of ``clothmocap_bringup.dds.ros_env``: the
shipped Fast DDS profile (32 MiB shared-memory segment + UDPv4), an isolated free
ROS_DOMAIN_ID and localhost-only discovery. No image may be lost or corrupted, the mesh must
arrive equal, and the subscriber must have mapped a shared-memory segment of the profile's size.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from clothmocap_bringup.dds import free_domain_id, profile_path, ros_env

PEER = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'dds_peer.py')
COUNT, RATE = 90, 30.0  # 3 s of one camera
SEGMENT_SIZE = 33554432


def _start(role, env, *extra):
    return subprocess.Popen(
        [sys.executable, PEER, role, '--count', str(COUNT), '--rate', str(RATE), *extra],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc, timeout):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f'{proc.args[2]} peer timed out; stderr:\n{err[-2000:]}')
    assert proc.returncode == 0, f'{proc.args[2]} peer exited {proc.returncode}:\n{err[-2000:]}'
    lines = [line for line in out.splitlines() if line.startswith('{')]
    assert lines, f'{proc.args[2]} peer printed no result; stdout:\n{out}\nstderr:\n{err}'
    return json.loads(lines[-1])


def test_profile_is_the_shipped_one():
    env = ros_env(150)
    path = env['FASTRTPS_DEFAULT_PROFILES_FILE']
    assert path == profile_path('shm') and os.path.isfile(path)
    with open(path) as f:
        text = f.read()
    assert f'<segment_size>{SEGMENT_SIZE}</segment_size>' in text
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in text
    assert '<type>UDPv4</type>' in text
    assert env['ROS_DOMAIN_ID'] == '150'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    with open(profile_path('udp')) as f:
        assert '<type>SHM</type>' not in f.read()


@pytest.mark.parametrize('reliability', ['best_effort', 'reliable'])
def test_two_processes_exchange_images_and_mesh(reliability):
    env = dict(os.environ, **ros_env(free_domain_id()))
    # history depth 10 (1/3 s): margin for scheduler stalls on a busy 2-core machine
    extra = ('--reliability', reliability, '--depth', '10', '--timeout', '20')
    sub = _start('sub', env, *extra)
    pub = None
    try:
        line = sub.stdout.readline()
        assert line.strip() == 'subscriber ready', f'subscriber said {line!r}'
        t0 = time.monotonic()
        pub = _start('pub', env, *extra)
        pub_result = _finish(pub, timeout=30)
        sub_result = _finish(sub, timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        for proc in (sub, pub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    received = sub_result['received']['0']
    lat = np.array(sub_result['latency_ms'])
    print(f'{reliability}: {len(received)}/{COUNT} images in '
          f'{pub_result["seconds"]:.2f} s ({elapsed:.1f} s with start-up), latency p50 '
          f'{np.percentile(lat, 50):.1f} ms p95 {np.percentile(lat, 95):.1f} ms max '
          f'{lat.max():.1f} ms, shm segments {sub_result["shm_segment_sizes"]}')
    assert pub_result['sent'] == COUNT
    # the publisher kept the 30 Hz schedule (a slow machine could otherwise hide losses)
    assert pub_result['seconds'] < COUNT / RATE + 1.0
    assert received == list(range(COUNT)), (
        f'lost images: {sorted(set(range(COUNT)) - set(received))}')
    assert sub_result['corrupt'] == {'0': []}
    assert sub_result['mesh_ok'] is True
    assert pub_result['acked'] is True
    # the shipped profile was in force: a shared-memory segment of its size was mapped
    assert any(s >= SEGMENT_SIZE for s in sub_result['shm_segment_sizes']), (
        sub_result['shm_segment_sizes'])
