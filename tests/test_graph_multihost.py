"""
The graph spread over two "hosts" whose only link is DDS over UDP.

"camera host": the player and one segmentation node per camera; "tracker host": the tracker
and the recorder. With root and ``ip netns`` the two hosts are network namespaces joined by a
veth pair (10.77.x.1 <-> 10.77.x.2), discovery through ROS_STATIC_PEERS, as on two machines;
otherwise (and always, as a second case) separate processes on one machine with the UDP-only
Fast DDS profile (shared memory disabled) and subnet discovery. The segmentation and tracker
nodes are the TEST-ONLY stand-ins of tests/graph_fakes (the transport is under test, not the
algorithms);
the images are full-size 640x480 rgb8, so each one travels as many UDP fragments.
"""

import os
import shutil
import signal
import subprocess
import sys

import pytest

from clothmocap_bringup import bagio, testing
from clothmocap_bringup.dds import free_domain_id, ros_env

FAKES = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'graph_fakes')
CAMERAS = ('cam0', 'cam1')
FRAMES = 10


def _netns_available():
    if os.geteuid() != 0 or shutil.which('ip') is None:
        return False
    name = f'cmprobe{os.getpid()}'
    ok = subprocess.run(['ip', 'netns', 'add', name], capture_output=True).returncode == 0
    if ok:
        subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
    return ok


@pytest.fixture()
def hosts(request):
    """Yield (prefix argv of host A, of host B, env of A, env of B)."""
    domain = free_domain_id()
    if request.param == 'udp-one-host':
        # SUBNET, not LOCALHOST: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the UDP-only
        # profile, best-effort 640x480 images were lost on this machine (19 of 30 delivered
        # at 10 Hz; 30 of 30 with SUBNET or with the shared-memory profile).
        env = dict(os.environ, **ros_env(domain, profile='udp', discovery_range='SUBNET'),
                   PYTHONUNBUFFERED='1')
        yield [], [], env, env
        return
    if not _netns_available():
        pytest.skip('network namespaces need root and ip netns')
    tag = os.getpid() % 200 + 20
    a, b = f'cm_a{tag}', f'cm_b{tag}'
    ip_a, ip_b = f'10.77.{tag}.1', f'10.77.{tag}.2'
    cmds = [['ip', 'netns', 'add', a], ['ip', 'netns', 'add', b],
            ['ip', 'link', 'add', f'cmv{tag}a', 'type', 'veth', 'peer', 'name', f'cmv{tag}b'],
            ['ip', 'link', 'set', f'cmv{tag}a', 'netns', a],
            ['ip', 'link', 'set', f'cmv{tag}b', 'netns', b],
            ['ip', '-n', a, 'addr', 'add', f'{ip_a}/24', 'dev', f'cmv{tag}a'],
            ['ip', '-n', b, 'addr', 'add', f'{ip_b}/24', 'dev', f'cmv{tag}b'],
            ['ip', '-n', a, 'link', 'set', f'cmv{tag}a', 'up'],
            ['ip', '-n', b, 'link', 'set', f'cmv{tag}b', 'up'],
            ['ip', '-n', a, 'link', 'set', 'lo', 'up'], ['ip', '-n', b, 'link', 'set', 'lo', 'up']]
    try:
        for cmd in cmds:
            subprocess.run(cmd, check=True, capture_output=True)
        base = dict(os.environ, **ros_env(domain, profile='udp', discovery_range='SUBNET'),
                    PYTHONUNBUFFERED='1')
        yield (['ip', 'netns', 'exec', a], ['ip', 'netns', 'exec', b],
               dict(base, ROS_STATIC_PEERS=ip_b), dict(base, ROS_STATIC_PEERS=ip_a))
    finally:
        for ns in (a, b):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


@pytest.mark.parametrize('hosts', ['netns', 'udp-one-host'], indirect=True)
def test_lockstep_graph_across_hosts(hosts, tmp_path):
    on_a, on_b, env_a, env_b = hosts
    bag = str(tmp_path / 'bag')
    stamps = testing.write_camera_bag(bag, frames=FRAMES, cameras=CAMERAS, width=640,
                                      height=480)
    out = str(tmp_path / 'out')
    py = sys.executable
    procs = []

    def start(prefix, env, argv, **kw):
        p = subprocess.Popen(prefix + argv, env=env, stderr=subprocess.PIPE, text=True, **kw)
        procs.append(p)
        return p

    try:
        for cam in CAMERAS:
            start(on_a, env_a, [py, os.path.join(FAKES, 'fake_segmentation.py'), '--ros-args',
                                '-r', f'__ns:=/{cam}'], stdout=subprocess.DEVNULL)
        start(on_b, env_b, [py, os.path.join(FAKES, 'fake_tracker.py'), '--cameras',
                            *CAMERAS], stdout=subprocess.DEVNULL)
        rec = start(on_b, env_b, [py, '-m', 'clothmocap_bringup.recorder', out,
                                  '/joint_states', '/tracking_status',
                                  *(f'/{c}/silhouette' for c in CAMERAS), '--header-stamps',
                                  '--events'], stdout=subprocess.PIPE)
        waits = []
        for cam in CAMERAS:
            waits += ['--wait-sub', f'/{cam}/image_raw=1', '--wait-sub', f'/{cam}/silhouette=2']
        player = subprocess.run(
            on_a + [py, '-m', 'clothmocap_bringup.player', bag, '--lockstep', '--events',
                    '--topics', *(f'/{c}/image_raw' for c in CAMERAS), *waits,
                    '--wait-sub', '/joint_states=1', '--wait-sub', '/tracking_status=2',
                    '--frame-timeout', '10', '--startup-timeout', '40'],
            env=env_a, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr
        assert player.stdout.count('"event":"frame"') == FRAMES, player.stderr
        assert '"timeouts":0' in player.stdout
        rec.send_signal(signal.SIGINT)
        rec_out, rec_err = rec.communicate(timeout=30)
        assert rec.returncode == 0, rec_err
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    msgs = bagio.read_messages(out)
    assert [bagio.stamp_of(m) for _, m in msgs['/joint_states']] == stamps
    assert [bagio.stamp_of(m) for _, m in msgs['/tracking_status']] == stamps
    for cam in CAMERAS:
        sil = [m for _, m in msgs[f'/{cam}/silhouette']]
        assert [bagio.stamp_of(m) for m in sil] == stamps
        assert {(m.width, m.height, len(m.data)) for m in sil} == {(640, 480, 640 * 480)}
