"""
The pose a restarted tracker resumes from: :class:`clothmocap_bringup.run.LastPose` and
:func:`clothmocap_bringup.run.resume_parameters` (no ROS graph; the multi-process test is
test_graph_tracker_restart.py).
"""

import yaml

from clothmocap_bringup.run import LastPose, resume_parameters
from clothmocap_core.kinematics import JOINT_NAMES


def _js(stamp, values, names=JOINT_NAMES):
    return {'event': 'pose', 'topic': '/joint_states', 'stamp': stamp, 'name': list(names),
            'position': list(values)}


def _root(stamp, pose):
    return {'event': 'pose', 'topic': '/root_pose', 'stamp': stamp, 'pose': list(pose)}


def test_newest_complete_pose_in_contract_order():
    last = LastPose()
    assert last.newest() is None
    theta = [0.1 * i for i in range(len(JOINT_NAMES))]
    last.add(_js(10, theta[::-1], names=JOINT_NAMES[::-1]))      # any name order
    last.add(_root(10, [1, 2, 0.9, 0, 0, 0, 1]))
    last.add(_js(20, theta))                  # newer, but its root pose never came
    assert last.newest() == (10, [1.0, 2.0, 0.9, 0.0, 0.0, 0.0, 1.0], theta)
    last.add(_root(20, [1, 2, float('nan'), 0, 0, 0, 1]))        # non-finite: not usable
    assert last.newest()[0] == 10
    last.add(_root(20, [1.1, 2, 0.9, 0, 0, 0, 1]))
    assert last.newest()[0] == 20


def test_incomplete_joint_states_are_not_resumed_from():
    last = LastPose()
    last.add(_js(5, [0.0] * 8, names=JOINT_NAMES[:8]))
    last.add(_root(5, [0, 0, 1, 0, 0, 0, 1]))
    assert last.newest() is None


def test_keeps_only_recent_stamps():
    last = LastPose(keep=3)
    for t in range(10):
        last.add(_root(t, [0, 0, 1, 0, 0, 0, 1]))
    assert sorted(last.parts) == [7, 8, 9]


def test_resume_parameters_are_ros_double_arrays():
    args = resume_parameters([0, 1, 2.5, 0, 0, 0, 1], [0] * len(JOINT_NAMES), 41)
    assert args[0] == '--ros-args'
    params = dict(a.split(':=') for a in args[2::2])
    pose = yaml.safe_load(params['initial_root_pose'])
    theta = yaml.safe_load(params['initial_joint_angles'])
    # Every entry a float (a ROS double array may not mix in integers).
    assert pose == [0.0, 1.0, 2.5, 0.0, 0.0, 0.0, 1.0] and all(type(v) is float for v in pose)
    assert len(theta) == len(JOINT_NAMES) and all(type(v) is float for v in theta)
    assert params['resume_frame'] == '41'


def test_recorder_pose_event_from_raw_cdr():
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from clothmocap_bringup.recorder import pose_event, POSE_TOPICS
    js = JointState(name=list(JOINT_NAMES), position=[0.25] * len(JOINT_NAMES))
    js.header.stamp.sec, js.header.stamp.nanosec = 3, 40
    ev = pose_event('/joint_states', serialize_message(js), POSE_TOPICS['/joint_states'])
    assert ev == {'topic': '/joint_states', 'stamp': 3_000_000_040, 'name': list(JOINT_NAMES),
                  'position': [0.25] * len(JOINT_NAMES)}
    ps = PoseStamped()
    ps.header.stamp.sec = 3
    ps.pose.position.x, ps.pose.orientation.w = 1.5, 1.0
    ev = pose_event('/root_pose', serialize_message(ps), POSE_TOPICS['/root_pose'])
    assert ev['stamp'] == 3_000_000_000 and ev['pose'] == [1.5, 0, 0, 0, 0, 0, 1.0]
    assert pose_event('/root_pose', b'\x00\x01garbage', POSE_TOPICS['/root_pose']) is None
    last = LastPose()
    last.add(dict(ev, event='pose'))
    assert last.parts[3_000_000_000]['pose'][0] == 1.5


def test_prefers_a_frame_whose_status_is_in_the_bag():
    """Frame 20's status died with the tracker: it is played again, resumed from frame 10."""
    last = LastPose()
    theta = [0.0] * len(JOINT_NAMES)
    for t in (10, 20):
        last.add(_js(t, theta))
        last.add(_root(t, [0, 0, 1, 0, 0, 0, 1]))
    assert last.newest()[0] == 20           # no status event yet: the newest pose
    last.add({'event': 'status', 'n': 1, 'stamp': 10})
    assert last.newest()[0] == 10
    last.add({'event': 'status', 'n': 2, 'stamp': 20})
    assert last.newest()[0] == 20
