"""
Player and recorder: pure helpers, and replay -> record round trips between processes.

The bags are generated into tmp_path with rosbags (clothmocap_bringup.testing); the processes
talk over DDS in an isolated free ROS domain (clothmocap_bringup.dds.ros_env).
"""

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from clothmocap_bringup import bagio, testing
from clothmocap_bringup.dds import free_domain_id, ros_env
from clothmocap_bringup.player import parse_count_spec, restamp
from clothmocap_bringup.progress import format_duration, Progress
from clothmocap_bringup.topic import RateMeter


# -- pure helpers -------------------------------------------------------------------------

def _status_cdr(stamp_ns, index=0):
    store = bagio.typestore()
    TS = store.types['clothmocap_msgs/msg/TrackingStatus']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    sec, ns = divmod(stamp_ns, 1_000_000_000)
    msg = TS(header=Header(stamp=Time(sec=sec, nanosec=ns), frame_id='world'),
             frame_index=index, iterations=3, cameras=['cam0'],
             contour_residual_px=np.array([1.5], dtype=np.float32), converged=True,
             processing_time_ms=12.5, outcome=0, reason='', defects=0)
    return store.serialize_cdr(msg, 'clothmocap_msgs/msg/TrackingStatus')


@pytest.mark.parametrize('stamp', [0, 1, 999_999_999, 1_700_000_000_123_456_789])
def test_header_stamp_and_restamp(stamp):
    raw = _status_cdr(stamp)
    assert bagio.header_stamp_ns(raw) == stamp
    shifted = restamp(raw, 2_500_000_001)
    assert bagio.header_stamp_ns(shifted) == stamp + 2_500_000_001
    assert shifted[12:] == raw[12:] and len(shifted) == len(raw)
    assert restamp(raw, 0) is raw


def test_clock_cdr_deserializes():
    store = bagio.typestore()
    msg = store.deserialize_cdr(bagio.clock_cdr(3_000_000_007), bagio.CLOCK_TYPE)
    assert (msg.clock.sec, msg.clock.nanosec) == (3, 7)


def test_iter_frames_groups_by_stamp_and_skips_duplicates(tmp_path):
    stamps = testing.write_camera_bag(
        str(tmp_path / 'bag'), frames=4, cameras=('cam0', 'cam1'),
        extra=lambda w, k, t: None)
    # A bag where frame 2's cam1 image repeats frame 1's stamp (logged at frame 2's time).
    store = bagio.typestore()
    w = bagio.BagWriter(str(tmp_path / 'dup'))
    for cam in ('cam0', 'cam1'):
        w.add_topic(f'/{cam}/image_raw', bagio.IMAGE_TYPE)
    img = np.zeros((4, 6, 3), np.uint8)
    for k, t in enumerate(stamps):
        for cam in ('cam0', 'cam1'):
            header_t = stamps[1] if (k == 2 and cam == 'cam1') else t
            raw = store.serialize_cdr(testing.image_msg(header_t, cam, img), bagio.IMAGE_TYPE)
            w.write(f'/{cam}/image_raw', t, raw)
    w.close()
    reader = bagio.open_reader(str(tmp_path / 'bag'))
    frames = list(bagio.iter_frames(reader, bagio.camera_topics(['cam0', 'cam1'])))
    reader.close()
    assert [f.stamp_ns for f in frames] == stamps
    assert all(len(f.messages) == 4 for f in frames)
    reader = bagio.open_reader(str(tmp_path / 'dup'))
    skipped = []
    frames = list(bagio.iter_frames(reader, {'/cam0/image_raw', '/cam1/image_raw'},
                                    skipped=skipped))
    assert [f.stamp_ns for f in frames] == stamps
    assert [len(f.messages) for f in frames] == [2, 2, 1, 2]
    assert skipped == [('/cam1/image_raw', stamps[1])]
    by_log = list(bagio.iter_frames(reader, {'/cam0/image_raw', '/cam1/image_raw'}, by='log'))
    assert [len(f.messages) for f in by_log] == [2, 2, 2, 2]
    reader.close()


def test_lockstep_reads_the_next_frame_while_the_graph_works():
    # Lockstep: the next frame is read from the bag after a frame is published and before
    # its status is awaited, so the player's share of a frame is only the publishing.
    from clothmocap_bringup.player import Player
    log = []
    player = Player.__new__(Player)
    player.mode, player.stop, player.late = 'lockstep', None, 0
    player.frames_published = 0
    player.events = lambda *a, **k: None
    player.flush = lambda: []
    player.published, player.status_count = {}, {}
    player.skipped, player.timeouts, player.outcomes = [], [], {}
    player.unexpected_status = 0

    def frames():
        for k in range(3):
            log.append(('read', k))
            yield k, 0, 0

    def publish(frame, delta, retry=False):
        log.append(('publish', frame))
        player.frames_published += 1
        return frame

    player._frames = frames
    player._publish = publish
    player._await_status = lambda frame, delta, stamp, index: log.append(('status', frame))
    summary = player.play()
    assert log == [('read', 0), ('publish', 0), ('read', 1), ('status', 0), ('publish', 1),
                   ('read', 2), ('status', 1), ('publish', 2), ('status', 2)]
    assert summary['frames'] == 3


def test_count_specs():
    assert parse_count_spec(['/a=2', '/b'], 'x') == {'/a': 2, '/b': 1}
    with pytest.raises(ValueError, match='/a=z'):
        parse_count_spec(['/a=z'], '--wait-sub')
    with pytest.raises(ValueError, match='absolute'):
        parse_count_spec(['a=1'], '--wait-sub')


def test_progress_and_rate_meter(capsys):
    assert format_duration(75) == '1:15' and format_duration(3725) == '1:02:05'
    assert format_duration(None) == '--:--'
    p = Progress(20, every=10)
    p.t0 = time.monotonic() - 2.0
    for k in range(1, 21):
        p.update(k)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[-1].startswith('progress: 20/20 frames')
    m = RateMeter(window=10)
    for k in range(30):
        m.tick(k * 0.05)
    rate, lo, hi, std, n = m.stats()
    assert rate == pytest.approx(20.0) and n == 10 and std == pytest.approx(0.0, abs=1e-9)


# -- processes ----------------------------------------------------------------------------

@pytest.fixture()
def ros_environ():
    return dict(os.environ, **ros_env(free_domain_id()), PYTHONUNBUFFERED='1')


def _module(name, *args):
    return [sys.executable, '-m', f'clothmocap_bringup.{name}', *args]


def _pipes(proc):
    """Read ``proc``'s stdout and stderr on threads (a blocking readline cannot time out)."""
    if not hasattr(proc, 'lines'):
        proc.lines, proc.err = queue.Queue(), []

        def out():
            for line in proc.stdout:
                proc.lines.put(line)
            proc.lines.put(None)

        def err():
            proc.err.extend(proc.stderr)

        proc.readers = [threading.Thread(target=f, daemon=True) for f in (out, err)]
        for t in proc.readers:
            t.start()
    return proc.lines


def _finish(proc, timeout=30):
    q = _pipes(proc)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f'{proc.args} timed out\n{"".join(proc.err)[-3000:]}')
    for t in proc.readers:
        t.join(timeout=10)
    out = []
    while not q.empty():
        line = q.get()
        if line is not None:
            out.append(line)
    return proc.returncode, ''.join(out), ''.join(proc.err)


def _wait_for_line(proc, needle, timeout=20):
    q = _pipes(proc)
    deadline = time.monotonic() + timeout
    lines = []
    while True:
        try:
            line = q.get(timeout=max(deadline - time.monotonic(), 0.0))
        except queue.Empty:
            break
        if line is None:        # end of output: keep the marker for _finish
            q.put(None)
            break
        lines.append(line)
        if needle in line:
            return lines
    pytest.fail(f'{needle!r} not seen from {proc.args[2]} within {timeout} s; got {lines}')


def test_replay_record_round_trip(tmp_path, ros_environ):
    """Every message and stamp survives bag -> player -> DDS -> recorder -> bag."""
    src = str(tmp_path / 'in')
    stamps = testing.write_camera_bag(
        src, frames=8, cameras=('cam0', 'cam1'),
        extra=lambda w, k, t: (w.add_topic('/tracking_status', bagio.OUTPUT_TOPICS[
            '/tracking_status']), w.write('/tracking_status', t, _status_cdr(t, k))))
    out = str(tmp_path / 'out')
    topics = ['/cam0/image_raw', '/cam0/camera_info', '/cam1/image_raw', '/cam1/camera_info',
              '/tracking_status']
    rec = subprocess.Popen(_module('recorder', out, *topics, '--events', '--header-stamps'),
                           env=ros_environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        player = subprocess.run(
            _module('player', src, '--rate', '4', '--wait-subscribers', '--events'),
            env=ros_environ, capture_output=True, text=True, timeout=60)
        assert player.returncode == 0, player.stderr
        assert '"event":"done"' in player.stdout
        # Stop once the last frame's status is written: a fixed 0.5 s wait lost the last
        # image on a loaded machine (load average 6); the recorder's drain takes the rest.
        _wait_for_line(rec, '"event":"status","n":8,', timeout=30)
    finally:
        rec.send_signal(signal.SIGINT)
    rc, rec_out, rec_err = _finish(rec)
    assert rc == 0, rec_err
    assert '"event":"closed"' in rec_out
    a = bagio.read_messages(src)
    b = bagio.read_messages(out)
    assert sorted(a) == sorted(b) == sorted(topics)
    for topic in topics:
        assert [bagio.stamp_of(m) for _, m in b[topic]] == stamps, topic
        assert [t for t, _ in b[topic]] == stamps, topic  # log time = header stamp
        for (_, ma), (_, mb) in zip(a[topic], b[topic]):
            if hasattr(ma, 'data'):
                assert np.array_equal(ma.data, mb.data)
                assert (ma.width, ma.height, ma.encoding) == (mb.width, mb.height, mb.encoding)
            elif hasattr(ma, 'k'):
                assert np.array_equal(ma.k, mb.k)
            else:
                assert (ma.frame_index, ma.cameras, ma.processing_time_ms) == \
                       (mb.frame_index, mb.cameras, mb.processing_time_ms)


def test_replay_filter_offset_clock_and_record_after_sigint(tmp_path, ros_environ):
    """Topic filter, start offset and /clock of replay; the recorder's bag after Ctrl-C."""
    src = str(tmp_path / 'in')
    stamps = testing.write_camera_bag(src, frames=10, cameras=('cam0', 'cam1'),
                                      period_ns=50_000_000)
    out = str(tmp_path / 'out')
    rec = subprocess.Popen(_module('recorder', out, '/cam0/image_raw', '/cam1/image_raw',
                                   '/clock', '--events'),
                           env=ros_environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    player = subprocess.Popen(
        _module('player', src, '--topics', '/cam0/image_raw', '--start-offset', '0.2',
                '--clock', '--loop', '--wait-sub', '/cam0/image_raw=1', '--wait-sub',
                '/clock=1', '--events'),
        env=ros_environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_line(rec, '"event":"subscribed","topic":"/clock"', timeout=30)
        _wait_for_line(player, '"event":"published"', timeout=30)
        time.sleep(1.5)  # a few passes of the 0.25 s remaining after the offset
        rec.send_signal(signal.SIGINT)
        rc, rec_out, rec_err = _finish(rec)
    finally:
        player.send_signal(signal.SIGINT)
    prc, p_out, p_err = _finish(player)
    assert prc == 0, p_err
    assert rc == 0, rec_err
    b = bagio.read_messages(out)
    assert '/cam1/image_raw' not in b  # filtered out by the player
    got = [bagio.stamp_of(m) for _, m in b['/cam0/image_raw']]
    assert len(got) >= 5
    assert set(got) <= set(stamps[4:])  # offset 0.2 s = 4 frames of 50 ms
    assert set(stamps[4:]) <= set(got)  # several loops: every remaining frame seen
    clocks = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for _, m in b['/clock']]
    assert len(clocks) >= 10
    assert min(clocks) >= stamps[4] and max(clocks) <= stamps[-1] + 50_000_000


def test_a_late_recorder_subscription_still_gets_the_first_silhouette(monkeypatch):
    """The race behind a CI failure: the player starts when the graph lists the recorder's
    silhouette subscription, but the segmentation node's publisher may match it only after
    the first silhouette; transient-local durability on both sides delivers it anyway."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from clothmocap_bringup.rosutil import publisher_qos, subscription_qos
    from clothmocap_segmentation import synthetic as syn
    from clothmocap_segmentation.node import SegmentationNode

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=free_domain_id())
    executor = SingleThreadedExecutor(context=context)
    nodes = []

    def spin_until(done, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not done():
            executor.spin_once(timeout_sec=0.05)
        return done()

    try:
        frames, _, _ = syn.sequence(n_frames=1, width=160, height=120, seed=1)
        seg = SegmentationNode(context=context, namespace='cam0')
        probe = rclpy.create_node('probe', context=context)
        nodes += [seg, probe]
        for n in nodes:
            executor.add_node(n)
        pub = probe.create_publisher(Image, '/cam0/image_raw', qos_profile_sensor_data)
        assert spin_until(lambda: pub.get_subscription_count() > 0)
        img = Image()
        img.header.stamp.sec, img.header.frame_id = 7, 'cam0_optical_frame'
        img.height, img.width, img.encoding, img.step = 120, 160, 'rgb8', 480
        img.data = frames[0].tobytes()
        pub.publish(img)
        assert spin_until(lambda: seg.published == 1)   # no silhouette subscriber yet
        rec = rclpy.create_node('recorder', context=context)
        nodes.append(rec)
        executor.add_node(rec)
        assert spin_until(lambda: rec.count_publishers('/cam0/silhouette') > 0)
        qos = subscription_qos(rec, '/cam0/silhouette', depth=10)
        assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert subscription_qos(rec, '/cam0/image_raw').durability == DurabilityPolicy.VOLATILE
        assert subscription_qos(rec, '/cam0/silhouette', latched=False).durability \
            == DurabilityPolicy.VOLATILE
        assert publisher_qos().durability == DurabilityPolicy.VOLATILE
        got = []
        rec.create_subscription(Image, '/cam0/silhouette', got.append, qos)
        assert spin_until(lambda: got), 'the silhouette published before the match was lost'
        assert got[0].header.stamp.sec == 7 and len(got) == 1
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
