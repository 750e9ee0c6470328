"""
``clothmocap topic list|echo|hz`` see a live publisher (a looping ``clothmocap replay``).
"""

import os
import re
import signal
import subprocess
import sys

import pytest

from clothmocap_bringup import testing
from clothmocap_bringup.dds import free_domain_id, ros_env


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


@pytest.fixture(scope='module')
def live_replay(tmp_path_factory):
    bag = str(tmp_path_factory.mktemp('topic') / 'bag')
    stamps = testing.write_camera_bag(bag, frames=10, cameras=('cam0',),
                                      period_ns=50_000_000)  # 20 Hz
    env = dict(os.environ, **ros_env(free_domain_id()), PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(_cli('replay', bag, '--loop'), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    yield env, stamps
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _run(env, *args, timeout=40):
    r = subprocess.run(_cli(*args), env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_topic_list(live_replay):
    env, _ = live_replay
    out = _run(env, 'topic', 'list', '-t', '--wait', '3')
    assert '/cam0/image_raw [sensor_msgs/msg/Image]' in out.splitlines()
    assert '/cam0/camera_info [sensor_msgs/msg/CameraInfo]' in out.splitlines()
    out = _run(env, 'topic', 'list', '-v', '--wait', '3')
    assert re.search(r'^/cam0/image_raw \[sensor_msgs/msg/Image\] publishers: 1 ', out, re.M)


def test_topic_echo(live_replay):
    env, stamps = live_replay
    out = _run(env, 'topic', 'echo', '/cam0/camera_info', '-n', '2', '--timeout', '20')
    assert out.count('---') == 2
    secs = {s // 1_000_000_000 for s in stamps}
    m = re.search(r'^    sec: (\d+)$', out, re.M)
    assert m and int(m.group(1)) in secs
    assert "distortion_model: 'plumb_bob'" in out
    out = _run(env, 'topic', 'echo', '/cam0/image_raw', '--once', '--timeout', '20')
    assert "encoding: 'rgb8'" in out and 'width: 64' in out
    assert re.search(r'^data: \[.*\]  # 9216 items$', out, re.M)  # abbreviated


def test_topic_hz(live_replay):
    env, _ = live_replay
    out = _run(env, 'topic', 'hz', '/cam0/image_raw', '-n', '3', '--wait', '10')
    rates = [float(x) for x in re.findall(r'average rate: ([\d.]+)', out)]
    assert rates, out
    assert 14.0 < rates[-1] < 26.0  # 20 Hz bag (loop restarts add one short/long period)


def test_echo_unknown_topic_fails_cleanly(live_replay):
    env, _ = live_replay
    r = subprocess.run(_cli('topic', 'echo', '/nothing_here', '--wait', '1'), env=env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert r.stderr.strip() == '/nothing_here: no publisher found within 1 s'
