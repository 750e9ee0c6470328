"""TEST-ONLY stand-in for the tracker node (not the real tracker: no tracking at all).

Subscribes every camera's silhouette (cameras from --cameras), groups them by exact stamp and,
once all cameras of a stamp are in (or after --camera-timeout s), publishes for that stamp what
the real tracker publishes, in the same order: shape priors, /joint_states (zeros),
/root_pose, /cloth_mesh (empty), /cloth_marker, then /tracking_status (OUTCOME_OK, or
OUTCOME_DEFECT if a camera was missing). ``--die-after N`` exits with status 3 after N frames
(to test restarts); ``--delay S`` sleeps S s per frame.
"""

import argparse
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from clothmocap_msgs.msg import ClothMesh, TrackingStatus
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from visualization_msgs.msg import Marker

JOINTS = ['left_hip_flexion', 'left_hip_abduction', 'left_hip_rotation', 'left_knee_flexion',
          'right_hip_flexion', 'right_hip_abduction', 'right_hip_rotation', 'right_knee_flexion']


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--cameras', nargs='+', required=True)
    p.add_argument('--camera-timeout', type=float, default=1.0)
    p.add_argument('--die-after', type=int, default=0)
    p.add_argument('--delay', type=float, default=0.0)
    args = p.parse_args(remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = rclpy.create_node('tracker')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    # The real tracker's output QoS (transient local, see fake_segmentation.py).
    out_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {
        'js': node.create_publisher(JointState, '/joint_states', out_qos),
        'root': node.create_publisher(PoseStamped, '/root_pose', out_qos),
        'mesh': node.create_publisher(ClothMesh, '/cloth_mesh', out_qos),
        'marker': node.create_publisher(Marker, '/cloth_marker', out_qos),
        'status': node.create_publisher(TrackingStatus, '/tracking_status', out_qos),
    }
    priors = {c: node.create_publisher(Image, f'/{c}/shape_prior', qos) for c in args.cameras}
    pending = {}
    state = {'frames': 0, 'defects': 0}

    def finish(stamp_key):
        headers, t0 = pending.pop(stamp_key)
        header = next(iter(headers.values()))
        if args.delay:
            time.sleep(args.delay)
        for c in args.cameras:
            priors[c].publish(Image(header=header, height=0, width=0, encoding='mono8'))
        js = JointState(header=header, name=JOINTS, position=[0.0] * len(JOINTS))
        js.header.frame_id = 'world'
        pubs['js'].publish(js)
        pose = PoseStamped(header=header)
        pose.header.frame_id = 'world'
        pose.pose.orientation.w = 1.0
        pubs['root'].publish(pose)
        pubs['mesh'].publish(ClothMesh(header=pose.header))
        pubs['marker'].publish(Marker(header=pose.header, type=Marker.TRIANGLE_LIST))
        missing = [c for c in args.cameras if c not in headers]
        st = TrackingStatus(header=pose.header, frame_index=state['frames'],
                            cameras=sorted(headers))
        if missing:
            state['defects'] += 1
            st.outcome = TrackingStatus.OUTCOME_DEFECT
            st.reason = 'missing camera ' + ', '.join(missing)
        st.defects = state['defects']
        pubs['status'].publish(st)
        state['frames'] += 1
        if args.die_after and state['frames'] >= args.die_after:
            sys.exit(3)

    def on_sil(cam):
        def cb(msg):
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            entry = pending.setdefault(key, ({}, time.monotonic()))
            entry[0][cam] = msg.header
            if len(entry[0]) == len(args.cameras):
                finish(key)
        return cb

    for c in args.cameras:
        node.create_subscription(Image, f'/{c}/silhouette', on_sil(c), qos)

    def check_timeouts():
        now = time.monotonic()
        for key in [k for k, (_, t0) in pending.items() if now - t0 > args.camera_timeout]:
            finish(key)

    node.create_timer(0.05, check_timeouts)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
