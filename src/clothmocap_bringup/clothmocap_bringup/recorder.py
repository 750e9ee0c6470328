"""
The bag recorder: writes live topics into a rosbag2 bag (mcap by default) as raw CDR.

Each requested topic is subscribed once a publisher for it appears, with a QoS compatible with
that publisher (reliable unless it is best effort) and a deep history, and every message is
written as received, never deserialized. SIGINT or SIGTERM stops it cleanly: messages still in
flight are drained, then the bag's index and metadata.yaml are written, so the bag is readable
after Ctrl-C.

Log times are the receive time (ROS time of the node), or with ``--header-stamps`` the header
stamp of messages that have a header (so an output bag lines up with its input bag).

With ``--events`` it writes JSON lines on stdout (``subscribed``, ``ready``, ``status``,
``complete``, ``closed``) for the ``clothmocap run`` orchestrator; with ``--pose-events`` also a
``pose`` event for every ``/joint_states`` and ``/root_pose`` message written (the pose a
restarted tracker resumes from); with ``--echo-status TOPIC`` every ``/tracking_status`` is
published again on TOPIC once the bag holds it (written, or a duplicate of a stamp already
written), so that a lockstep player paced by TOPIC counts only frames that are in the bag.
"""

import argparse
import os
import sys
import time

from clothmocap_core.process import exit_without_teardown

from . import bagio
from .rosutil import EventWriter, init_ros, message_class, subscription_qos

#: Topics ``--all`` never records.
IGNORED_TOPICS = ('/rosout', '/parameter_events')

#: Topics of ``--pose-events`` -> message type.
POSE_TOPICS = {'/joint_states': 'sensor_msgs/msg/JointState',
               '/root_pose': 'geometry_msgs/msg/PoseStamped'}


def pose_event(topic, raw, msgtype):
    """
    Return the fields of a ``pose`` event for a raw pose message, or None if it is corrupt.

    ``/joint_states``: ``{'topic', 'stamp', 'name': [str], 'position': [rad]}``;
    ``/root_pose``: ``{'topic', 'stamp', 'pose': [x, y, z, qx, qy, qz, qw]}`` (m, world).
    """
    from rclpy.serialization import deserialize_message
    try:
        msg = deserialize_message(raw, message_class(msgtype))
    except Exception:  # a corrupt message carries no pose
        return None
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    if msgtype.endswith('JointState'):
        return {'topic': topic, 'stamp': stamp, 'name': list(msg.name),
                'position': [float(v) for v in msg.position]}
    p, q = msg.pose.position, msg.pose.orientation
    return {'topic': topic, 'stamp': stamp,
            'pose': [float(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w)]}


def parse_topic_specs(specs):
    """
    Parse ``TOPIC`` or ``TOPIC:TYPE`` items into a dict topic -> type (None: from the graph).

    Raises ValueError naming the bad item.
    """
    out = {}
    for spec in specs or ():
        topic, _, msgtype = spec.partition(':')
        if not topic.startswith('/'):
            raise ValueError(f'topic {spec!r}: expected an absolute topic name (/name)')
        out[topic] = msgtype or None
    return out


class Recorder:
    """
    Record topics of the live graph into a bag.

    Parameters
    ----------
    node : rclpy.node.Node
    out : str
        Bag directory to create (must not exist).
    topics : dict of str to str or None
        Topic -> message type (None: take it from the graph). Empty with ``all_topics``.
    all_topics : bool
        Also record every topic that appears (except :data:`IGNORED_TOPICS`).
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    header_stamps : bool
        Log time = header stamp for messages with a header.
    depth : int
        Subscription history depth.
    unique_stamps : bool
        With ``header_stamps``: keep only the first message per topic and header stamp (a
        frame sent again after a node restart must not appear twice).
    expected_frames : int or None
        Emit a ``complete`` event when this many statuses have been written.
    status_topic : str
    events : EventWriter
    pose_events : bool
        Emit a ``pose`` event (:func:`pose_event`) for every pose message written.
    echo_status : str or None
        Publish every status message again on this topic once the bag holds it.
    """

    def __init__(self, node, out, topics, all_topics=False, storage='mcap',
                 header_stamps=False, depth=200, expected_frames=None,
                 status_topic=bagio.STATUS_TOPIC, unique_stamps=False, events=None,
                 pose_events=False, echo_status=None):
        self.node = node
        self.wanted = dict(topics)
        self.all_topics = all_topics
        self.header_stamps = header_stamps
        self.unique_stamps = unique_stamps
        self.duplicates = 0
        self.depth = depth
        self.expected_frames = expected_frames
        self.status_topic = status_topic
        self.events = events or EventWriter(None)
        self.pose_events = pose_events
        self.echo = None
        if echo_status:
            from clothmocap_msgs.msg import TrackingStatus
            from .rosutil import publisher_qos
            self.echo = node.create_publisher(TrackingStatus, echo_status,
                                              publisher_qos(depth=100))
        self.log = node.get_logger()
        parent = os.path.dirname(os.path.abspath(out))
        os.makedirs(parent, exist_ok=True)
        self.writer = bagio.BagWriter(out, storage=storage)
        self.subscriptions = {}
        self.stamped = {}
        self.statuses = 0
        self.last_message = time.monotonic()
        self.ready_sent = False

    def _callback(self, topic):
        stamped = self.stamped[topic]
        is_status = topic == self.status_topic
        pose_type = POSE_TOPICS.get(topic) if self.pose_events else None

        seen = set() if self.unique_stamps and stamped else None

        def on_message(raw):
            if seen is not None:
                stamp = bagio.header_stamp_ns(raw)
                if stamp in seen:
                    self.duplicates += 1
                    self.log.warn(f'{topic}: second message for stamp {stamp} not recorded')
                    if is_status and self.echo is not None:
                        self.echo.publish(raw)      # the bag holds this stamp's status
                    return
                seen.add(stamp)
            log_ns = bagio.header_stamp_ns(raw) if stamped else None
            if log_ns is None or log_ns < 0:
                log_ns = self.node.get_clock().now().nanoseconds
            self.writer.write(topic, log_ns, raw)
            self.last_message = time.monotonic()
            if pose_type is not None:
                event = pose_event(topic, raw, pose_type)
                if event is not None:
                    self.events('pose', **event)
            if is_status:
                self.statuses += 1
                self.events('status', n=self.statuses, stamp=bagio.header_stamp_ns(raw))
                if self.expected_frames and self.statuses == self.expected_frames:
                    self.events('complete', n=self.statuses)
                if self.echo is not None:
                    self.echo.publish(raw)
        return on_message

    def discover(self):
        """Subscribe to wanted topics whose publishers have appeared; return how many remain."""
        graph = dict(self.node.get_topic_names_and_types())
        candidates = dict(self.wanted)
        if self.all_topics:
            for topic, types in graph.items():
                if topic not in IGNORED_TOPICS and topic not in candidates:
                    candidates[topic] = None
        for topic, msgtype in candidates.items():
            if topic in self.subscriptions or not self.node.count_publishers(topic):
                continue
            graph_types = graph.get(topic, [])
            if msgtype is None:
                if not graph_types:
                    continue
                msgtype = graph_types[0]
            try:
                cls = message_class(msgtype)
                self.writer.add_topic(topic, msgtype)
            except (ValueError, KeyError) as e:
                self.log.warn(f'not recording {topic}: {e}')
                self.wanted.pop(topic, None)
                self.subscriptions[topic] = None
                continue
            self.stamped[topic] = self.header_stamps and bagio.has_header(msgtype)
            qos = subscription_qos(self.node, topic, depth=self.depth)
            self.subscriptions[topic] = self.node.create_subscription(
                cls, topic, self._callback(topic), qos, raw=True)
            self.log.info(f'recording {topic} [{msgtype}] '
                          f'({qos.reliability.name.lower()})')
            self.events('subscribed', topic=topic, type=msgtype)
        return sum(1 for t in self.wanted if self.subscriptions.get(t) is None)

    def matched(self):
        """Return True when every wanted topic's subscription has matched a publisher."""
        for topic in self.wanted:
            sub = self.subscriptions.get(topic)
            if sub is None or sub.get_publisher_count() < 1:
                return False
        return True

    def spin(self, stop, discovery_timeout=None):
        """Record until ``stop`` is set; then drain and close. Return the counts."""
        import rclpy
        t_start = time.monotonic()
        next_discovery = 0.0
        warned = False
        while not stop:
            now = time.monotonic()
            if now >= next_discovery:
                remaining = self.discover()
                next_discovery = now + (0.1 if remaining or not self.ready_sent else 1.0)
                if not self.ready_sent and self.wanted and self.matched():
                    self.ready_sent = True
                    self.events('ready', topics=sorted(self.wanted))
                    self.log.info('all topics matched')
                if (remaining and discovery_timeout and not warned
                        and now - t_start > discovery_timeout):
                    warned = True
                    missing = [t for t in self.wanted if self.subscriptions.get(t) is None]
                    self.log.warn(f'no publisher yet for: {", ".join(missing)}')
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return self.drain_and_close()

    def drain_and_close(self, quiet=0.3, limit=3.0):
        """Take messages still in flight (until ``quiet`` s without one), then close the bag."""
        import rclpy
        t_end = time.monotonic() + limit
        self.last_message = min(self.last_message, time.monotonic())
        while time.monotonic() < t_end and time.monotonic() - self.last_message < quiet:
            try:
                rclpy.spin_once(self.node, timeout_sec=0.05)
            except Exception:  # context already shut down: nothing more can arrive
                break
        self.writer.close()
        counts = dict(self.writer.counts)
        self.events('closed', path=self.writer.path, counts=counts, statuses=self.statuses,
                    duplicates=self.duplicates)
        return counts


def build_parser():
    """Return the recorder's argument parser (shared with ``clothmocap record``)."""
    p = argparse.ArgumentParser(prog='recorder', description=__doc__.split('\n\n')[0])
    add_arguments(p)
    return p


def add_arguments(p):
    """Add the recorder's options to an argparse parser."""
    p.add_argument('out', help='bag directory to create (must not exist)')
    p.add_argument('topics', nargs='*', metavar='TOPIC[:TYPE]',
                   help='topics to record (default: all topics that appear)')
    p.add_argument('--all', action='store_true', help='record every topic that appears')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    p.add_argument('--header-stamps', action='store_true',
                   help='log time = header stamp for messages with a header')
    p.add_argument('--unique-stamps', action='store_true',
                   help='with --header-stamps: keep the first message per topic and stamp')
    p.add_argument('--depth', type=int, default=200, help='subscription history depth')
    p.add_argument('--expected-frames', type=int, metavar='N',
                   help='report when N /tracking_status messages have been written')
    p.add_argument('--duration', type=float, metavar='S', help='stop after S seconds')
    p.add_argument('--events', action='store_true', help='JSON-line events on stdout')
    p.add_argument('--echo-status', metavar='TOPIC',
                   help='publish every /tracking_status again on TOPIC once the bag holds it')
    p.add_argument('--pose-events', action='store_true',
                   help='with --events: a pose event per /joint_states and /root_pose message')
    return p


def run_recorder(args, ros_args=None):
    """Run the recorder with parsed ``args``; return the exit status."""
    import rclpy
    try:
        topics = parse_topic_specs(args.topics)
    except ValueError as e:
        print(f'recorder: {e}', file=sys.stderr)
        return 2
    if os.path.exists(args.out):
        print(f'{args.out}: output bag already exists', file=sys.stderr)
        return 2
    events = EventWriter(sys.stdout if args.events else None)
    stop = init_ros(ros_args)
    node = None
    try:
        node = rclpy.create_node('recorder')
        rec = Recorder(node, args.out, topics, all_topics=args.all or not topics,
                       storage=args.storage, header_stamps=args.header_stamps,
                       depth=args.depth, expected_frames=args.expected_frames,
                       unique_stamps=args.unique_stamps, events=events,
                       pose_events=args.pose_events, echo_status=args.echo_status)
        if args.duration:
            import threading
            timer = threading.Timer(args.duration, stop.set)
            timer.daemon = True
            timer.start()
        counts = rec.spin(stop, discovery_timeout=10.0)
        total = sum(counts.values())
        print(f'recorder: wrote {total} messages on {len(counts)} topics to {args.out}',
              file=sys.stderr)
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None):
    """Console script ``recorder``."""
    from rclpy.utilities import remove_ros_args
    argv = sys.argv if argv is None else argv
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    return run_recorder(args, ros_args=argv)


if __name__ == '__main__':
    exit_without_teardown(main())   # (``clothmocap run`` starts it so)
