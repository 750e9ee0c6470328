"""The tracker node in-process: silhouettes in, pose / cloth / priors / status out."""

import os
import random
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('clothmocap_msgs.msg')

from clothmocap_core import kinematics as kin  # noqa: E402
from clothmocap_core.rig import save_rig  # noqa: E402
from clothmocap_core.subject import save_subject  # noqa: E402
from clothmocap_msgs.msg import ClothMesh, TrackingStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402

from clothmocap_tracker import synthetic_scene as ss  # noqa: E402
from clothmocap_tracker.node import mask_to_image, TrackerNode  # noqa: E402


@pytest.fixture
def ros():
    os.environ['ROS_DOMAIN_ID'] = str(random.randint(100, 200))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def _silhouette_msg(mask, stamp_ns, cam):
    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return mask_to_image(mask, msg.header, cam.frame_id)


def test_node_tracks_frames_and_flags_a_missing_camera(ros, tmp_path):
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    save_rig(rig, tmp_path / 'rig.yaml')
    save_subject(subject, str(tmp_path))
    node = TrackerNode(context=ros, parameter_overrides=[
        Parameter('rig_file', value=str(tmp_path / 'rig.yaml')),
        Parameter('subject_file', value=str(tmp_path / 'subject.yaml')),
        Parameter('camera_timeout', value=0.3),
        Parameter('scale', value=1.0)])
    probe = rclpy.create_node('probe', context=ros)
    got = {'status': [], 'joints': [], 'root': [], 'mesh': [], 'prior': []}
    probe.create_subscription(TrackingStatus, 'tracking_status',
                              got['status'].append, 10)
    probe.create_subscription(JointState, 'joint_states',
                              got['joints'].append, 10)
    probe.create_subscription(PoseStamped, 'root_pose', lambda m: got['root'].append(m), 10)
    probe.create_subscription(ClothMesh, 'cloth_mesh', lambda m: got['mesh'].append(m), 10)
    probe.create_subscription(Image, 'cam0/shape_prior', lambda m: got['prior'].append(m), 10)
    pubs = {c.name: probe.create_publisher(Image, f'{c.name}/silhouette', 10)
            for c in rig.cameras}
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(probe)

    def spin_until(cond, timeout=20.0):
        deadline = time.monotonic() + timeout
        while not cond() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        return cond()

    # Wait for discovery of every silhouette subscription.
    assert spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    assert spin_until(lambda: probe.count_publishers('tracking_status') > 0)
    M, th = ss.walk(4)
    stamps = [1_000_000_000 + 33_333_333 * i for i in range(4)]
    try:
        for i, stamp in enumerate(stamps):
            sil = ss.render(rig, subject, M[i], th[i])
            for cam in rig.cameras:
                if i == 2 and cam.name == 'cam3':
                    continue        # camera missing: tracked after camera_timeout
                pubs[cam.name].publish(_silhouette_msg(sil[cam.name], stamp, cam))
            assert spin_until(lambda: len(got['status']) > i), f'no status for frame {i}'
        status = got['status']
        assert [s.header.stamp.nanosec for s in status] == [s % 10 ** 9 for s in stamps]
        assert [s.frame_index for s in status] == [0, 1, 2, 3]
        assert status[2].cameras == ['cam0', 'cam1', 'cam2'] and 'cam3' in status[2].reason
        assert status[2].outcome == TrackingStatus.OUTCOME_DOUBTFUL
        assert len(status[1].contour_residual_px) == 4
        assert all(np.isfinite(s.contour_residual_px).all() for s in status)
        assert spin_until(lambda: len(got['joints']) == 4 and len(got['prior']) == 4, 5.0)
        js = got['joints'][-1]
        assert list(js.name) == list(kin.JOINT_NAMES) and np.all(np.isfinite(js.position))
        assert js.header.stamp.nanosec == stamps[-1] % 10 ** 9
        knee = np.degrees(js.position[3])
        assert abs(knee - np.degrees(th[3, 3])) < 8.0
        p = got['root'][-1].pose.position
        true = M[3][:3, 3]
        assert np.hypot(p.x - true[0], p.y - true[1]) < 0.05
        assert got['mesh'][-1].garment_type == ClothMesh.GARMENT_NONE
        prior = got['prior'][-1]
        assert (prior.width, prior.height, prior.encoding) == (320, 240, 'mono8')
    finally:
        ex.shutdown()
        probe.destroy_node()
        node.destroy_node()
